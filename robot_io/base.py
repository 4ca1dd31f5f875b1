"""The differential-drive base: ``cmd_vel`` in, wheel speeds out, encoders -> ``odom_raw``.

:class:`DiffDriveBase` is the node; what turns the wheels is a small :class:`Motors`
backend: :class:`SimulatedMotors` (the simulator's :class:`DiffDriveModel`) or
:class:`RoboclawMotors` (a Basicmicro RoboClaw in packet-serial mode through Basicmicro's own
``basicmicro`` library). Speed and spin are clipped to the profile's limits and the wheel
speeds scaled together into the wheel limit, so the turn radius is kept. Deadman: when no
command has arrived for ``deadman_s`` the wheels are commanded to zero, early enough that
no step holds a stale command past the deadline (and the RoboClaw gets the same timeout in
its own serial-timeout setting, so a dead computer stops it too).
"""

from __future__ import annotations

import math
import os
from typing import Protocol

from basicmicro import Basicmicro

from optctl.core.errors import UserError
from optctl.core.kinematics import body_velocity, wheel_split
from optctl.core.messages import RawOdometry, VelocityCommand
from optctl.core.node import Node
from optctl.core.robot import RobotProfile
from robot_io.driver_params import DriversParams


def wheel_speeds(speed: float, spin: float, profile: RobotProfile) -> tuple[float, float]:
    """(left, right) wheel ground speeds for a body command within the profile's limits."""
    speed = min(max(speed, -profile.max_speed_mps), profile.max_speed_mps)
    spin = min(max(spin, -profile.max_spin_radps), profile.max_spin_radps)
    return wheel_split(speed, spin, profile.track_width_m, profile.max_wheel_speed_mps)


class Motors(Protocol):
    """What a base backend does: take wheel speeds, report cumulative wheel travel."""

    def set_wheel_speeds(self, left_mps: float, right_mps: float, now: float) -> None: ...

    def wheel_travel(self, now: float) -> tuple[float, float] | None:
        """Cumulative (left, right) travel in metres, or None when the read failed."""

    def close(self) -> None: ...


class SimulatedMotors:
    """Wheels of the simulator's model, stepped to the time of each command."""

    def __init__(self, model):
        self.model = model
        self._targets = (0.0, 0.0)
        self._time_s: float | None = None

    def _advance(self, now: float) -> None:
        if self._time_s is not None and now > self._time_s:
            left, right = self._targets
            self.model.step(now - self._time_s, *body_velocity(left, right, self.model.track_m))
        self._time_s = now if self._time_s is None else max(self._time_s, now)

    def set_wheel_speeds(self, left_mps: float, right_mps: float, now: float) -> None:
        self._advance(now)
        self._targets = (left_mps, right_mps)

    def wheel_travel(self, now: float) -> tuple[float, float]:
        self._advance(now)
        s = self.model.state
        return s.left_distance_m, s.right_distance_m

    def close(self) -> None:
        self._targets = (0.0, 0.0)


