"""The last check before the wheels: never command a motion the base cannot stop from.

Steering follows the desired state, and near the end of a path or after a replan its
correction of a following error can move the robot where the speed profiler never
looked. The guard (Nav2's collision monitor, in small, with the dynamic window's rule that
a command is admissible only if the robot can still stop after it) rolls each command
forward with a model of the base, not as if it took effect at once: the wheels start at
the speeds the pose estimate gives, follow the command through their first-order lag and
acceleration limit for ``hold_s``, then brake to rest. That matters at speed: a robot
moving at 1 m/s needs a metre to stop, and while both wheels brake at their limit the
spin they had is kept, so a "spin only" or "stop" command still sweeps an arc. The real
footprint is tested along the whole sweep, stop included, against the fused C-space maps
with the planner's own check.

A command whose sweep is free passes; the guard's own stop then stays possible at the next
command. Otherwise it sends, of "spin only" (forward speed dropped) and "stop", the first
whose braking sweep is free, or else the one that meets the obstacle latest (the best
stop left). The footprint is padded (``footprint_padding_m``: what the estimate may be
off by); a robot inside its padding already may move on but not get closer, and one whose
bare body the map shows touching (pushed, or the map moved) may take a command that gets
it clear within ``escape_s`` and keeps it clear.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numba as nb
import numpy as np

from optctl.core.config import param
from optctl.core.messages import CSpaceGrid, Status, VelocityCommand
from optctl.core.node import Node
from optctl.core.robot import RobotProfile
from perception.fusion import MapFusion
from planning.footprint import FootprintChecker, padded


@dataclass(frozen=True)
class CollisionGuardParams:
    hold_s: float = param(0.1, lo=0.0, hi=5.0,
                          doc="each command is rolled out held this long, then braking to "
                              "rest, against the maps")
    actuator_lag_s: float = param(0.1, lo=0.0, hi=5.0,
                                  doc="the base's first-order wheel-speed lag (the rollout's)")
    wheel_accel_mps2: float | None = param(None, lo=0.0, hi=100.0, open_lo=True,
                                           doc="each wheel's acceleration limit; None: "
                                               "max(accel, decel) + max_spin_accel * track "
                                               "/ 2, what the profile's limits need")
    max_rollout_s: float = param(5.0, lo=0.1, hi=60.0,
                                 doc="a rollout ends here even if the base is not at rest")
    escape_s: float = param(1.0, lo=0.0, hi=10.0,
                            doc="the bare body touching on the map already, a command is "
                                "let through if held this long it gets clear and keeps so")


CSPACE_TOPICS = ("cspace/lidar", "cspace/sonar", "cspace/vision")
#: integration step of a rollout (the simulated base's physics period)
STEP_S = 0.01
#: a wheel this slow has (with its lag) less than a millimetre left to travel
REST_MPS = 0.01
#: steps of clearance inside the padding (a robot closer than its padding to an obstacle
#: may not get closer than the step it is at)
PADDING_STEPS = 4


@nb.njit(cache=True)
def _sweep(x, y, psi, left, right, target_left, target_right, hold_s, dt, decay, dv_max,
           track, max_s, rest, spacing, reach):
    """Poses (N, 3) of the base: wheels ``left``/``right`` follow the targets through the
    lag (``decay`` per step) and the rate limit (``dv_max`` per step) for ``hold_s``, then
    zero until at rest; a pose is kept whenever the footprint (``reach`` = circumscribed
    radius) may have moved ``spacing`` since the last one, and at the end."""
    n = int(max_s / dt) + 2
    out = np.empty((n, 3))
    out[0, 0], out[0, 1], out[0, 2] = x, y, psi
    kept = 1
    moved = 0.0
    t = 0.0
    for _ in range(n - 2):
        if t >= hold_s - 1e-12:
            target_left = 0.0
            target_right = 0.0
            if abs(left) < rest and abs(right) < rest:
                break
        new_left = target_left + (left - target_left) * decay
        new_left = left + min(max(new_left - left, -dv_max), dv_max)
        new_right = target_right + (right - target_right) * decay
        new_right = right + min(max(new_right - right, -dv_max), dv_max)
        speed = 0.25 * (left + new_left + right + new_right)
        spin = 0.5 * (right + new_right - left - new_left) / track
        dpsi = spin * dt
        if abs(dpsi) < 1e-9:
            mid = psi + 0.5 * dpsi
            x += speed * dt * math.cos(mid)
            y += speed * dt * math.sin(mid)
        else:
            r = speed / spin
            x += r * (math.sin(psi + dpsi) - math.sin(psi))
            y -= r * (math.cos(psi + dpsi) - math.cos(psi))
        psi += dpsi
        left, right = new_left, new_right
        t += dt
        moved += (abs(speed) + abs(spin) * reach) * dt
        if moved >= spacing:
            out[kept, 0], out[kept, 1], out[kept, 2] = x, y, psi
            kept += 1
            moved = 0.0
    if moved > 0.0:
        out[kept, 0], out[kept, 1], out[kept, 2] = x, y, psi
        kept += 1
    return out[:kept]


@dataclass(frozen=True)
class BaseModel:
    """A differential-drive base as the guard predicts it (no bus): per wheel a first-order
    lag and an acceleration limit, wheel speeds scaled into their limit together."""

    track_m: float
    wheel_limit_mps: float
    wheel_accel_mps2: float
    lag_s: float

    @classmethod
    def from_params(cls, params: CollisionGuardParams, profile: RobotProfile) -> BaseModel:
        accel = params.wheel_accel_mps2
        if accel is None:  # a base that meets the profile's limits can do at least this
            accel = (max(profile.max_accel_mps2, profile.max_decel_mps2)
                     + profile.max_spin_accel_radps2 * profile.track_width_m / 2)
        return cls(profile.track_width_m, profile.max_wheel_speed_mps, accel,
                   params.actuator_lag_s)

    def wheels(self, speed: float, spin: float) -> tuple[float, float]:
        """(left, right) for a body command, scaled together into the wheel limit."""
        half = self.track_m / 2
        left, right = speed - spin * half, speed + spin * half
        peak = max(abs(left), abs(right))
        if peak > self.wheel_limit_mps:
            left, right = left * self.wheel_limit_mps / peak, right * self.wheel_limit_mps / peak
        return left, right

    def sweep(self, pose: tuple[float, float, float], speed: float, spin: float,
              command: tuple[float, float], hold_s: float, max_s: float, spacing_m: float,
              reach_m: float) -> np.ndarray:
        """Poses (N, 3) from ``pose`` moving at (speed, spin): the command for ``hold_s``,
        then braking to rest (or ``max_s``), consecutive poses within ``spacing_m``."""
        left, right = self.wheels(speed, spin)
        target_left, target_right = self.wheels(*command)
        decay = math.exp(-STEP_S / self.lag_s) if self.lag_s > 0 else 0.0
        return _sweep(float(pose[0]), float(pose[1]), float(pose[2]), left, right,
                      target_left, target_right, hold_s, STEP_S, decay,
                      self.wheel_accel_mps2 * STEP_S, self.track_m, max_s, REST_MPS,
                      spacing_m, reach_m)


class CollisionGuard(Node):
    """``cmd_vel/steering`` + ``pose_actual`` + ``cspace/*`` -> ``cmd_vel``."""

    def __init__(self, params: CollisionGuardParams, profile: RobotProfile, *,
                 cmd_in_topic: str = "cmd_vel/steering", cmd_topic: str = "cmd_vel",
                 pose_topic: str = "pose_actual", cspace_topics: Sequence[str] = CSPACE_TOPICS,
                 status_topic: str = "collision_guard/status", name: str = "collision_guard"):
        super().__init__(name, rate_hz=None)
        self.params = params
        pad = profile.footprint_padding_m
        #: the padded footprint, then ever less padding, down to the bare body
        self.checkers = [FootprintChecker(padded(profile.footprint, pad * k / PADDING_STEPS),
                                          profile.inscribed_radius_m)
                         for k in range(PADDING_STEPS, -1 if pad > 0 else PADDING_STEPS - 1,
                                        -1)]
        self.checker = self.checkers[0]
        self.base = BaseModel.from_params(params, profile)
        self.base.sweep((0.0, 0.0, 0.0), 0.0, 0.0, (0.0, 0.0), 0.0, STEP_S, 1.0, 1.0)  # jit now
        self.fusion = MapFusion(unknown_cost=-1)
        self.cmd_in = self.subscribe(cmd_in_topic, depth=4)
        self.pose_in = self.subscribe(pose_topic)
        self.maps_in = [self.subscribe(t) for t in cspace_topics]
        self.cmd_out = self.advertise(cmd_topic)
        self.status_out = self.advertise(status_topic, latched=True)
        self.stops = 0
        self.spin_only = 0
        self._state = ""

    def sweep(self, grid: CSpaceGrid, pose, command: tuple[float, float],
              hold_s: float | None = None) -> np.ndarray:
        """The poses the base passes through under ``command`` (see the module doc)."""
        p = self.params
        speed = pose.speed if math.isfinite(pose.speed) else 0.0
        spin = pose.spin if math.isfinite(pose.spin) else 0.0
        return self.base.sweep((pose.x, pose.y, pose.psi), speed, spin, command,
                               p.hold_s if hold_s is None else hold_s, p.max_rollout_s,
                               grid.resolution_m / 2, self.checker.circumscribed_radius_m)

    def first_hit(self, grid: CSpaceGrid, pose, command: tuple[float, float]) -> float:
        """Poses of the sweep (each ``resolution / 2`` of motion) before it first meets an
        obstacle; inf if it never does. Closer than its padding to an obstacle already
        (the map moved, or the estimate), the robot keeps the clearance it has: the sweep
        is tested with the most padding (in ``PADDING_STEPS``) that fits where it is. A
        robot whose bare body touches (pushed) gets inf for a way out: held ``escape_s``,
        the command gets it clear and keeps it clear; 0 for anything else."""
        poses = self.sweep(grid, pose, command)
        for checker in self.checkers:
            hits = checker.hits(grid, poses, first_only=True)
            if not hits[0]:  # the whole footprint is tested at the first pose
                return float(np.argmax(hits)) if hits.any() else math.inf
        bare = self.checkers[-1]
        poses = self.sweep(grid, pose, command, self.params.escape_s)
        hits = bare.hits(grid, poses)
        clear = int(np.argmin(hits))
        out = not hits[clear:].any() and not bare.hits(grid, poses[-1:])[0]
        return math.inf if out else 0.0

    def guard(self, command: VelocityCommand, pose, grid: CSpaceGrid | None
              ) -> tuple[VelocityCommand, str]:
        """The command to send, and why it was changed ("" if it was not)."""
        if grid is None or pose is None or (command.speed == 0.0 and command.spin == 0.0):
            return command, ""
        if self.first_hit(grid, pose, (command.speed, command.spin)) == math.inf:
            return command, ""
        options = ((("spin_only", (0.0, command.spin)),) if command.spin != 0.0 else ()) + (
            ("stop", (0.0, 0.0)),)
        best, best_hit = "stop", -1.0
        for why, (speed, spin) in options:
            hit = self.first_hit(grid, pose, (speed, spin))
            if hit == math.inf:
                return VelocityCommand(command.stamp, speed, spin), why
            if hit >= best_hit:  # a tie goes to the plain stop (listed last)
                best, best_hit = why, hit
        spin = command.spin if best == "spin_only" else 0.0
        return VelocityCommand(command.stamp, 0.0, spin), best

    def step(self, now: float) -> None:
        pose = self.pose_in.latest()
        if pose is not None and not pose.is_finite:
            pose = None
        grid = self.fusion(sub.latest() for sub in self.maps_in)
        for command in self.cmd_in.take():
            out, why = self.guard(command, pose, grid)
            if why == "stop":
                self.stops += 1
            elif why == "spin_only":
                self.spin_only += 1
            self.cmd_out.publish(out)
            state = why or "clear"
            if state != self._state:
                self._state = state
                self.status_out.publish(Status(now, self.name, state,
                                               "command would touch an obstacle" if why
                                               else "", (("stops", self.stops),
                                                         ("spin_only", self.spin_only))))
