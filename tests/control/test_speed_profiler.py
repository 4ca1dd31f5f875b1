"""Speed profiler node: look-ahead in the fused maps, restarts, bad input."""

import dataclasses

import numpy as np
import pytest

from optctl.control.crawler import CrawlerParams, PathCrawler
from optctl.control.speed_plan import Limits, braking_distance, plan
from optctl.control.speed_profiler import PathChecker, SpeedProfiler, SpeedProfilerParams
from optctl.core.bus import Bus
from optctl.core.messages import CSpaceGrid, PathList
from optctl.core.robot import RobotProfile
from perception.inflation import CostModel, inflate
from planning import segments as sg
from planning.footprint import FootprintPolicy, FootprintPolicyParams

ROBOT = RobotProfile()
LIM = sg.SegmentLimits(1.0, 1.2, 0.5, 0.5)


def grid_with_box(x0, x1, y0=-0.3, y1=0.3, res=0.05):
    """The C-space (as a mapper publishes it: inflated) of a box on a known floor."""
    occupied = np.zeros((int(6 / res), int(30 / res)), dtype=bool)
    xs = -5 + (np.arange(occupied.shape[1]) + 0.5) * res
    ys = -3 + (np.arange(occupied.shape[0]) + 0.5) * res
    occupied[np.ix_((ys >= y0) & (ys <= y1), (xs >= x0) & (xs <= x1))] = True
    model = CostModel(res, ROBOT.inscribed_radius_m, 0.3, 10.0)
    return CSpaceGrid(0.0, res, -5.0, -3.0, inflate(occupied, np.ones_like(occupied), model))


def rig(segments, maps=("cspace/lidar",)):
    bus = Bus()
    crawler = PathCrawler(CrawlerParams(), ROBOT).bind(bus)
    profiler = SpeedProfiler(SpeedProfilerParams(status_every=1), ROBOT,
                             cspace_topics=maps).bind(bus)
    speeds, status = [], []
    bus.on("speed_nominal", speeds.append)
    bus.on("speed_profiler/status", status.append)
    bus.publish("path_list", PathList(0.0, 1, tuple(segments)))
    return bus, crawler, profiler, speeds, status


def run(crawler, profiler, t0, seconds):
    for k in range(int(round(seconds * 50))):
        now = t0 + 0.02 * k
        crawler.step(now)
        profiler.step(now)
    return t0 + seconds


def test_stops_margin_before_a_blocked_footprint_and_resumes_when_clear():
    bus, crawler, profiler, speeds, status = rig([sg.line(0, 0, 0, 12.0, LIM)])
    t = run(crawler, profiler, 0.0, 3.0)
    bus.publish("cspace/lidar", grid_with_box(6.0, 6.2))
    t = run(crawler, profiler, t, 10.0)
    front = max(x for x, _ in ROBOT.footprint)
    stop = crawler.core.lseg
    assert speeds[-1].speed == 0.0 and speeds[-1].stop_reason == "obstacle"
    # the footprint's front (at the desired pose) stays the margin clear of the box, on top
    # of the padding every footprint check keeps for pose-estimate error
    margin = SpeedProfilerParams().obstacle_margin_m + ROBOT.footprint_padding_m
    assert 6.0 - (stop + front) == pytest.approx(margin, abs=0.06)
    assert status[-1].state == "blocked"
    bus.publish("cspace/lidar", grid_with_box(-100, -99))
    run(crawler, profiler, t, 12.0)
    assert crawler.core.done and speeds[-1].speed == 0.0


def test_new_path_restarts_from_current_speed():
    bus, crawler, profiler, speeds, _ = rig([sg.line(0, 0, 0, 10.0, LIM)])
    t = run(crawler, profiler, 0.0, 3.0)
    before = speeds[-1].speed
    bus.publish("path_list", PathList(t, 2, (sg.line(0, 0.02, 0, 20.0, LIM),)))
    run(crawler, profiler, t, 0.04)
    assert before > 0.5
    assert abs(speeds[-1].speed - before) < 0.05  # continuous, no restart from rest
    assert speeds[-1].path_id == 2


def test_bad_paths_are_counted_and_ignored():
    bus, crawler, profiler, speeds, _ = rig([sg.line(0, 0, 0, 2.0, LIM)])
    bus.publish("path_list", PathList(0.0, 7, ()))
    broken = (sg.line(0, 0, 0, 1.0, LIM), sg.line(5, 5, 0, 1.0, LIM))
    bus.publish("path_list", PathList(0.0, 8, broken))
    run(crawler, profiler, 0.0, 0.1)
    assert profiler.rejected["empty_path"] == 1 and profiler.rejected["path"] == 1
    assert profiler.path_id == 1 and speeds[-1].speed > 0


