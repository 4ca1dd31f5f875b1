"""The robot profile: body, limits and sensor mounts; every node reads its limits here.

Each physical fact is one key: the actuator lag the simulator plays and the MPC and the
collision guard model, the acceleration share the profile plans with (the rest is the
steering's), how far the robot may fall behind the desired pose. :class:`Limits` is the one
derivation of the motion limits from the profile that the controllers and models start from.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from optctl.core.config import param
from optctl.core.geometry import point_segment_distance, polygon_edges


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
    actuator_lag_s: float = param(0.1, lo=0.01, hi=5.0,
                                  doc="the wheels' first-order speed lag: the simulator's "
                                      "truth, what the MPC and the collision guard model")
    authority_fraction: float = param(0.9, lo=0.1, hi=1.0,
                                      doc="share of the acceleration limits the speed "
                                          "profile plans with (and steering previews); the "
                                          "rest is steering's room to correct errors")
    max_following_error_m: float = param(1.0, lo=0.01, hi=100.0,
                                         doc="the robot further than this from the desired "
                                             "pose has fallen behind (held by the collision "
                                             "guard, stalled, pushed): the speed profiler "
                                             "brakes the desired pose to rest and, after "
                                             "planner.behind_replan_s, the planner plans "
                                             "again from where the robot is")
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
        return min(point_segment_distance((0.0, 0.0), a, b)
                   for a, b in polygon_edges(self.footprint))

    @property
    def circumscribed_radius_m(self) -> float:
        return max(math.hypot(x, y) for x, y in self.footprint)


@dataclass(frozen=True, slots=True)
class Limits:
    """The robot-wide motion limits, read from a :class:`RobotProfile` in one place
    (:meth:`from_robot`); the speed profile, the controllers and the base models start here."""

    track_width_m: float
    max_speed_mps: float
    max_spin_radps: float
    max_accel_mps2: float
    max_decel_mps2: float
    max_spin_accel_radps2: float
    max_lateral_accel_mps2: float
    max_wheel_speed_mps: float
    max_jerk_mps3: float

    @classmethod
    def from_robot(cls, robot: RobotProfile) -> Limits:
        return cls(robot.track_width_m, robot.max_speed_mps, robot.max_spin_radps,
                   robot.max_accel_mps2, robot.max_decel_mps2, robot.max_spin_accel_radps2,
                   robot.max_lateral_accel_mps2, robot.max_wheel_speed_mps,
                   robot.max_jerk_mps3)

    @classmethod
    def planned(cls, robot: RobotProfile) -> Limits:
        """What the speed profile plans with: ``robot.authority_fraction`` of the
        accelerations (steering previews the same braking curve)."""
        return cls.from_robot(robot).scaled(robot.authority_fraction)

    def scaled(self, fraction: float) -> Limits:
        """Accelerations (linear and spin) times ``fraction``; speeds and jerk kept."""
        return replace(self, max_accel_mps2=self.max_accel_mps2 * fraction,
                       max_decel_mps2=self.max_decel_mps2 * fraction,
                       max_spin_accel_radps2=self.max_spin_accel_radps2 * fraction)

    @property
    def spin_jerk_radps3(self) -> float:
        """Spin jerk with the same ramp time (accel / jerk) as the forward motion."""
        return self.max_jerk_mps3 * self.max_spin_accel_radps2 / self.max_accel_mps2

    @property
    def wheel_accel_mps2(self) -> float:
        """Each wheel's acceleration a base needs to do what these limits allow: the larger
        of acceleration and deceleration plus what the spin acceleration needs."""
        return (max(self.max_accel_mps2, self.max_decel_mps2)
                + self.max_spin_accel_radps2 * (self.track_width_m / 2))

