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
(full maps and the tiles between them, :class:`perception.cspace_input.CSpaceInput`) with
the planner's own check (:class:`planning.footprint.FootprintPolicy`).

A command whose sweep is free passes; the guard's own stop then stays possible at the next
command. Otherwise it sends, of "spin only" (forward speed dropped) and "stop", the first
whose braking sweep is free, or else the one that meets the obstacle latest (the best
stop left). The footprint is padded (``footprint_padding_m``: what the estimate may be
off by); the policy's escape rule lets a robot inside its padding already move on but not
get closer, and one whose bare body the map shows touching (pushed, or the map moved) take
a command that gets it clear and keeps it clear; such a way out is rolled out with the
command held ``escape_s``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numba as nb
import numpy as np

from optctl.core.config import param
from optctl.core.kinematics import arc_step, body_velocity, wheel_split
from optctl.core.messages import CSpaceGrid, PoseEstimate, Status, VelocityCommand
from optctl.core.node import Node
from optctl.core.robot import Limits, RobotProfile
from perception.cspace_input import CSPACE_TOPICS, CSpaceInput
from planning.footprint import FootprintPolicy


@dataclass(frozen=True)
class CollisionGuardParams:
    hold_s: float = param(0.1, lo=0.0, hi=5.0,
                          doc="each command is rolled out held this long, then braking to "
                              "rest, against the maps")
    wheel_accel_mps2: float | None = param(None, lo=0.0, hi=100.0, open_lo=True,
                                           doc="each wheel's acceleration limit; None: "
                                               "max(accel, decel) + max_spin_accel * track "
                                               "/ 2, what the profile's limits need (the "
                                               "wheels' lag is robot.actuator_lag_s)")
    max_rollout_s: float = param(5.0, lo=0.1, hi=60.0,
                                 doc="a rollout ends here even if the base is not at rest")
    padding_steps: int = param(4, lo=1, hi=100,
                               doc="padding levels the guard keeps where the robot is inside "
                                   "its padding already: the most that fits there, along "
                                   "the whole rollout (footprint.escape_m does not apply)")
    escape_s: float = param(1.0, lo=0.0, hi=10.0,
                            doc="the bare body touching on the map already, a way out is "
                                "rolled out with the command held this long (the escape "
                                "rule itself is the footprint policy's)")


#: integration step of a rollout (the simulated base's physics period)
STEP_S = 0.01
#: a wheel this slow has (with its lag) less than a millimetre left to travel
REST_MPS = 0.01
#: the robot's own kinematics (:mod:`optctl.core.kinematics`), compiled for the rollout
_arc_step = nb.njit(cache=True)(arc_step)
_body_velocity = nb.njit(cache=True)(body_velocity)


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
        # the wheels ramp linearly over the step; their mean speeds drive the arc
        speed, spin = _body_velocity(0.5 * (left + new_left), 0.5 * (right + new_right), track)
        x, y, psi = _arc_step(x, y, psi, speed, spin, dt)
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
        limits = Limits.from_robot(profile)
        accel = params.wheel_accel_mps2
        if accel is None:  # a base that meets the profile's limits can do at least this
            accel = limits.wheel_accel_mps2
        return cls(limits.track_width_m, limits.max_wheel_speed_mps, accel,
                   profile.actuator_lag_s)

    def wheels(self, speed: float, spin: float) -> tuple[float, float]:
        """(left, right) for a body command, scaled together into the wheel limit."""
        return wheel_split(speed, spin, self.track_m, self.wheel_limit_mps)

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
                 status_topic: str = "collision_guard/status", name: str = "collision_guard",
                 policy: FootprintPolicy | None = None):
        super().__init__(name, rate_hz=None)
        self.params = params
        #: whether the body fits (default: the shipped footprint policy)
        self.policy = (policy if policy is not None else
                       FootprintPolicy.for_rollouts(profile, padding_steps=params.padding_steps))
        self.base = BaseModel.from_params(params, profile)
        self.base.sweep((0.0, 0.0, 0.0), 0.0, 0.0, (0.0, 0.0), 0.0, STEP_S, 1.0, 1.0)  # jit now
        self.cmd_in = self.subscribe(cmd_in_topic, VelocityCommand, depth=4)
        self.pose_in = self.subscribe(pose_topic, PoseEstimate)
        # full maps only, as before this input was shared: with tiles at their rate the
        # guard vetoes what the planner (on full maps) still plans through, and a corridor
        # of the scenario suite is no longer reached; the guard's own inputs are redone on
        # raw sensor points (issue "Safety channel on raw sensors")
        self.cspace = CSpaceInput(self, cspace_topics, tiles=False)
        self.cmd_out = self.advertise(cmd_topic, VelocityCommand)
        self.status_out = self.advertise(status_topic, Status, latched=True)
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
                               grid.resolution_m / 2, self.policy.circumscribed_radius_m)

    def first_hit(self, grid: CSpaceGrid, pose, command: tuple[float, float]) -> float:
        """Poses of the sweep (each ``resolution / 2`` of motion) before it first meets an
        obstacle; inf if it never does. The sweep starts where the robot is, so the footprint
        policy's escape rule applies: closer than its padding to an obstacle already (the map
        moved, or the estimate), the robot keeps the clearance it has; one whose bare body
        touches (pushed) may take a way out, judged on the command held ``escape_s``."""
        poses = self.sweep(grid, pose, command)
        escaping = self.policy.fitting_level(grid, poses[0]) is None
        if escaping:
            poses = self.sweep(grid, pose, command, self.params.escape_s)
        hits = self.policy.hits(grid, poses, first_only=True, from_robot=True)
        if not hits.any():
            return math.inf
        return 0.0 if escaping else float(np.argmax(hits))  # a way out that touches again: no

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
        grid = self.cspace.grid()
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
