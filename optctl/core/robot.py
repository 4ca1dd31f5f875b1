"""The robot profile: body, limits and sensor mounts; every node reads its limits here."""

from __future__ import annotations

import math
from dataclasses import dataclass

from optctl.core.config import param


@dataclass(frozen=True)
class MountPose:
    """A sensor's pose in ``base_link``: position (m) and yaw (rad); z/pitch for cameras."""

    x: float = param(0.0, lo=-5.0, hi=5.0)
    y: float = param(0.0, lo=-5.0, hi=5.0)
    yaw: float = param(0.0, lo=-2 * math.pi, hi=2 * math.pi)
    z: float = param(0.0, lo=-1.0, hi=5.0)
    pitch: float = param(0.0, lo=-math.pi / 2, hi=math.pi / 2)


def _sonar_ring(count: int = 8, radius: float = 0.3) -> tuple[MountPose, ...]:
    """An evenly spaced ring, the front sonar looking along +x."""
    return tuple(
        MountPose(x=radius * math.cos(a), y=radius * math.sin(a), yaw=a)
        for a in (2 * math.pi * i / count for i in range(count))
    )


@dataclass(frozen=True)
class RobotProfile:
    """The robot's body and limits; every node reads its limits from here."""

    footprint: tuple[tuple[float, float], ...] = param(
        ((0.7, 0.3), (-0.3, 0.3), (-0.3, -0.3), (0.7, -0.3)), lo=-5.0, hi=5.0,
        doc="polygon in base_link, metres (1.0 x 0.6 m wheelchair base, axle at x = 0)")
    footprint_padding_m: float = param(0.1, lo=0.0, hi=2.0,
                                       doc="clearance kept around the footprint in path and "
                                           "command checks (pose-estimate error)")
    track_width_m: float = param(0.565, lo=0.05, hi=5.0)
    max_speed_mps: float = param(1.0, lo=0.0, hi=20.0, open_lo=True)
    max_spin_radps: float = param(1.2, lo=0.0, hi=10.0, open_lo=True)
    max_accel_mps2: float = param(0.5, lo=0.0, hi=20.0, open_lo=True)
    max_decel_mps2: float = param(0.5, lo=0.0, hi=20.0, open_lo=True)
    max_spin_accel_radps2: float = param(1.5, lo=0.0, hi=50.0, open_lo=True)
    max_jerk_mps3: float = param(2.0, lo=0.0, hi=200.0, open_lo=True)
    max_lateral_accel_mps2: float = param(0.6, lo=0.0, hi=20.0, open_lo=True)
    max_wheel_speed_mps: float = param(1.2, lo=0.0, hi=20.0, open_lo=True)
    lidar_mount: MountPose = param(default_factory=lambda: MountPose(x=0.45, z=0.4))
    sonar_mounts: tuple[MountPose, ...] = param(default_factory=_sonar_ring)
    camera_mount: MountPose = param(default_factory=lambda: MountPose(x=0.2, z=1.2,
                                                                      pitch=0.5))
    gps_mount: MountPose = param(default_factory=MountPose)

    def __post_init__(self):
        if len(self.footprint) < 3:
            raise ValueError("footprint needs at least 3 corners")
        if self.max_wheel_speed_mps < self.max_speed_mps:
            raise ValueError("max_wheel_speed_mps must be >= max_speed_mps "
                             "(a wheel runs at least as fast as the body on a line)")

    @property
    def inscribed_radius_m(self) -> float:
        """Distance from base_link to the nearest footprint edge."""
        return min(_point_segment_distance((0.0, 0.0), a, b) for a, b in self._edges())

    @property
    def circumscribed_radius_m(self) -> float:
        return max(math.hypot(x, y) for x, y in self.footprint)

    def _edges(self):
        pts = self.footprint
        return [(pts[i], pts[(i + 1) % len(pts)]) for i in range(len(pts))]


def _point_segment_distance(p, a, b) -> float:
    ax, ay = a
    bx, by = b
    dx, dy = bx - ax, by - ay
    length2 = dx * dx + dy * dy
    t = 0.0 if length2 == 0 else max(0.0, min(1.0, ((p[0] - ax) * dx + (p[1] - ay) * dy)
                                              / length2))
    return math.hypot(p[0] - ax - t * dx, p[1] - ay - t * dy)