def test_zero_length_segments_and_spins_in_the_profile():
    limits = Limits.from_robot(ROBOT)
    a = sg.line(0, 0, 0, 2.0, LIM)
    path = (a, sg.line(*sg.end_pose(a), 0.0, LIM), sg.spin(*sg.end_pose(a), 1.0, LIM),
            sg.line(*sg.end_pose(a), 1.0, LIM))
    p = plan(path, limits)
    assert [m.is_spin for m in p.motions] == [False, True, False]
    assert p.motions[0].knot_speed[-1] == 0.0  # rest before the spin
    assert np.isfinite(p.time_s())


def test_desired_pose_waits_for_a_robot_that_does_not_follow():
    """The robot is held (by the collision guard, a stall): the desired pose brakes to rest
    a following-error leash ahead instead of running away along the path, and resumes
    when the robot catches up."""
    from optctl.core.messages import PoseEstimate

    bus, crawler, profiler, speeds, status = rig([sg.line(0, 0, 0, 12.0, LIM)])
    leash = ROBOT.max_following_error_m
    t = 0.0
    for _ in range(8 * 50):  # 8 s with the robot standing at the start
        bus.publish("pose_actual", PoseEstimate(t, 0.0, 0.0, 0.0))
        t = run(crawler, profiler, t, 0.02)
    assert speeds[-1].speed == 0.0 and speeds[-1].stop_reason == "robot_behind"
    # braked (jerk-limited) from where the leash ran out, and at rest since
    peak = max(s.speed for s in speeds)
    lim = profiler.limits
    assert leash < crawler.core.lseg <= leash + braking_distance(
        peak, lim.max_accel_mps2, lim.max_decel_mps2, lim.max_jerk_mps3) + 0.05
    assert all(s.speed == 0.0 for s in speeds[-100:])
    held = crawler.core.lseg
    for _ in range(4 * 50):  # the robot catches up and stays with the desired pose
        bus.publish("pose_actual", PoseEstimate(t, crawler.core.lseg - 0.1, 0.0, 0.0))
        t = run(crawler, profiler, t, 0.02)
    assert crawler.core.lseg > held + 1.0 and speeds[-1].stop_reason == ""


def test_the_path_check_is_the_planners_across_segment_ends():
    # alongside a wall, the bare body 0.07 m clear of it: the padding touches, so the
    # escape rule lets the robot drive on along it for escape_m, whatever the segments
    grid = grid_with_box(-1.0, 10.0, y0=ROBOT.footprint[0][1] + 0.07, y1=0.6)
    lengths = (0.4, 0.6, 2.0)
    segments, x = [], 0.0
    for length in lengths:
        segments.append(sg.line(x, 0.0, 0.0, length, LIM))
        x += length
    policy = FootprintPolicy(ROBOT, FootprintPolicyParams())
    starts = np.concatenate(([0.0], np.cumsum(lengths)[:-1]))
    pieces = [(k, 0.0, length, float(base))
              for k, (length, base) in enumerate(zip(lengths, starts, strict=True))]
    planner_says = policy.first_blocked_m(grid, segments)
    profiler_says = PathChecker(policy).first_blocked(grid, segments, pieces)
    assert policy.escape_m <= planner_says < policy.escape_m + 0.1
    assert profiler_says == pytest.approx(planner_says, abs=0.03)


def test_a_prior_map_sent_every_2_s_never_stops_the_robot_a_silent_mapper_does():
    """The prior map never changes and goes out again only every ``static_map.republish_s``
    (2 s): its silence is no stale map (it braked the robot for 0.5 s in every 2 s of a
    known building). A mapper's map silent for ``map_timeout_s`` still stops it."""
    bus, crawler, profiler, speeds, _ = rig([sg.line(0, 0, 0, 30.0, LIM)],
                                            maps=("cspace/static", "cspace/lidar"))
    clock = [0.0]
    bus.clock = lambda: clock[0]
    empty = grid_with_box(-100, -99)
    for k in range(int(8.0 / 0.02)):
        now = clock[0] = 0.02 * k
        if k % 100 == 0:  # the prior map, every 2 s
            bus.publish("cspace/static", dataclasses.replace(empty, stamp=now))
        if k % 25 == 0 and now < 5.0:  # the LIDAR mapper at 2 Hz, silent from 5 s
            bus.publish("cspace/lidar", dataclasses.replace(empty, stamp=now))
        crawler.step(now)
        profiler.step(now)
    reasons = {(round(s.stamp, 2), s.stop_reason) for s in speeds}
    assert not [t for t, why in reasons if why.startswith("stale") and t < 6.0]
    assert min(s.speed for s in speeds if 3.0 < s.stamp < 6.0) == pytest.approx(1.0)
    assert {why for t, why in reasons if t > 6.6} == {"stale_map_lidar"}
