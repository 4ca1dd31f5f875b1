"""optctl.core.kinematics: the wheel split and its inverse, the exact arc step."""

from __future__ import annotations

import math

import pytest

from optctl.core.kinematics import arc_step, body_velocity, wheel_split
from optctl.core.robot import Limits, RobotProfile

TRACK = 0.565


@pytest.mark.parametrize("speed,spin", [(0.0, 0.0), (1.0, 0.0), (0.0, 1.2), (0.7, -0.9),
                                        (-0.3, 0.4)])
def test_wheel_split_round_trips(speed, spin):
    left, right = wheel_split(speed, spin, TRACK)
    assert right - left == pytest.approx(spin * TRACK)
    assert body_velocity(left, right, TRACK) == pytest.approx((speed, spin), abs=1e-15)


def test_wheel_split_scales_both_wheels_into_the_limit_keeping_the_radius():
    left, right = wheel_split(1.0, 1.0, TRACK, 1.0)
    assert max(abs(left), abs(right)) == pytest.approx(1.0)
    speed, spin = body_velocity(left, right, TRACK)
    assert speed / spin == pytest.approx(1.0)  # the turn radius of (1 m/s, 1 rad/s)
    assert wheel_split(0.5, 0.1, TRACK, 1.0) == wheel_split(0.5, 0.1, TRACK)


@pytest.mark.parametrize("speed,spin,dt", [(1.0, 0.5, 0.01), (0.8, -1.2, 0.7),
                                           (-0.5, 0.3, 2.0), (0.6, 2.0, 4.0)])
def test_arc_step_lands_on_the_exact_circle(speed, spin, dt):
    x0, y0, psi0 = 1.0, -2.0, 0.4
    x, y, psi = arc_step(x0, y0, psi0, speed, spin, dt)
    r = speed / spin
    cx, cy = x0 - r * math.sin(psi0), y0 + r * math.cos(psi0)  # centre, left of the heading
    assert math.hypot(x - cx, y - cy) == pytest.approx(abs(r), abs=1e-12)
    assert psi == pytest.approx(psi0 + spin * dt)
    assert (x, y) == pytest.approx((cx + r * math.sin(psi), cy - r * math.cos(psi)), abs=1e-12)


def test_arc_step_is_a_line_without_spin_and_composes():
    assert arc_step(0.0, 0.0, math.pi / 2, 2.0, 0.0, 1.5) == pytest.approx(
        (0.0, 3.0, math.pi / 2))
    # ten small steps along one arc end where one long step does (no integration error)
    pose = (0.0, 0.0, 0.0)
    for _ in range(10):
        pose = arc_step(*pose, 0.9, 0.6, 0.1)
    assert pose == pytest.approx(arc_step(0.0, 0.0, 0.0, 0.9, 0.6, 1.0), abs=1e-12)
    # tiny spin: the mid-heading line formula, continuous with the arc
    assert arc_step(0.0, 0.0, 0.0, 1.0, 1e-10, 1.0) == pytest.approx(
        arc_step(0.0, 0.0, 0.0, 1.0, 1e-7, 1.0), abs=1e-7)


def test_wheel_acceleration_is_derived_once_from_the_profile():
    robot = RobotProfile()
    limits = Limits.from_robot(robot)
    assert limits.wheel_accel_mps2 == max(robot.max_accel_mps2, robot.max_decel_mps2) \
        + robot.max_spin_accel_radps2 * robot.track_width_m / 2
    planned = Limits.planned(robot)
    assert planned.max_accel_mps2 == robot.max_accel_mps2 * robot.authority_fraction
    assert planned.max_speed_mps == robot.max_speed_mps
