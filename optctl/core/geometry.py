"""Plane geometry every layer shares: angle wrap, 2-D rigid transforms (composition, relative
poses, the least-squares fit of two point sets), a sensor's pose in the world from the robot's
pose and its :class:`~optctl.core.robot.MountPose`, polygon helpers.

Poses are (x, y, psi): metres in the parent frame and yaw counter-clockwise from +x
(REP-103). The functions are plain Python on floats (numba compiles the scalar ones where a
kernel needs them), and the formulas are written once here so every caller rounds alike.
"""

from __future__ import annotations

import math

import numpy as np

TWO_PI = 2 * math.pi


def wrap_angle(angle):
    """Angle(s) in radians wrapped into [-pi, pi); a float stays a float, anything else
    becomes an array."""
    kind = type(angle)
    if kind is float or kind is int:
        return (angle + math.pi) % TWO_PI - math.pi
    return (np.asarray(angle) + math.pi) % TWO_PI - math.pi


def to_world(x: float, y: float, psi: float, px: float, py: float) -> tuple[float, float]:
    """The world position of the point (px, py) given in the frame of the pose (x, y, psi)."""
    c, s = math.cos(psi), math.sin(psi)
    return x + c * px - s * py, y + s * px + c * py


def to_local(x: float, y: float, psi: float, px: float, py: float) -> tuple[float, float]:
    """The world point (px, py) in the frame of the pose (x, y, psi): :func:`to_world`'s
    inverse."""
    c, s = math.cos(psi), math.sin(psi)
    dx, dy = px - x, py - y
    return c * dx + s * dy, -s * dx + c * dy


def points_to_world(points: np.ndarray, pose: tuple[float, float, float]) -> np.ndarray:
    """Points (N, 2) given in the frame of ``pose`` as world points (N, 2)."""
    x, y, psi = pose
    c, s = math.cos(psi), math.sin(psi)
    return np.column_stack([x + c * points[:, 0] - s * points[:, 1],
                            y + s * points[:, 0] + c * points[:, 1]])


def travelled_m(poses: np.ndarray) -> np.ndarray:
    """Distance travelled (m) along the positions of ``poses`` (N, >= 2) up to each one."""
    xy = np.asarray(poses, dtype=np.float64)[:, :2]
    return np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(xy, axis=0).T))])


def compose_poses(a: tuple[float, float, float],
                  b: tuple[float, float, float]) -> tuple[float, float, float]:
    """``a ⊕ b``: the pose ``b``, given in the frame of ``a``, in ``a``'s parent frame; the
    yaw is wrapped."""
    x, y = to_world(a[0], a[1], a[2], b[0], b[1])
    return x, y, wrap_angle(float(a[2] + b[2]))


def relative_pose(a: tuple[float, float, float],
                  b: tuple[float, float, float]) -> tuple[float, float, float]:
    """``a⁻¹ ⊕ b``: the pose ``b`` in the frame of ``a`` (an odometry increment when both are
    odometry poses), so that ``compose_poses(a, relative_pose(a, b)) == b``."""
    x, y = to_local(a[0], a[1], a[2], b[0], b[1])
    return x, y, wrap_angle(float(b[2] - a[2]))


def fit_rigid_2d(points: np.ndarray, targets: np.ndarray) -> tuple[float, float, float]:
    """The rotation and translation (tx, ty, yaw) that bring ``points`` (N, 2) closest to
    ``targets`` (N, 2) in the least-squares sense, in closed form (Umeyama / Horn in 2-D,
    no scale): ``points_to_world(points, (tx, ty, yaw))`` is the fitted set."""
    p_mean, q_mean = points.mean(axis=0), targets.mean(axis=0)
    p, q = points - p_mean, targets - q_mean
    yaw = math.atan2(float(np.sum(p[:, 0] * q[:, 1] - p[:, 1] * q[:, 0])),
                     float(np.sum(p[:, 0] * q[:, 0] + p[:, 1] * q[:, 1])))
    c, s = math.cos(yaw), math.sin(yaw)
    tx = float(q_mean[0] - (c * p_mean[0] - s * p_mean[1]))
    ty = float(q_mean[1] - (s * p_mean[0] + c * p_mean[1]))
    return tx, ty, yaw


def sensor_pose(x: float, y: float, psi: float, mount) -> tuple[float, float, float]:
    """World pose (x, y, yaw) of a sensor mounted at ``mount`` (a MountPose in
    ``base_link``) on the robot at (x, y, psi); the yaw is not wrapped."""
    c, s = math.cos(psi), math.sin(psi)
    return x + c * mount.x - s * mount.y, y + s * mount.x + c * mount.y, psi + mount.yaw


def polygon_edges(points) -> list[tuple]:
    """The closed polygon's edges as (a, b) corner pairs, the last back to the first."""
    return [(points[i], points[(i + 1) % len(points)]) for i in range(len(points))]


def point_segment_distance(p, a, b) -> float:
    """Distance from point ``p`` to the segment from ``a`` to ``b`` (a point if a == b)."""
    ax, ay = a
    bx, by = b
    dx, dy = bx - ax, by - ay
    length2 = dx * dx + dy * dy
    t = 0.0 if length2 == 0 else max(0.0, min(1.0, ((p[0] - ax) * dx + (p[1] - ay) * dy)
                                              / length2))
    return math.hypot(p[0] - ax - t * dx, p[1] - ay - t * dy)
