"""The differential-drive model and the physics node: arcs, lag, limits, collisions."""

from __future__ import annotations

import math

import numpy as np
import pytest

from optctl.core.bus import Bus
from optctl.core.messages import VelocityCommand
from optctl.core.robot import RobotProfile
from robot_io.sim.params import SimParams
from robot_io.sim.robot import DEADMAN_S, DiffDriveModel, DiffDriveState, SimRobot
from robot_io.sim.world import footprint_polygon, world_from_text

PROFILE = RobotProfile()
HALF_TRACK = PROFILE.track_width_m / 2


def cruising(v: float, w: float, x=0.0, y=0.0, psi=0.0) -> DiffDriveState:
    return DiffDriveState(x=x, y=y, psi=psi, left_speed_mps=v - w * HALF_TRACK,
                          right_speed_mps=v + w * HALF_TRACK, speed=v, spin=w)


@pytest.mark.parametrize("v, w", [(0.6, 0.5), (0.8, -0.3), (0.5, 0.0), (0.0, 1.0)])
def test_kinematics_match_closed_form_arc(v, w):
    x0, y0, psi0 = 1.0, -2.0, 0.7
    model = DiffDriveModel(PROFILE, lag_s=0.0, wheel_noise=0.0, wheel_accel_mps2=math.inf,
                           state=cruising(v, w, x0, y0, psi0))
    dt, steps = 0.01, 1000
    for _ in range(steps):
        s = model.step(dt, v, w)
    t = dt * steps
    if w == 0:
        expected = (x0 + v * t * math.cos(psi0), y0 + v * t * math.sin(psi0))
    else:
        expected = (x0 + v / w * (math.sin(psi0 + w * t) - math.sin(psi0)),
                    y0 - v / w * (math.cos(psi0 + w * t) - math.cos(psi0)))
    assert math.hypot(s.x - expected[0], s.y - expected[1]) < 1e-6
    assert math.remainder(s.psi - (psi0 + w * t), 2 * math.pi) == pytest.approx(0, abs=1e-9)
    # the wheels turned exactly their arc lengths
    assert s.left_distance_m == pytest.approx((v - w * HALF_TRACK) * t, abs=1e-9)
    assert s.right_distance_m == pytest.approx((v + w * HALF_TRACK) * t, abs=1e-9)


def test_actuator_lag_is_first_order():
    tau, v = 0.2, 0.5
    model = DiffDriveModel(PROFILE, lag_s=tau, wheel_accel_mps2=math.inf)
    dt = 0.01
    for k in range(1, 101):
        s = model.step(dt, v, 0.0)
        t = k * dt
        assert s.speed == pytest.approx(v * (1 - math.exp(-t / tau)), abs=1e-12)
    # distance is the integral of the first-order response (trapezoid within 1e-4 m)
    assert s.x == pytest.approx(v * (t - tau * (1 - math.exp(-t / tau))), abs=1e-4)


def test_wheel_acceleration_limit_and_wheel_speed_clip():
    model = DiffDriveModel(PROFILE, lag_s=0.0)
    accel = PROFILE.max_accel_mps2 + PROFILE.max_spin_accel_radps2 * HALF_TRACK
    assert model.wheel_accel_mps2 == pytest.approx(accel)
    dt = 0.01
    for k in range(1, 51):
        s = model.step(dt, 1.0, 0.0)
        assert s.speed == pytest.approx(min(accel * k * dt, 1.0), abs=1e-12)
    # a turn the wheels cannot reach is scaled into the limit, keeping its radius
    left, right = model.wheel_commands(1.0, 1.2)
    assert max(abs(left), abs(right)) == pytest.approx(PROFILE.max_wheel_speed_mps)
    assert (right - left) / PROFILE.track_width_m / ((left + right) / 2) == pytest.approx(1.2)