class RoboclawMotors:
    """A RoboClaw (M1 = left, M2 = right) via ``basicmicro``: speeds in encoder counts/s."""

    def __init__(self, params: DriversParams, controller=None):
        self.params = params
        self.address = params.base_address
        self.counts_per_m = params.base_counts_per_m
        self.errors = 0
        if controller is None:
            controller = self._connect(params)
        self.controller = controller
        # the controller's own deadman: no valid packet for this long -> motors stop
        controller.SetTimeout(self.address, params.deadman_s)

    @staticmethod
    def _connect(params: DriversParams):
        port = params.base_port
        if not os.path.exists(port):
            raise UserError(f"motor controller port {port} does not exist (is the RoboClaw "
                            "plugged in? see ls /dev/serial/by-id)")
        if not os.access(port, os.R_OK | os.W_OK):
            raise UserError(f"permission denied on motor controller port {port} (add the "
                            "user to the 'dialout' group, then log in again)")
        controller = Basicmicro(port, params.base_baud)
        if not controller.Open():
            raise UserError(f"cannot open motor controller port {port}")
        ok, *_ = controller.ReadVersion(params.base_address)
        if not ok:
            controller.close()
            raise UserError(f"no RoboClaw answers at address {params.base_address} on {port} "
                            f"at {params.base_baud} baud (check packet-serial mode and baud)")
        return controller

    def set_wheel_speeds(self, left_mps: float, right_mps: float, now: float) -> None:
        ok = self.controller.SpeedM1M2(self.address, round(left_mps * self.counts_per_m),
                                       round(right_mps * self.counts_per_m))
        if not ok:
            self.errors += 1

    def wheel_travel(self, now: float) -> tuple[float, float] | None:
        ok_left, left, _ = self.controller.ReadEncM1(self.address)
        ok_right, right, _ = self.controller.ReadEncM2(self.address)
        if not (ok_left and ok_right):
            self.errors += 1
            return None
        return left / self.counts_per_m, right / self.counts_per_m

    def close(self) -> None:
        self.controller.SpeedM1M2(self.address, 0, 0)
        self.controller.close()


class DiffDriveBase(Node):
    """``cmd_vel`` -> wheel speeds (limits, deadman) -> motors; encoders -> ``odom_raw``.

    ``odom_raw`` has no gyro here (``gyro_z`` NaN); wheel speeds are the encoders' backward
    differences. Non-finite commands are counted in ``rejected`` and ignored.
    """

    def __init__(self, params: DriversParams, profile: RobotProfile, motors: Motors, *,
                 cmd_topic: str = "cmd_vel", odom_topic: str = "odom_raw"):
        super().__init__("base_driver", params.base_rate_hz)
        self.params = params
        self.profile = profile
        self.motors = motors
        self.cmd = self.subscribe(cmd_topic, VelocityCommand)
        self.out = self.advertise(odom_topic, RawOdometry)
        self.rejected = {"non_finite_command": 0, "encoder_read": 0}
        self.deadman_stops = 0
        self.wheel_targets = (0.0, 0.0)
        self._command: VelocityCommand | None = None
        self._command_time: float | None = None
        self._origin: tuple[float, float] | None = None
        self._last: tuple[float, float, float] | None = None  # (time, left, right)

    def _deadline_passed(self, now: float) -> bool:
        """True if holding the command until the next step would outlive the deadman."""
        if self._command_time is None:
            return True
        return now - self._command_time + 1.0 / self.rate_hz > self.params.deadman_s

    def step(self, now: float) -> None:
        for command in self.cmd.take():
            if math.isfinite(command.speed) and math.isfinite(command.spin):
                self._command, self._command_time = command, now
            else:
                self.rejected["non_finite_command"] += 1
        if self._command is not None and self._deadline_passed(now):
            self._command = None
            self.deadman_stops += 1
        if self._command is None:
            self.wheel_targets = (0.0, 0.0)
        else:
            self.wheel_targets = wheel_speeds(self._command.speed, self._command.spin,
                                              self.profile)
        self.motors.set_wheel_speeds(*self.wheel_targets, now)
        travel = self.motors.wheel_travel(now)
        if travel is None:
            self.rejected["encoder_read"] += 1
            return
        if self._origin is None:
            self._origin = travel
        left, right = travel[0] - self._origin[0], travel[1] - self._origin[1]
        v_left = v_right = 0.0
        if self._last is not None and now > self._last[0]:
            dt = now - self._last[0]
            v_left, v_right = (left - self._last[1]) / dt, (right - self._last[2]) / dt
        self._last = (now, left, right)
        self.out.publish(RawOdometry(stamp=now, left_distance_m=left, right_distance_m=right,
                                     left_speed_mps=v_left, right_speed_mps=v_right,
                                     gyro_z=math.nan))

    def close(self) -> None:
        self.motors.close()
