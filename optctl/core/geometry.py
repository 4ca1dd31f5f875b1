"""Plane geometry every layer shares: angle wrap, 2-D rigid transforms, a sensor's pose in
the world from the robot's pose and its :class:`~optctl.core.robot.MountPose`, polygon helpers.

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
