"""A calibrated camera on the robot: pinhole intrinsics, distortion and the mount pose.

Intrinsics come from an OpenCV-format calibration file (``cv2.FileStorage`` YAML/XML, as
``optctl calibrate`` writes and OpenCV's samples ship); the extrinsics from the robot
profile's ``camera_mount`` (x, y, z, yaw, pitch in ``base_link``; positive pitch looks
down, as a rotation about +y does in REP-103). Because the camera is rigidly mounted, the
ground point under every pixel is fixed in ``base_link``: :meth:`CameraModel.ground_table`
computes it once (undistortion included), so projecting detections is a table lookup.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from optctl.core.config import param
from optctl.core.errors import FormatError, UserError


@dataclass(frozen=True)
class CameraParams:
    """A camera (driver or simulated): its source, rate, size and calibration file."""

    rate_hz: float = param(15.0, lo=0.0, hi=240.0, open_lo=True)
    source: str = param("0", doc="device index, video file or folder of images")
    calibration_file: str = param("", doc="OpenCV YAML intrinsics; empty: an ideal pinhole "
                                          "of hfov_rad")
    width: int = param(640, lo=16, hi=8192)
    height: int = param(480, lo=16, hi=8192)
    hfov_rad: float = param(1.2, lo=0.05, hi=3.0)
    loop: bool = param(False, doc="restart a video or folder at its end")
    reconnect_initial_s: float = param(0.5, lo=0.0, hi=60.0, open_lo=True)
    reconnect_max_s: float = param(8.0, lo=0.0, hi=600.0, open_lo=True)


#: optical frame (x right, y down, z forward) axes expressed in the body frame (x fwd, y left)
OPTICAL_TO_BODY = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def mount_rotation(yaw: float, pitch: float) -> np.ndarray:
    """Rotation base_link <- camera body frame: yaw about z, then pitch about the new y."""
    cy, sy, cp, sp = math.cos(yaw), math.sin(yaw), math.cos(pitch), math.sin(pitch)
    rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    return rz @ ry


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole matrix entries (pixels), OpenCV distortion vector and the image size."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    dist: tuple[float, ...] = ()

    @property
    def matrix(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def dist_array(self) -> np.ndarray:
        return np.array(self.dist if self.dist else (0.0,) * 5, dtype=np.float64)

    @classmethod
    def ideal(cls, width: int, height: int, hfov_rad: float) -> Intrinsics:
        """A distortion-free camera with the given horizontal field of view."""
        f = (width / 2.0) / math.tan(hfov_rad / 2.0)
        return cls(f, f, (width - 1) / 2.0, (height - 1) / 2.0, width, height)

    def scaled(self, width: int, height: int) -> Intrinsics:
        """The same camera delivering frames resized to ``width`` x ``height``."""
        sx, sy = width / self.width, height / self.height
        return Intrinsics(self.fx * sx, self.fy * sy, (self.cx + 0.5) * sx - 0.5,
                          (self.cy + 0.5) * sy - 0.5, width, height, self.dist)


def _first(storage, names: tuple[str, ...]):
    for name in names:
        node = storage.getNode(name)
        if not node.empty():
            return node
    return None


def load_intrinsics(path: str | Path) -> Intrinsics:
    """Read an OpenCV calibration file (``camera_matrix``/``Camera_Matrix``, distortion, size)."""
    path = Path(path)
    if not path.is_file():
        raise UserError(f"camera calibration file not found: {path}")
    try:
        storage = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    except cv2.error as problem:
        raise FormatError(f"not an OpenCV calibration file ({problem.err})", str(path)) from None
    try:
        k_node = _first(storage, ("camera_matrix", "Camera_Matrix", "K"))
        if k_node is None:
            raise FormatError("no camera_matrix in calibration file", str(path))
        k = k_node.mat()
        if k is None or k.shape != (3, 3):
            raise FormatError("camera_matrix must be a 3x3 matrix", str(path))
        d_node = _first(storage, ("distortion_coefficients", "Distortion_Coefficients", "D"))
        dist = () if d_node is None else tuple(float(v) for v in d_node.mat().ravel())
        w_node = _first(storage, ("image_width", "image_Width"))
        h_node = _first(storage, ("image_height", "image_Height"))
        if w_node is None or h_node is None:
            raise FormatError("calibration file lacks image_width/image_height", str(path))
        width, height = int(w_node.real()), int(h_node.real())
    finally:
        storage.release()
    values = (k[0, 0], k[1, 1], k[0, 2], k[1, 2])
    if not all(math.isfinite(v) for v in values) or k[0, 0] <= 0 or k[1, 1] <= 0:
        raise FormatError("camera_matrix has non-positive or non-finite focal lengths",
                          str(path))
    return Intrinsics(*(float(v) for v in values), width, height, dist)


def save_intrinsics(path: str | Path, intr: Intrinsics, **extra: float) -> None:
    """Write ``intr`` as OpenCV YAML (the layout of OpenCV's ``left_intrinsics.yml``)."""
    storage = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    try:
        storage.write("image_width", intr.width)
        storage.write("image_height", intr.height)
        storage.write("camera_matrix", intr.matrix)
        storage.write("distortion_coefficients", intr.dist_array.reshape(-1, 1))
        for key, value in extra.items():
            storage.write(key, value)
    finally:
        storage.release()


def intrinsics_for(camera) -> Intrinsics:
    """The intrinsics a camera section (``CameraParams``) describes, at its frame size.

    A calibration file made at another resolution is rescaled (same field of view); with no
    file, an ideal pinhole of ``hfov_rad``.
    """
    if not camera.calibration_file:
        return Intrinsics.ideal(camera.width, camera.height, camera.hfov_rad)
    intr = load_intrinsics(camera.calibration_file)
    if (intr.width, intr.height) != (camera.width, camera.height):
        intr = intr.scaled(camera.width, camera.height)
    return intr


class CameraModel:
    """Intrinsics plus the mount: pixel rays, ground projection and the horizon."""

    def __init__(self, intrinsics: Intrinsics, mount) -> None:
        self.intrinsics = intrinsics
        self.position = np.array([mount.x, mount.y, mount.z], dtype=np.float64)
        #: base_link <- optical frame
        self.rotation = mount_rotation(mount.yaw, mount.pitch) @ OPTICAL_TO_BODY
        if not mount.z > 0:
            raise UserError(f"camera_mount.z must be above the ground, got {mount.z}")
        self._table: dict[float, np.ndarray] = {}

    # -- rays ---------------------------------------------------------------------------
    def normalized(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Undistorted normalized image coordinates (N, 2) of pixel positions."""
        intr = self.intrinsics
        pts = np.stack([np.ravel(u), np.ravel(v)], axis=1).astype(np.float64).reshape(-1, 1, 2)
        if not np.any(intr.dist_array):
            return np.stack([(pts[:, 0, 0] - intr.cx) / intr.fx,
                             (pts[:, 0, 1] - intr.cy) / intr.fy], axis=1)
        criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40, 1e-10)
        out = cv2.undistortPoints(pts, intr.matrix, intr.dist_array, criteria=criteria)
        return out.reshape(-1, 2)

    def rays(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Unit ray directions (N, 3) in base_link for pixel positions."""
        n = self.normalized(u, v)
        d = np.column_stack([n, np.ones(len(n))]) @ self.rotation.T
        return d / np.linalg.norm(d, axis=1, keepdims=True)

    def pixel_rays(self) -> np.ndarray:
        """Rays through every pixel centre, shape (height, width, 3), base_link."""
        intr = self.intrinsics
        v, u = np.mgrid[0:intr.height, 0:intr.width]
        return self.rays(u, v).reshape(intr.height, intr.width, 3)

    # -- ground -------------------------------------------------------------------------
    def ground_points(self, rays: np.ndarray, max_range_m: float = math.inf) -> np.ndarray:
        """Ground (z = 0) hits (N, 2) in base_link; NaN above the horizon or beyond range.

        A ray must descend by at least 1e-6 per unit length, so pixels on or above the
        horizon never yield a point; range is measured on the ground from the camera foot.
        """
        dz = rays[..., 2]
        below = dz < -1e-6
        t = np.where(below, -self.position[2] / np.where(below, dz, -1.0), np.nan)
        xy = self.position[:2] + rays[..., :2] * t[..., None]
        far = np.hypot(xy[..., 0] - self.position[0], xy[..., 1] - self.position[1])
        xy[~below | ~(far <= max_range_m)] = np.nan
        return xy

    def ground_table(self, max_range_m: float = math.inf) -> np.ndarray:
        """Ground point of every pixel, (height, width, 2) float32, NaN where none; cached."""
        table = self._table.get(max_range_m)
        if table is None:
            table = self.ground_points(self.pixel_rays(), max_range_m).astype(np.float32)
            table.setflags(write=False)
            self._table[max_range_m] = table
        return table

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixel positions (N, 2) of base_link points (N, 3) and a mask of those in front."""
        cam = (np.asarray(points, dtype=np.float64) - self.position) @ self.rotation
        front = cam[:, 2] > 1e-6
        safe = np.where(front[:, None], cam, np.array([0.0, 0.0, 1.0]))
        uv, _ = cv2.projectPoints(safe.reshape(-1, 1, 3), np.zeros(3), np.zeros(3),
                                  self.intrinsics.matrix, self.intrinsics.dist_array)
        return uv.reshape(-1, 2), front
