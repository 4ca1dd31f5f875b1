"""The vision mapper: ``camera/image`` + ``pose_actual`` -> ``cspace/vision`` (and ``/updates``).

``VisionMapper`` is the algorithm without the bus. Per frame:

1. detect orange objects, white lines and (optionally) a colour range;
2. project onto the ground: line pixels and each object's footprint (its lowest pixels,
   where it stands) through the per-pixel ground table of :class:`CameraModel` -- pixels
   on or above the horizon, or whose ground lies beyond ``max_range_m``, have none;
3. mark what the camera saw: a fixed lattice of ground points in ``base_link`` (spacing
   below a cell) that project into the image, minus those hidden behind a detected object
   or under a black border -- one kernel pass over the lattice (its pixels are fixed),
   not over the image;
4. average: the frame's hits are low-passed with a Gaussian of ``lowpass_sigma_m``
   (scaled so a one-cell line keeps full weight and a lone speckle about 40 %), and each
   seen cell moves by ``miss + (hit - miss) * weight`` in log-odds -- a running average of
   the hit rate that lone grass speckles cannot push over the occupied threshold, while a
   line or barrel seen every frame gets there in one or two frames;
5. forgetting decays every cell toward unknown (``decay_per_s``), as the other mappers do.

The grid, its growth, the incremental C-space inflation and the publication (full map
latched, changed tiles in between) are the ones the LIDAR and sonar mappers use, so
``cspace/vision`` has the same conventions as every other C-space map.

A 640x480 frame costs a few milliseconds of CPU, most of it in the detectors (see
:mod:`perception.vision.detectors` for what they skip).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from optctl.core.camera_model import CameraModel, CameraParams, Intrinsics, intrinsics_for
from optctl.core.config import param
from optctl.core.geometry import points_to_world
from optctl.core.messages import Image
from optctl.core.robot import RobotProfile
from perception.grid import GridParams, LogOddsModel
from perception.mapper_base import GridMapperNode, build_grid
from perception.vision.detectors import Detections, DetectorSettings, detect_all, line_pixels
from perception.vision.kernels import seen_cells, window_updates


@dataclass(frozen=True)
class VisionMapperParams:
    """Orange objects and white lines from ``camera/image`` into ``cspace/vision``."""

    grid: GridParams = param(default_factory=GridParams)
    detect_orange: bool = param(True)
    detect_lines: bool = param(True)
    detect_color: bool = param(False, doc="also map the HSV range below")
    color_hsv_lo: tuple[int, int, int] = param((100, 120, 80), lo=0, hi=255,
                                               doc="OpenCV HSV, hue 0..179")
    color_hsv_hi: tuple[int, int, int] = param((130, 255, 255), lo=0, hi=255)
    orange_hue_max: int = param(22, lo=0, hi=179)
    orange_hue_wrap_min: int = param(165, lo=0, hi=179)
    orange_sat_min: int = param(110, lo=0, hi=255)
    orange_val_min: int = param(50, lo=0, hi=255)
    min_object_area_frac: float = param(2e-4, lo=0.0, hi=0.5)
    line_work_width_px: int = param(320, lo=32, hi=4096,
                                    doc="lines are found on a copy this wide")
    line_contrast_min: int = param(12, lo=0, hi=255)
    line_min_length_frac: float = param(0.045, lo=0.0, hi=1.0)
    max_range_m: float = param(8.0, lo=0.5, hi=100.0, doc="farther ground is ignored")
    lowpass_sigma_m: float = param(0.05, lo=0.0, hi=2.0, doc="spatial low-pass of a "
                                                             "frame's hits")
    log_odds_hit: float = param(0.6, lo=0.0, hi=10.0, doc="a cell fully hit in one frame")
    log_odds_miss: float = param(-0.3, lo=-10.0, hi=0.0, doc="a cell seen and not hit")
    log_odds_min: float = param(-2.0, lo=-50.0, hi=0.0)
    log_odds_max: float = param(3.5, lo=0.0, hi=50.0)
    decay_per_s: float = param(0.05, lo=0.0, hi=100.0, doc="forgetting toward unknown")


def detector_settings(params: VisionMapperParams) -> DetectorSettings:
    return DetectorSettings(
        orange_hue_max=params.orange_hue_max, orange_hue_wrap_min=params.orange_hue_wrap_min,
        orange_sat_min=params.orange_sat_min, orange_val_min=params.orange_val_min,
        min_object_area_frac=params.min_object_area_frac,
        line_work_width_px=params.line_work_width_px,
        line_contrast_min=params.line_contrast_min,
        line_min_length_frac=params.line_min_length_frac)


def vision_model(params: VisionMapperParams) -> LogOddsModel:
    g = params.grid
    return LogOddsModel(params.log_odds_hit, params.log_odds_miss, params.log_odds_min,
                        params.log_odds_max, g.occupied_above, g.free_below)


class VisionMapper:
    """Detections from one camera accumulated into a log-odds grid and its C-space."""

    def __init__(self, params: VisionMapperParams, robot: RobotProfile,
                 intrinsics: Intrinsics, center: tuple[float, float] = (0.0, 0.0)):
        self.params = params
        self.camera = CameraModel(intrinsics, robot.camera_mount)
        self.settings = detector_settings(params)
        self.colour = (params.color_hsv_lo, params.color_hsv_hi) if params.detect_color \
            else None
        self.table = self.camera.ground_table(params.max_range_m)
        self.view_points, self.view_pixels = self._view_lattice()
        self._box_corners = self._lattice_box()
        self.grid, self.cspace = build_grid(params.grid, vision_model(params), robot, center)
        self.frames = 0
        self.last_detections: Detections | None = None
        self.last_points = np.zeros((0, 2))

    def _view_lattice(self) -> tuple[np.ndarray, np.ndarray]:
        """Ground points (base_link) the camera sees, spaced under a cell, and their pixels."""
        finite = np.isfinite(self.table[..., 0])
        intr = self.camera.intrinsics
        if not finite.any():
            return np.zeros((0, 2)), np.zeros(0, dtype=np.int64)
        pts = self.table[finite]
        spacing = self.params.grid.resolution_m / math.sqrt(2.0)
        xs = np.arange(pts[:, 0].min(), pts[:, 0].max() + spacing, spacing)
        ys = np.arange(pts[:, 1].min(), pts[:, 1].max() + spacing, spacing)
        gx, gy = np.meshgrid(xs, ys)
        lattice = np.column_stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)])
        foot = self.camera.position[:2]
        near = np.hypot(lattice[:, 0] - foot[0], lattice[:, 1] - foot[1]) \
            <= self.params.max_range_m
        lattice = lattice[near]
        uv, front = self.camera.project(lattice)
        u = np.round(uv[:, 0]).astype(np.int64)
        v = np.round(uv[:, 1]).astype(np.int64)
        inside = front & (u >= 0) & (u < intr.width) & (v >= 0) & (v < intr.height)
        pixel = v[inside] * intr.width + u[inside]
        # keep points whose pixel really looks at the ground (not past the horizon), in
        # the image's memory order: each frame reads their pixels in one sweep
        seen = finite.ravel()[pixel]
        points, pixel = lattice[inside][seen, :2], pixel[seen]
        order = np.argsort(pixel, kind="stable")
        return np.ascontiguousarray(points[order]), pixel[order]

    def _lattice_box(self) -> np.ndarray:
        """Corners (4, 2) of a base_link box holding every ground point of the table."""
        pts = self.table[np.isfinite(self.table[..., 0])]
        if not len(pts):
            return np.zeros((4, 2))
        (x0, y0), (x1, y1) = pts.min(axis=0) - 0.1, pts.max(axis=0) + 0.1
        return np.array([(x0, y0), (x1, y0), (x1, y1), (x0, y1)], dtype=np.float64)

    # -- one frame ------------------------------------------------------------------------
    def detect(self, frame: np.ndarray) -> Detections:
        p = self.params
        return detect_all(frame, self.settings, orange=p.detect_orange, lines=p.detect_lines,
                          colour=self.colour)

    def ground_hits(self, det: Detections) -> np.ndarray:
        """base_link ground points (N, 2) of line pixels and object footprints."""
        intr = self.camera.intrinsics
        pix = [o.footprint for o in det.objects + det.colour_objects]
        if det.line_mask.any():
            pix.append(np.round(line_pixels(det.line_mask, det.line_scale)).astype(np.int64))
        if not pix:
            return np.zeros((0, 2))
        uv = np.vstack(pix).astype(np.int64)
        u = np.clip(uv[:, 0], 0, intr.width - 1)
        v = np.clip(uv[:, 1], 0, intr.height - 1)
        pts = self.table[v, u].astype(np.float64)
        return pts[np.isfinite(pts[:, 0])]

    def integrate(self, image: Image, pose) -> str | None:
        """Add one frame taken with the robot at ``pose`` (x, y, psi); a rejection or None."""
        intr = self.camera.intrinsics
        frame = image.data
        if image.encoding != "bgr8" or frame.ndim != 3 or frame.shape[2] != 3:
            return "encoding"
        if frame.shape[:2] != (intr.height, intr.width):
            return "image_size"
        if not all(math.isfinite(v) for v in pose):
            return "bad_pose"
        det = self.detect(frame)
        hits = points_to_world(self.ground_hits(det), pose)
        self.last_detections, self.last_points = det, hits
        self.frames += 1
        # ground hidden behind a detected object, or under the black border of an
        # undistorted frame, was not seen
        lo, hi = self._box(pose)
        window, seen = self._seen(lo, hi, det.labels, frame, pose)
        if not seen.any() and not len(hits):
            return None
        if self.grid.ensure_contains(lo[0], lo[1], hi[0], hi[1],
                                     self.params.grid.growth_margin_m):
            window, seen = self._seen(lo, hi, det.labels, frame, pose)  # cells moved
        self._apply(window, seen, hits)
        return None

    def _box(self, pose) -> tuple[np.ndarray, np.ndarray]:
        """World box (lower, upper corner) of the lattice's box at ``pose``: every hit and
        seen point of the frame lies in it."""
        corners = points_to_world(self._box_corners, pose)
        return corners.min(axis=0), corners.max(axis=0)

    def _window(self, lo: np.ndarray, hi: np.ndarray) -> tuple[int, int, tuple[int, int]]:
        """The cell window (top-left row and column, shape) over a world box, with room
        for the low-pass."""
        g = self.grid
        pad = int(math.ceil(3 * self.params.lowpass_sigma_m / g.resolution_m)) + 1
        c0, r0 = (np.floor(np.array(g.to_cells(lo[0], lo[1]))).astype(int) - pad)
        c1, r1 = (np.floor(np.array(g.to_cells(hi[0], hi[1]))).astype(int) + pad + 1)
        return int(r0), int(c0), (int(r1 - r0), int(c1 - c0))

    def _seen(self, lo, hi, labels: np.ndarray, frame: np.ndarray, pose):
        """The window over the box and the mask of its cells under a visible lattice point."""
        g = self.grid
        window = self._window(lo, hi)
        seen = np.zeros(window[2], dtype=bool)
        seen_cells(self.view_points, self.view_pixels, labels, np.ascontiguousarray(frame),
                   float(pose[0]), float(pose[1]), float(pose[2]), g.origin_x, g.origin_y,
                   1.0 / g.resolution_m, window[0], window[1], seen)
        return window, seen

    def _accumulate(self, seen: np.ndarray, hits: np.ndarray, pose) -> None:
        """Add a frame's seen and hit world points (N, 2) taken at ``pose``."""
        lo, hi = self._box(pose)
        self.grid.ensure_contains(lo[0], lo[1], hi[0], hi[1], self.params.grid.growth_margin_m)
        window = self._window(lo, hi)
        r0, c0, shape = window
        seen_mask = np.zeros(shape, dtype=bool)
        sc, sr = self.grid.to_cells(seen[:, 0], seen[:, 1])
        seen_mask[np.floor(sr).astype(int) - r0, np.floor(sc).astype(int) - c0] = True
        self._apply(window, seen_mask, hits)

    def _apply(self, window, seen_mask: np.ndarray, hits: np.ndarray) -> None:
        """Move every seen cell of the window (and every hit one) toward the frame's
        low-passed hit rate."""
        p, g = self.params, self.grid
        r0, c0, shape = window
        sigma = p.lowpass_sigma_m / g.resolution_m
        win = np.zeros(shape, dtype=np.float32)
        if len(hits):
            hc, hr = g.to_cells(hits[:, 0], hits[:, 1])
            hr, hc = np.floor(hr).astype(int) - r0, np.floor(hc).astype(int) - c0
            win[hr, hc] = 1.0
            seen_mask[hr, hc] = True
            if sigma > 0:
                win = cv2.GaussianBlur(win, (0, 0), sigma) * np.float32(
                    max(1.0, math.sqrt(2 * math.pi) * sigma))
                np.minimum(win, 1.0, out=win)
        rows, cols, deltas = window_updates(seen_mask, win, r0, c0, p.log_odds_miss,
                                            p.log_odds_hit - p.log_odds_miss)
        if len(rows):
            g.apply(rows, cols, deltas)


class VisionMapperNode(GridMapperNode):
    """Seed node "vision mapper N": one per camera (or per feature, with detect_* flags)."""

    reading_type = Image

    def __init__(self, params: VisionMapperParams, robot: RobotProfile,
                 intrinsics: Intrinsics | None = None, *, image_topic: str = "camera/image",
                 pose_topic: str = "pose_actual", map_topic: str = "cspace/vision",
                 name: str = "vision_mapper"):
        super().__init__(name, params.grid, params.decay_per_s, image_topic, 2, pose_topic,
                         map_topic)
        self.mapper = VisionMapper(params, robot,
                                   intrinsics or intrinsics_for(CameraParams()))
        self.grid = self.mapper.grid
        self.cspace = self.mapper.cspace

    def integrate(self, image: Image, pose) -> str | None:
        return self.mapper.integrate(image, pose)
