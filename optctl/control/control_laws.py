"""Steering controllers behind one small interface: Newman's saturated linear law and pure
pursuit here, the MPC in :mod:`optctl.mpc`.

Every controller takes the measured pose and a :class:`Reference` (the crawler's desired pose
plus the reference speed and spin over a short horizon) and returns a :class:`Command`.
Errors are taken in the path frame at the desired pose (DESIGN.md §5): following error
``e_s`` along the desired heading (> 0: ahead), lateral offset ``e_d`` (> 0: left of the
path), heading error ``e_psi`` (radians, also on spins). :func:`saturate` applies the same
speed, spin, rate and wheel limits to every controller's output, so the baselines compared
with the MPC run under the same limits.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from optctl.core.geometry import to_local, wrap_angle
from optctl.core.robot import Limits


@dataclass(frozen=True, slots=True)
class ControlLimits:
    """Command limits: m/s, rad/s and their rates; ``dt_s`` is the command period."""

    max_speed_mps: float
    min_speed_mps: float
    max_spin_radps: float
    max_accel_mps2: float
    max_decel_mps2: float
    max_spin_accel_radps2: float
    max_wheel_speed_mps: float
    track_width_m: float
    dt_s: float

    @classmethod
    def from_robot(cls, robot, dt_s: float, reverse_speed_mps: float = 0.0) -> ControlLimits:
        """The profile's :class:`Limits`, a command period and the reverse speed allowed."""
        lim = Limits.from_robot(robot)
        return cls(lim.max_speed_mps, -reverse_speed_mps, lim.max_spin_radps,
                   lim.max_accel_mps2, lim.max_decel_mps2, lim.max_spin_accel_radps2,
                   lim.max_wheel_speed_mps, lim.track_width_m, dt_s)


@dataclass(frozen=True, slots=True)
class Reference:
    """Desired pose now and reference speed/spin over the horizon (index 0 = now).

    ``carrot`` is a path point a look-ahead distance ahead (pure pursuit); ``spin`` True
    while the desired state is on a spin-in-place segment.
    """

    x: float
    y: float
    psi: float
    speed: np.ndarray
    spin_rate: np.ndarray
    spin: bool = False
    carrot: tuple[float, float] | None = None


@dataclass(frozen=True, slots=True)
class Pose:
    """Measured pose and, if known, the actual speed and spin."""

    x: float
    y: float
    psi: float
    speed: float = 0.0
    spin: float = 0.0


@dataclass(frozen=True, slots=True)
class Command:
    """A controller's output; ``source`` names who computed it (``mpc``, ``linear``, a
    fallback reason), ``solve_ms`` the solver's wall time when there is one."""

    speed: float
    spin: float
    source: str
    solve_ms: float = 0.0


class Controller(Protocol):
    """What the steering node needs from a controller."""

    name: str

    def command(self, pose: Pose, ref: Reference, last: tuple[float, float]) -> Command:
        """The command for this period; ``last`` is the previous (speed, spin) command."""

    def reset(self) -> None:
        """Forget warm-start state (a new path, a restart)."""


def path_errors(pose: Pose, ref: Reference) -> tuple[float, float, float]:
    """(e_s, e_d, e_psi) of ``pose`` in the frame of the desired pose."""
    e_s, e_d = to_local(ref.x, ref.y, ref.psi, pose.x, pose.y)
    return e_s, e_d, wrap_angle(pose.psi - ref.psi)


def saturate(speed: float, spin: float, last: tuple[float, float],
             limits: ControlLimits) -> tuple[float, float]:
    """Clamp to the rate limits around ``last``, the speed/spin bounds, then the wheels.

    The wheel limit |v ± w·track/2| <= W is met by scaling v and w together, which keeps
    the commanded curvature (the path stays the same, only slower).
    """
    dt = limits.dt_s
    v_last, w_last = last
    speed = min(max(speed, v_last - limits.max_decel_mps2 * dt),
                v_last + limits.max_accel_mps2 * dt)
    spin = min(max(spin, w_last - limits.max_spin_accel_radps2 * dt),
               w_last + limits.max_spin_accel_radps2 * dt)
    speed = min(max(speed, limits.min_speed_mps), limits.max_speed_mps)
    spin = min(max(spin, -limits.max_spin_radps), limits.max_spin_radps)
    wheel = abs(speed) + abs(spin) * 0.5 * limits.track_width_m
    if wheel > limits.max_wheel_speed_mps:
        scale = limits.max_wheel_speed_mps / wheel
        speed, spin = speed * scale, spin * scale
    return speed, spin


@dataclass
class LinearLaw:
    """Newman's saturated linear steering law.

    With k_d = 1/L² and k_psi = 2/L the lateral error obeys e'' + k_psi e' + k_d e = 0 in
    path length: critically damped over a length L. The lateral term is a heading offset
    -(k_d/k_psi)·e_d saturated at ``max_heading_correction_rad``, so a robot far from its
    desired state turns toward the path at a bounded angle instead of spinning. Speed is
    corrected by the following error; on spins only heading is controlled.
    """

    limits: ControlLimits
    length_m: float = 0.8
    following_gain: float = 1.0
    spin_gain: float = 3.0
    max_heading_correction_rad: float = 0.8
    min_gain_speed_mps: float = 0.1
    name: str = "linear"

    def __post_init__(self):
        self.k_d = 1.0 / self.length_m ** 2
        self.k_psi = 2.0 / self.length_m

    def command(self, pose: Pose, ref: Reference, last: tuple[float, float]) -> Command:
        e_s, e_d, e_psi = path_errors(pose, ref)
        v_ref, w_ref = float(ref.speed[0]), float(ref.spin_rate[0])
        speed = v_ref - self.following_gain * e_s
        if ref.spin:
            spin = w_ref - self.spin_gain * e_psi
        else:
            bound = self.max_heading_correction_rad
            correction = min(max(-(self.k_d / self.k_psi) * e_d, -bound), bound)
            gain_speed = max(abs(speed), self.min_gain_speed_mps)
            spin = w_ref + self.k_psi * gain_speed * wrap_angle(correction - e_psi)
        speed, spin = saturate(speed, spin, last, self.limits)
        return Command(speed, spin, self.name)

    def reset(self) -> None:
        """The law keeps no state."""


@dataclass
class PurePursuit:
    """Pure pursuit of the reference's carrot: curvature 2·y_c/d² in the robot frame.

    Speed comes from the reference, corrected by the following error like the linear law;
    without a carrot (and on spins) it defers to the linear law.
    """

    limits: ControlLimits
    following_gain: float = 1.0
    name: str = "pure_pursuit"
    _spin_law: LinearLaw = field(init=False)

    def __post_init__(self):
        self._spin_law = LinearLaw(self.limits, following_gain=self.following_gain)

    def command(self, pose: Pose, ref: Reference, last: tuple[float, float]) -> Command:
        if ref.spin or ref.carrot is None:
            out = self._spin_law.command(pose, ref, last)
            return Command(out.speed, out.spin, self.name)
        e_s, _, _ = path_errors(pose, ref)
        speed = float(ref.speed[0]) - self.following_gain * e_s
        x_c, y_c = to_local(pose.x, pose.y, pose.psi, ref.carrot[0], ref.carrot[1])
        d2 = x_c * x_c + y_c * y_c
        curvature = 2.0 * y_c / d2 if d2 > 1e-9 else 0.0
        speed, spin = saturate(speed, speed * curvature, last, self.limits)
        return Command(speed, spin, self.name)

    def reset(self) -> None:
        """Pure pursuit keeps no state."""
