"""The differential-drive base: limits, deadman, encoders -> odom_raw, the RoboClaw backend."""

from __future__ import annotations

import math

import pytest

from optctl.core.bus import Bus
from optctl.core.errors import UserError
from optctl.core.messages import VelocityCommand
from optctl.core.robot import RobotProfile
from robot_io.base import DiffDriveBase, RoboclawMotors, SimulatedMotors, wheel_speeds
from robot_io.driver_params import DriversParams
from robot_io.sim.robot import DiffDriveModel

PROFILE = RobotProfile()
RATE_HZ = 50.0


def _base(lag_s: float = 0.0, accel=math.inf):
    params = DriversParams(base_rate_hz=RATE_HZ)
    model = DiffDriveModel(PROFILE, lag_s=lag_s, wheel_accel_mps2=accel)
    bus = Bus()
    node = DiffDriveBase(params, PROFILE, SimulatedMotors(model)).bind(bus)
    odom = []
    bus.on("odom_raw", odom.append)
    return node, model, bus, odom


def test_wheel_speeds_respect_profile_limits():
    half = PROFILE.track_width_m / 2
    assert wheel_speeds(0.5, 0.0, PROFILE) == (0.5, 0.5)
    left, right = wheel_speeds(5.0, 0.0, PROFILE)  # speed clipped to max_speed_mps
    assert left == right == PROFILE.max_speed_mps
    left, right = wheel_speeds(0.0, 9.0, PROFILE)  # spin clipped to max_spin_radps
    assert right == pytest.approx(PROFILE.max_spin_radps * half) and left == -right
    left, right = wheel_speeds(1.0, 1.2, PROFILE)  # 1.339 m/s outside wheel: scaled
    assert max(abs(left), abs(right)) == pytest.approx(PROFILE.max_wheel_speed_mps)
    assert (right - left) / PROFILE.track_width_m / ((left + right) / 2) == pytest.approx(1.2)


def test_deadman_stops_wheels_within_quarter_second():
    node, model, bus, _ = _base()
    k = 0
    last_command_s = 1.0
    stopped_at = None
    while k / RATE_HZ < 2.0:
        now = k / RATE_HZ
        if now <= last_command_s + 1e-9:
            bus.publish("cmd_vel", VelocityCommand(now, 0.5, 0.2))
        node.step(now)
        if now > last_command_s and stopped_at is None and node.wheel_targets == (0.0, 0.0):
            stopped_at = now
        k += 1
    assert node.deadman_stops == 1
    assert stopped_at is not None and stopped_at - last_command_s <= 0.25
    assert stopped_at - last_command_s >= 0.25 - 2 / RATE_HZ  # not stopping needlessly early
    # the simulated wheels (no lag) are at rest from the step after the stop command
    assert model.state.left_speed_mps == model.state.right_speed_mps == 0.0


def test_deadman_with_actuator_lag_decays_wheels():
    node, model, bus, _ = _base(lag_s=0.1, accel=5.0)
    for k in range(50):
        bus.publish("cmd_vel", VelocityCommand(k / RATE_HZ, 0.8, 0.0))
        node.step(k / RATE_HZ)
    moving = model.state.left_speed_mps
    for k in range(50, 100):
        node.step(k / RATE_HZ)
    assert moving > 0.5 and abs(model.state.left_speed_mps) < 0.01


def test_odometry_from_encoders_and_rejected_commands():
    node, model, bus, odom = _base()
    for k in range(101):  # 2 s at 0.5 m/s straight
        bus.publish("cmd_vel", VelocityCommand(k / RATE_HZ, 0.5, 0.0))
        node.step(k / RATE_HZ)
    last = odom[-1]
    assert last.left_distance_m == pytest.approx(1.0 - 0.5 * 0.5 / RATE_HZ)  # first step ramps
    assert last.right_speed_mps == pytest.approx(0.5)
    assert math.isnan(last.gyro_z)
    bus.publish("cmd_vel", VelocityCommand(2.02, math.nan, 0.0))
    node.step(2.02)
    assert node.rejected["non_finite_command"] == 1
    assert node.wheel_targets == (0.5, 0.5)  # the last good command still holds


class FakeRoboclaw:
    """The subset of basicmicro.Basicmicro the backend uses, with encoders that integrate."""

    def __init__(self, fail_reads: bool = False):
        self.speeds = (0, 0)
        self.counts = [0.0, 0.0]
        self.timeout = None
        self.closed = False
        self.fail_reads = fail_reads

    def SetTimeout(self, address, timeout):
        self.timeout = timeout
        return True

    def SpeedM1M2(self, address, m1, m2):
        self.speeds = (m1, m2)
        return True

    def advance(self, dt):
        self.counts[0] += self.speeds[0] * dt
        self.counts[1] += self.speeds[1] * dt

    def ReadEncM1(self, address):
        return (not self.fail_reads, int(self.counts[0]), 0)

    def ReadEncM2(self, address):
        return (not self.fail_reads, int(self.counts[1]), 0)

    def close(self):
        self.closed = True


def test_roboclaw_backend_counts_and_deadman():
    params = DriversParams(base_counts_per_m=2000.0, base_rate_hz=RATE_HZ)
    fake = FakeRoboclaw()
    motors = RoboclawMotors(params, controller=fake)
    assert fake.timeout == params.deadman_s  # hardware deadman set too
    bus = Bus()
    node = DiffDriveBase(params, PROFILE, motors).bind(bus)
    odom = []
    bus.on("odom_raw", odom.append)
    for k in range(51):
        bus.publish("cmd_vel", VelocityCommand(k / RATE_HZ, 0.3, 0.0))
        node.step(k / RATE_HZ)
        fake.advance(1 / RATE_HZ)
    assert fake.speeds == (600, 600)  # 0.3 m/s * 2000 counts/m
    assert odom[-1].left_distance_m == pytest.approx(0.3, abs=1e-3)
    for k in range(51, 70):
        node.step(k / RATE_HZ)
    assert fake.speeds == (0, 0)
    node.close()
    assert fake.closed


def test_roboclaw_read_failures_are_counted():
    params = DriversParams()
    node = DiffDriveBase(params, PROFILE, RoboclawMotors(params, FakeRoboclaw(True)))
    node.bind(Bus())
    node.step(0.0)
    node.step(0.02)
    assert node.rejected["encoder_read"] == 2


def test_roboclaw_missing_port_is_a_user_error(tmp_path):
    with pytest.raises(UserError, match="does not exist"):
        RoboclawMotors(DriversParams(base_port=str(tmp_path / "ttyACM9")))


def test_roboclaw_permission_denied_is_a_user_error(tmp_path, monkeypatch):
    port = tmp_path / "ttyACM0"
    port.write_bytes(b"")
    monkeypatch.setattr("robot_io.base.os.access", lambda path, mode: False)
    with pytest.raises(UserError, match="dialout"):
        RoboclawMotors(DriversParams(base_port=str(port)))


def test_roboclaw_that_does_not_answer_is_a_user_error():
    import os
    import tty

    master, slave = os.openpty()
    try:
        tty.setraw(master)
        with pytest.raises(UserError, match="no RoboClaw answers"):
            RoboclawMotors(DriversParams(base_port=os.ttyname(slave)))
    finally:
        os.close(master)
        os.close(slave)
