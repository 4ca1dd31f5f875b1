"""The simulated differential-drive base: a plain model and the physics node around it.

:class:`DiffDriveModel` (no bus, importable by closed-loop control tests) turns a (speed,
spin) command into wheel-speed commands, clips them to the wheel limit (both wheels scaled
together, so the turn radius is kept), passes them through a first-order actuator lag and
the wheels' acceleration limits, multiplies the true wheel speeds by seeded noise (slip)
and integrates the pose exactly along the arc the wheels drive in each step.

:class:`SimRobot` is the node: it reads ``cmd_vel``, steps the model at the physics rate,
stops the robot at the first contact of its real footprint with the world (it never
passes through), counts contacts and publishes ``sim/ground_truth``.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from optctl.core.kinematics import arc_step, body_velocity, wheel_split
from optctl.core.messages import GroundTruth, VelocityCommand
from optctl.core.node import Node
from optctl.core.robot import Limits, RobotProfile
from robot_io.sim.params import SimParams
from robot_io.sim.world import World

DEADMAN_S = 0.25  # a command older than this stops the wheels (a lost link must not run on)


@dataclass(frozen=True, slots=True)
class DiffDriveState:
    """True state: pose (m, rad), body ground speed/spin, wheel speeds and cumulative wheel
    rotation in metres (what encoders count; slip makes the ground travel differ)."""

    x: float = 0.0
    y: float = 0.0
    psi: float = 0.0
    left_speed_mps: float = 0.0
    right_speed_mps: float = 0.0
    left_distance_m: float = 0.0
    right_distance_m: float = 0.0
    speed: float = 0.0
    spin: float = 0.0


class DiffDriveModel:
    """Differential-drive kinematics with actuator lag, acceleration limits and slip noise.

    ``lag_s`` is the wheels' first-order time constant (0: none; by default the profile's
    ``actuator_lag_s``); ``wheel_accel_mps2`` is each wheel's acceleration limit, by default
    :attr:`Limits.wheel_accel_mps2` of the profile, so anything the profile allows the plant
    can do (``math.inf``: no limit). Non-finite commands or a negative ``dt`` raise ValueError.
    ``wheel_noise`` is the relative 1-sigma noise of the true wheel speeds (0: exact).
    """

    def __init__(self, profile: RobotProfile, lag_s: float | None = None,
                 wheel_noise: float = 0.0,
                 rng: np.random.Generator | None = None, wheel_accel_mps2: float | None = None,
                 state: DiffDriveState | None = None):
        self.profile = profile
        self.track_m = profile.track_width_m
        self.wheel_limit_mps = profile.max_wheel_speed_mps
        self.lag_s = float(profile.actuator_lag_s if lag_s is None else lag_s)
        self.wheel_noise = float(wheel_noise)
        self.rng = rng if rng is not None else np.random.default_rng(0)
        if wheel_accel_mps2 is None:
            wheel_accel_mps2 = Limits.from_robot(profile).wheel_accel_mps2
        self.wheel_accel_mps2 = float(wheel_accel_mps2)
        self.state = state if state is not None else DiffDriveState()
        self.time_s = 0.0
        self.last_motion = (0.0, 0.0)  # mean (speed, spin) over the last proposed step
        #: what brings the state up to a time before a device samples it (set by the
        #: physics node; None: the state is what the last step left)
        self.catch_up: Callable[[float], None] | None = None

    def state_at(self, now: float) -> DiffDriveState:
        """The true state for a device sampling at ``now``: a device is never handed a
        state older than the physics rate, whichever thread the scheduler ran last."""
        if self.catch_up is not None:
            self.catch_up(now)
        return self.state

    def reset(self, x: float, y: float, psi: float) -> DiffDriveState:
        """Put the robot at rest at (x, y, psi); wheel travel restarts from zero."""
        self.state = DiffDriveState(x=x, y=y, psi=psi)
        return self.state

    def wheel_commands(self, speed_cmd: float, spin_cmd: float) -> tuple[float, float]:
        """(left, right) wheel speeds for a body command, scaled into the wheel limit."""
        return wheel_split(speed_cmd, spin_cmd, self.track_m, self.wheel_limit_mps)

    def _wheel(self, current: float, target: float, dt: float) -> float:
        if self.lag_s > 0:
            target = target + (current - target) * math.exp(-dt / self.lag_s)
        step = self.wheel_accel_mps2 * dt
        return current + min(max(target - current, -step), step)

    def propose(self, dt: float, speed_cmd: float, spin_cmd: float) -> DiffDriveState:
        """The state after ``dt`` under a command, without committing it (draws noise)."""
        if not (dt >= 0 and math.isfinite(dt) and math.isfinite(speed_cmd)
                and math.isfinite(spin_cmd)):
            raise ValueError(f"bad step: dt={dt}, speed={speed_cmd}, spin={spin_cmd}")
        s = self.state
        left_cmd, right_cmd = self.wheel_commands(speed_cmd, spin_cmd)
        left = self._wheel(s.left_speed_mps, left_cmd, dt)
        right = self._wheel(s.right_speed_mps, right_cmd, dt)
        slip_left = slip_right = 1.0
        if self.wheel_noise > 0:
            noise = self.rng.standard_normal(2) * self.wheel_noise
            slip_left, slip_right = 1.0 + float(noise[0]), 1.0 + float(noise[1])
        # the wheels ramp linearly over the step; their mean ground speed drives the arc
        mean_left = 0.5 * (s.left_speed_mps + left) * slip_left
        mean_right = 0.5 * (s.right_speed_mps + right) * slip_right
        speed, spin = body_velocity(mean_left, mean_right, self.track_m)
        self.last_motion = (speed, spin)
        x, y, psi = arc_step(s.x, s.y, s.psi, speed, spin, dt)
        true_speed, true_spin = body_velocity(left * slip_left, right * slip_right,
                                              self.track_m)
        return DiffDriveState(
            x=x, y=y, psi=math.remainder(psi, 2 * math.pi),
            left_speed_mps=left, right_speed_mps=right,
            left_distance_m=s.left_distance_m + 0.5 * (s.left_speed_mps + left) * dt,
            right_distance_m=s.right_distance_m + 0.5 * (s.right_speed_mps + right) * dt,
            speed=true_speed, spin=true_spin)

    def commit(self, state: DiffDriveState, dt: float) -> DiffDriveState:
        self.state = state
        self.time_s += dt
        return state

    def step(self, dt: float, speed_cmd: float, spin_cmd: float) -> DiffDriveState:
        """Advance ``dt`` seconds under a (speed m/s, spin rad/s) command; the new state."""
        return self.commit(self.propose(dt, speed_cmd, spin_cmd), dt)


class SimRobot(Node):
    """Physics node: ``cmd_vel`` in, ``sim/ground_truth`` out at ``physics_rate_hz``.

    A contact of the footprint with the world stops the robot where it first touched
    (found by bisection along the step's arc) with its wheels at rest; ``collisions``
    counts contacts (a new one each time the robot touches after having been free) and
    ``collided`` stays true while a command keeps pushing into the obstacle.
    """

    def __init__(self, params: SimParams, profile: RobotProfile, world: World,
                 model: DiffDriveModel, *, cmd_topic: str = "cmd_vel",
                 truth_topic: str = "sim/ground_truth", name: str = "sim_robot"):
        super().__init__(name, rate_hz=params.physics_rate_hz)
        self.world = world
        self.model = model
        self.footprint = np.asarray(profile.footprint, dtype=np.float64)
        self.cmd = self.subscribe(cmd_topic, VelocityCommand, depth=1)
        self.truth = self.advertise(truth_topic, GroundTruth)
        self.collisions = 0
        self.in_contact = False
        self.rejected: dict[str, int] = {"non_finite_cmd": 0, "time_backwards": 0}
        self._last_now: float | None = None
        self._command = (0.0, 0.0, -math.inf)  # speed, spin, stamp
        self.period_s = 1.0 / params.physics_rate_hz
        self._lock = threading.Lock()
        self._sampled_ahead = False  # a device advanced the physics past the last step
        model.catch_up = self.catch_up

    def _read_command(self, now: float) -> tuple[float, float]:
        for cmd in self.cmd.take():
            if not isinstance(cmd, VelocityCommand) or not (
                    math.isfinite(cmd.speed) and math.isfinite(cmd.spin)
                    and math.isfinite(cmd.stamp)):
                self.rejected["non_finite_cmd"] += 1
                continue
            self._command = (cmd.speed, cmd.spin, cmd.stamp)
        speed, spin, stamp = self._command
        if now - stamp > DEADMAN_S:
            return 0.0, 0.0
        return speed, spin

    def step(self, now: float) -> None:
        with self._lock:
            if self._last_now is not None and now < self._last_now:
                if not self._sampled_ahead:
                    self.rejected["time_backwards"] += 1
                    return
                now = self._last_now  # a device's sample already took the physics here
            else:
                self._physics(now)
            self._sampled_ahead = False
            s = self.model.state
            self.truth.publish(GroundTruth(stamp=now, x=s.x, y=s.y, psi=s.psi, speed=s.speed,
                                           spin=s.spin, collided=self.in_contact))

    def catch_up(self, now: float) -> None:
        """Advance to ``now`` if the last step is more than a physics period old: on the
        wall clock this thread may be late (an overloaded computer), and a device must not
        stamp a stale pose with the present time (a real robot's physics is never late)."""
        with self._lock:
            if self._last_now is not None and now - self._last_now > self.period_s + 1e-9:
                self._physics(now)
                self._sampled_ahead = True

    def _physics(self, now: float) -> None:
        dt = 0.0 if self._last_now is None else now - self._last_now
        self._last_now = now
        speed_cmd, spin_cmd = self._read_command(now)
        if dt > 0:
            self._advance(now, dt, speed_cmd, spin_cmd)

    def _advance(self, now: float, dt: float, speed_cmd: float, spin_cmd: float) -> None:
        model = self.model
        start = model.state
        proposed = model.propose(dt, speed_cmd, spin_cmd)
        speed, spin = model.last_motion
        fraction = self.world.free_fraction(self.footprint, start.x, start.y, start.psi,
                                            speed, spin, dt, now)
        if fraction == 1.0:
            model.commit(proposed, dt)
            self.in_contact = False
            return
        if not self.in_contact:
            self.collisions += 1
        self.in_contact = True
        x, y, psi = arc_step(start.x, start.y, start.psi, speed, spin, fraction * dt)
        model.commit(DiffDriveState(
            x=x, y=y, psi=math.remainder(psi, 2 * math.pi),
            left_distance_m=start.left_distance_m
            + fraction * (proposed.left_distance_m - start.left_distance_m),
            right_distance_m=start.right_distance_m
            + fraction * (proposed.right_distance_m - start.right_distance_m)), dt)