def test_wheel_noise_is_seeded_and_multiplicative():
    def run(seed):
        model = DiffDriveModel(PROFILE, lag_s=0.0, wheel_noise=0.05,
                               rng=np.random.default_rng(seed), wheel_accel_mps2=math.inf,
                               state=cruising(0.5, 0.0))
        return [model.step(0.01, 0.5, 0.0).speed for _ in range(2000)]

    a, b, c = run(1), run(1), run(2)
    assert a == b and a != c
    assert np.std(a) / 0.5 == pytest.approx(0.05 / math.sqrt(2), rel=0.1)


def _robot_node(world, lag=0.0):
    params = SimParams()
    model = DiffDriveModel(PROFILE, lag_s=lag)
    node = SimRobot(params, PROFILE, world, model)
    bus = Bus()
    node.bind(bus)
    truths = []
    bus.on("sim/ground_truth", truths.append)
    return node, model, bus, truths


def _drive(node, bus, speed, spin, seconds, start=0.0):
    dt = 1.0 / node.rate_hz
    for k in range(int(round(seconds / dt))):
        now = start + k * dt
        bus.publish("cmd_vel", VelocityCommand(now, speed, spin))
        node.step(now)
    return start + seconds


def test_footprint_collision_stops_robot_at_contact():
    # wall face at x = 5.0; the footprint's front edge is 0.7 m ahead of base_link
    world = world_from_text("walls: [{start: [5.05, -5], end: [5.05, 5], thickness_m: 0.1}]")
    node, model, bus, truths = _robot_node(world)
    model.reset(2.0, 0.0, 0.0)
    _drive(node, bus, 0.5, 0.0, 10.0)
    s = model.state
    assert node.collisions == 1
    assert truths[-1].collided
    assert s.x == pytest.approx(4.3, abs=1e-3) and s.x <= 4.3  # centre 0.7 m from the wall
    assert s.speed == 0.0
    # the centre alone is far from the wall: only the real footprint catches this
    assert not world.collides(footprint_polygon([(0.05, 0.05), (-0.05, 0.05),
                                                 (-0.05, -0.05), (0.05, -0.05)], s.x, 0, 0))
    # backing away frees it; driving in again is a second contact
    now = _drive(node, bus, -0.3, 0.0, 2.0, start=10.0)
    assert not truths[-1].collided and model.state.x < 4.0
    _drive(node, bus, 0.5, 0.0, 3.0, start=now)
    assert node.collisions == 2


def test_corner_touches_first_on_a_yawed_approach():
    world = world_from_text("walls: [{start: [5.05, -5], end: [5.05, 5], thickness_m: 0.1}]")
    node, model, bus, _ = _robot_node(world)
    psi = 0.3
    model.reset(2.0, 0.0, psi)
    _drive(node, bus, 0.0, 0.0, 0.1)  # let the node see the pose
    corners = footprint_polygon(PROFILE.footprint, 0.0, 0.0, psi)
    reach = corners[:, 0].max()  # the front-right corner's forward reach along x
    _drive(node, bus, 0.5, 0.0, 10.0, start=0.1)
    s = model.state
    assert node.collisions == 1
    placed = footprint_polygon(PROFILE.footprint, s.x, s.y, s.psi)
    assert placed[:, 0].max() == pytest.approx(5.0, abs=1e-3)
    assert s.x == pytest.approx(5.0 - reach, abs=1e-3) and 5.0 - s.x > 0.7


def test_deadman_stops_the_wheels_and_bad_commands_are_rejected():
    world = world_from_text("{}")
    node, model, bus, _ = _robot_node(world, lag=0.1)
    bus.publish("cmd_vel", VelocityCommand(0.0, 0.8, 0.0))
    dt = 1.0 / node.rate_hz
    speeds = []
    for k in range(100):
        node.step(k * dt)
        speeds.append(model.state.speed)
    # it accelerates until the command is DEADMAN_S old, then brakes to rest
    assert abs(int(np.argmax(speeds)) - DEADMAN_S / dt) <= 2 and max(speeds) > 0.2
    assert speeds[-1] < 0.01
    bus.publish("cmd_vel", VelocityCommand(1.0, float("nan"), 0.0))
    node.step(1.0)
    assert node.rejected["non_finite_cmd"] == 1
    node.step(0.5)
    assert node.rejected["time_backwards"] == 1
