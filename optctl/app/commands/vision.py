"""``optctl vision IMAGE... [--camera FILE] [--overlay DIR] [--json]``: detectors on stills.

Runs the vision mapper's detectors (orange objects, white lines on grass) on each image and
prints one row per image; ``--overlay`` writes a PNG per image (lines cyan, object boxes
magenta, footprints red) for a person to check; ``--json`` makes the last line a list with
one object per image. An image that cannot be read is reported in its row (``error``) and
counted; the exit status is 2 if no image could be read.
"""

from __future__ import annotations

from pathlib import Path

import cv2

from optctl.app.registry import load_config
from optctl.core.camera_model import load_intrinsics
from optctl.core.errors import UserError
from optctl.core.output import emit, output_folder
from perception.vision.detectors import detect_all, draw_overlay
from perception.vision.mapper import detector_settings


def add_arguments(parser) -> None:
    parser.add_argument("images", nargs="+", metavar="IMAGE", help="image files")
    parser.add_argument("--camera", metavar="FILE",
                        help="OpenCV calibration file: frames are undistorted first")
    parser.add_argument("--config", metavar="FILE",
                        help="YAML config whose vision_mapper section sets the thresholds")
    parser.add_argument("--overlay", metavar="DIR", help="write <image>_overlay.png here")
    parser.add_argument("--json", action="store_true", help="last line: a JSON list")


def main(args) -> int:
    params = load_config(args.config).vision_mapper
    settings = detector_settings(params)
    colour = (params.color_hsv_lo, params.color_hsv_hi) if params.detect_color else None
    intr = load_intrinsics(args.camera) if args.camera else None
    overlay_dir = output_folder(args.overlay, "--overlay") if args.overlay else None
    results, lines = [], []
    for name in args.images:
        image = cv2.imread(name, cv2.IMREAD_COLOR) if Path(name).is_file() else None
        if image is None:
            reason = "file not found" if not Path(name).is_file() else "not a readable image"
            results.append({"image": name, "error": reason})
            lines.append(f"{name}: {reason}")
            continue
        if intr is not None:
            if (image.shape[1], image.shape[0]) != (intr.width, intr.height):
                intr_here = intr.scaled(image.shape[1], image.shape[0])
            else:
                intr_here = intr
            image = cv2.undistort(image, intr_here.matrix, intr_here.dist_array)
        det = detect_all(image, settings, orange=params.detect_orange,
                         lines=params.detect_lines, colour=colour)
        row = {"image": name, "orange_objects": len(det.objects),
               "orange_boxes": [list(o.box) for o in det.objects],
               "line_pixels": det.line_pixel_count}
        if colour is not None:
            row["color_objects"] = len(det.colour_objects)
        if overlay_dir is not None:
            out = overlay_dir / f"{Path(name).stem}_overlay.png"
            cv2.imwrite(str(out), draw_overlay(image, det))
            row["overlay"] = str(out)
        results.append(row)
        tall = sum(1 for o in det.objects if o.box[3] >= 0.1 * image.shape[0])
        lines.append(f"{Path(name).name}: {len(det.objects)} orange objects ({tall} tall), "
                     f"{det.line_pixel_count} line pixels")
    unreadable = sum(1 for r in results if "error" in r)
    lines.append(f"{len(results) - unreadable} images, {unreadable} unreadable")
    emit(results, args.json, text="\n".join(lines))
    if unreadable == len(results):
        raise UserError("no image could be read")
    return 0
