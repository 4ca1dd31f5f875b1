"""``optctl calibrate --images DIR --pattern 9x6 --square 0.025``: chessboard calibration.

Finds the inner corners of a chessboard in every image of a folder (OpenCV's
``findChessboardCorners`` refined by ``cornerSubPix``), calibrates with
``calibrateCamera`` and writes the intrinsics as OpenCV YAML (``cv2.FileStorage``, the
layout of OpenCV's ``left_intrinsics.yml``) that ``--camera`` options and the camera
section's ``calibration_file`` read back.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from optctl.core.camera_model import Intrinsics, save_intrinsics
from optctl.core.errors import UserError
from optctl.core.output import emit, table

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm", ".ppm")


def add_arguments(parser) -> None:
    parser.add_argument("--images", required=True, metavar="DIR",
                        help="folder of chessboard images")
    parser.add_argument("--pattern", default="9x6", metavar="COLSxROWS",
                        help="inner corners per row x per column (default 9x6)")
    parser.add_argument("--square", type=float, default=0.025, metavar="M",
                        help="square size in metres (default 0.025)")
    parser.add_argument("--out", metavar="FILE", help="write the intrinsics (OpenCV YAML)")
    parser.add_argument("--min-views", type=int, default=5,
                        help="fewest usable views to calibrate from (default 5)")
    parser.add_argument("--fix-aspect-ratio", action="store_true",
                        help="force fx = fy (OpenCV's CALIB_FIX_ASPECT_RATIO)")
    parser.add_argument("--json", action="store_true", help="last line: one JSON object")


def parse_pattern(text: str) -> tuple[int, int]:
    try:
        cols, rows = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise UserError(f"--pattern must look like 9x6, got {text!r}") from None
    if cols < 2 or rows < 2:
        raise UserError(f"--pattern needs at least 2x2 inner corners, got {text!r}")
    return cols, rows


def calibrate(images: list[Path], pattern: tuple[int, int], square_m: float,
              min_views: int = 5, fix_aspect: bool = False) -> dict:
    """Calibrate from the images that show the pattern; raises UserError with too few."""
    cols, rows = pattern
    board = np.zeros((cols * rows, 3), np.float32)
    board[:, :2] = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2) * square_m
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 1e-3)
    object_points, image_points, used, unreadable = [], [], [], []
    size = None
    for path in images:
        gray = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        if gray is None:
            unreadable.append(path.name)
            continue
        if size is None:
            size = gray.shape[::-1]
        elif gray.shape[::-1] != size:
            raise UserError(f"{path}: image size {gray.shape[1]}x{gray.shape[0]} differs from "
                            f"the first image's {size[0]}x{size[1]}")
        found, corners = cv2.findChessboardCorners(
            gray, pattern, cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE)
        if not found:
            continue
        corners = cv2.cornerSubPix(gray, corners, (11, 11), (-1, -1), criteria)
        object_points.append(board)
        image_points.append(corners)
        used.append(path.name)
    if len(used) < max(min_views, 1):
        skipped = f"; {len(unreadable)} unreadable" if unreadable else ""
        raise UserError(f"only {len(used)} of {len(images)} images show a {cols}x{rows} "
                        f"chessboard{skipped}; need at least {max(min_views, 1)} usable views")
    flags = cv2.CALIB_FIX_ASPECT_RATIO if fix_aspect else 0
    rms, k, dist, _, _ = cv2.calibrateCamera(object_points, image_points, size, np.eye(3),
                                             None, flags=flags)
    return {"fx": float(k[0, 0]), "fy": float(k[1, 1]), "cx": float(k[0, 2]),
            "cy": float(k[1, 2]), "dist": [float(v) for v in dist.ravel()],
            "rms_px": float(rms), "views": len(used), "images": len(images),
            "unreadable": unreadable, "width": int(size[0]), "height": int(size[1])}


def main(args) -> int:
    folder = Path(args.images)
    if not folder.is_dir():
        raise UserError(f"--images: not a folder: {folder}")
    if not args.square > 0:
        raise UserError(f"--square must be > 0 m, got {args.square}")
    images = sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    result = calibrate(images, parse_pattern(args.pattern), args.square, args.min_views,
                       args.fix_aspect_ratio)
    if args.out:
        intr = Intrinsics(result["fx"], result["fy"], result["cx"], result["cy"],
                          result["width"], result["height"], tuple(result["dist"]))
        save_intrinsics(args.out, intr, avg_reprojection_error=result["rms_px"],
                        nframes=result["views"])
        result["out"] = str(args.out)
    rows = {k: result[k] for k in ("fx", "fy", "cx", "cy", "rms_px", "views", "images")}
    rows["dist"] = " ".join(f"{v:.5g}" for v in result["dist"])
    if result["unreadable"]:
        rows["unreadable"] = ", ".join(result["unreadable"])
    emit(result, args.json, text=table(rows, "camera calibration"))
    return 0
