"""Offline profile: closed-form trapezoids, toppra and 1 mm-grid cross-checks; ruckig."""

import math

import numpy as np
import pytest

from benchmarks.bench_control import random_path
from optctl.control.speed_plan import (
    Limits,
    braking_distance,
    grid_time_s,
    limit_violations,
    plan,
    ramp_plan,
    toppra_time_s,
)
from optctl.control.speed_profiler import SpeedFollower
from optctl.core.messages import PathSegment, SegType
from optctl.core.robot import RobotProfile
from planning import segments as sg

LIMITS = Limits.from_robot(RobotProfile())


def trapezoid_time(length, v_max, a, d):
    x_a, x_d = v_max ** 2 / (2 * a), v_max ** 2 / (2 * d)
    if x_a + x_d > length:  # triangle
        peak = math.sqrt(2 * length * a * d / (a + d))
        return peak / a + peak / d
    return v_max / a + v_max / d + (length - x_a - x_d) / v_max


@pytest.mark.parametrize("length,v_max,a,d", [(5.0, 0.8, 0.5, 0.3), (0.3, 1.0, 0.4, 0.5),
                                              (12.0, 1.0, 0.2, 0.5)])
def test_straight_line_matches_closed_form_trapezoid(length, v_max, a, d):
    seg = sg.line(0, 0, 0, length, sg.SegmentLimits(v_max, 1.0, a, d))
    assert plan([seg], LIMITS).time_s() == pytest.approx(trapezoid_time(length, v_max, a, d),
                                                         rel=1e-12)


def test_arc_speed_is_capped_by_lateral_and_wheel_limits():
    seg = sg.arc(0, 0, 0, 1.0, 20.0, sg.SegmentLimits(1.0, 5.0, 0.5, 0.5))
    m = plan([seg], LIMITS).motions[0]
    assert m.cap[0] == pytest.approx(math.sqrt(0.6))  # a_lat 0.6 on radius 1
    assert m.cap_reason[0] == "lateral_accel"
    assert float(m.speed_at(10.0)) == pytest.approx(math.sqrt(0.6))


def test_random_paths_agree_with_grid_and_toppra():
    rng = np.random.default_rng(3)
    for _ in range(3):
        path = random_path(rng, 12)
        ours = plan(path, LIMITS).time_s()
        assert ours / grid_time_s(path, LIMITS, 1e-3) == pytest.approx(1.0, abs=2e-4)
        assert toppra_time_s(path, LIMITS) / ours == pytest.approx(1.0, abs=5e-3)


def test_simple_ramp_breaks_curvature_limits_ours_does_not():
    path = (sg.line(0, 0, 0, 3.0, sg.SegmentLimits(1.0, 1.2, 0.5, 0.5)),)
    path += (sg.arc(*sg.end_pose(path[0]), 1.0, 3.0, sg.SegmentLimits(1.0, 1.2, 0.5, 0.5)),)
    ramp = limit_violations(path, ramp_plan(path, LIMITS), LIMITS)
    ours = limit_violations(path, plan(path, LIMITS), LIMITS)
    assert ramp["lateral_accel_ratio"] > 1.5
    assert max(ours.values()) <= 1.0 + 1e-9


def test_ruckig_follower_stops_at_end_within_limits():
    path = (sg.line(0, 0, 0, 4.0, sg.SegmentLimits(1.0, 1.2, 0.5, 0.5)),)
    f = SpeedFollower(LIMITS, 0.02)
    f.set_path(path)
    position, speeds, accels = 0.0, [], []
    for _ in range(1000):
        v, a = f.step(0, position)
        position += v * 0.02
        speeds.append(v)
        accels.append(a)
    assert position == pytest.approx(4.0, abs=2e-3) and speeds[-1] == 0.0
    assert max(speeds) <= 1.0 + 1e-9
    assert max(np.abs(np.diff(accels)) / 0.02) <= LIMITS.max_jerk_mps3 * 1.01


def test_braking_distance_bounds_a_jerk_limited_stop():
    f = SpeedFollower(LIMITS, 0.01)
    f.set_path((sg.line(0, 0, 0, 100.0, sg.SegmentLimits(1.0, 1.2, 0.5, 0.5)),))
    f.speed, f.accel = 1.0, 0.3
    bound = braking_distance(1.0, 0.3, 0.5, 2.0)
    position = 0.0
    while f.speed > 0 or position == 0.0:
        v, _ = f.step(0, position, stop_at=0.0)  # "stop now"
        position = f.position
    assert position <= bound
    assert position >= 0.8 * bound


def test_speed_to_rest_is_the_resting_plan_to_the_bit():
    """A profile planned without the final ramps gives, with ``to_rest``, exactly the speed
    of the profile planned to rest (what steering's horizon is capped by)."""
    rng = np.random.default_rng(3)
    limits = Limits.from_robot(RobotProfile()).scaled(0.9)
    for _ in range(50):
        segments = []
        for _ in range(int(rng.integers(1, 7))):
            kind = SegType(int(rng.choice([1, 2, 3])))
            curvature = {SegType.LINE: 0.0, SegType.ARC: float(rng.uniform(-2, 2)),
                         SegType.SPIN_IN_PLACE: 1.0}[kind]
            segments.append(PathSegment(kind, 0.0, 0.0, 0.0, float(rng.uniform(0.01, 4.0)),
                                        curvature, float(rng.uniform(0.2, 1.5)),
                                        float(rng.uniform(0.3, 1.5)),
                                        float(rng.uniform(0.1, 0.6)),
                                        float(rng.uniform(0.1, 0.6))))
        resting = plan(segments, limits, start_speed=None)
        online = plan(segments, limits, start_speed=None, rest_at_end=False)
        for a, b in zip(resting.motions, online.motions, strict=True):
            s = rng.uniform(-0.1, a.length + 0.1, 200)
            assert np.array_equal(a.speed_at(s), b.speed_at(s, to_rest=True))
            assert np.array_equal(a.speed_at(s), a.speed_at(s, to_rest=True))


def test_a_change_of_direction_is_a_rest():
    """Backing out 1 m then driving on 3 m along the same line takes the two trapezoids
    it is, not one motion through the turn-about (the wheels cannot reverse at speed)."""
    lim = sg.SegmentLimits.from_profile(RobotProfile())
    back = sg.reverse_line(0.0, 0.0, 0.0, 1.0, lim)
    ahead = sg.line(-1.0, 0.0, 0.0, 3.0, lim)
    p = plan((back, ahead), LIMITS)
    assert len(p.motions) == 2
    a, d = LIMITS.max_accel_mps2, LIMITS.max_decel_mps2
    assert p.time_s() == pytest.approx(trapezoid_time(1.0, LIMITS.max_speed_mps, a, d)
                                       + trapezoid_time(3.0, LIMITS.max_speed_mps, a, d),
                                       rel=1e-9)
