"""Watchdogs: input ages, the profiler's controlled stop on stale data, steering and PSO."""

import math

import numpy as np
import pytest

from optctl.control.crawler import CrawlerParams, PathCrawler
from optctl.control.speed_plan import Limits, braking_distance
from optctl.control.speed_profiler import SpeedProfiler, SpeedProfilerParams
from optctl.control.steering import Steering, SteeringParams
from optctl.core.bus import Bus
from optctl.core.geodesy import enu_to_geodetic
from optctl.core.messages import (
    CrawlerState,
    GpsFix,
    LaserScan,
    PathList,
    PoseEstimate,
    RawOdometry,
    SegType,
    SpeedNominal,
)
from optctl.core.robot import RobotProfile
from optctl.core.watchdog import InputWatch
from perception.pose_estimator import PoseEstimatorNode, PoseEstimatorParams
from planning import segments as sg

ROBOT = RobotProfile()
LIM = sg.SegmentLimits(1.0, 1.2, 0.5, 0.5)
DT = 0.02


class Clock:
    def __init__(self):
        self.now = 0.0

    def __call__(self):
        return self.now


def test_input_age_uses_the_older_of_arrival_and_stamp_and_skips_invalid_data():
    assert InputWatch(Bus().subscribe("x"), 0.1).age(5.0) is None  # no clock: not watched
    clock = Clock()
    bus = Bus(clock)
    watch = InputWatch(bus.subscribe("pose"), 0.1, lambda m: m.is_finite)
    assert watch.age(0.0) is None  # nothing yet: not watched
    clock.now = 1.0
    bus.publish("pose", PoseEstimate(0.7, 0, 0, 0))  # delivered 0.3 s late
    assert watch.age(1.0) == pytest.approx(0.3) and watch.stale(1.0)
    bus.publish("pose", PoseEstimate(1.0, 0, 0, 0))
    assert watch.age(1.05) == pytest.approx(0.05) and not watch.stale(1.05)
    clock.now = 1.1
    bus.publish("pose", PoseEstimate(1.1, math.nan, 0, 0))  # arrives, refreshes nothing
    assert watch.age(1.2) == pytest.approx(0.2) and watch.stale(1.2)


def profiler_rig():
    clock = Clock()
    bus = Bus(clock)
    crawler = PathCrawler(CrawlerParams(), ROBOT).bind(bus)
    profiler = SpeedProfiler(SpeedProfilerParams(status_every=1), ROBOT).bind(bus)
    speeds, status = [], []
    bus.on("speed_nominal", speeds.append)
    bus.on("speed_profiler/status", status.append)
    bus.publish("path_list", PathList(0.0, 1, (sg.line(0, 0, 0, 30.0, LIM),)))
    return clock, bus, crawler, profiler, speeds, status


def drive(clock, bus, crawler, profiler, t0, seconds, pose=True, scan=None):
    for k in range(int(round(seconds / DT))):
        clock.now = now = t0 + DT * k
        if pose:
            bus.publish("pose_actual", PoseEstimate(now, crawler.core.lseg, 0.0, 0.0))
        if scan is not None:
            bus.publish("scan", LaserScan(now, -1.5, 0.01, scan, 0.05, 80.0))
        crawler.step(now)
        profiler.step(now)
    return t0 + seconds


def test_stale_pose_brakes_within_the_braking_distance_and_resumes():
    clock, bus, crawler, profiler, speeds, status = profiler_rig()
    t = drive(clock, bus, crawler, profiler, 0.0, 4.0)
    v0, a0 = speeds[-1].speed, speeds[-1].accel
    assert v0 > 0.9 and status[-1].state == "moving"
    start_m, first = crawler.core.lseg, len(speeds)
    t = drive(clock, bus, crawler, profiler, t, 4.0, pose=False)
    stop = speeds[first:]
    assert stop[-1].speed == 0.0 and stop[-1].stop_reason == "stale_pose"
    assert status[-1].state == "stale_pose" and dict(status[-1].counters)["stale_pose"] == 1
    limits = Limits.planned(ROBOT)
    allowed = (v0 * SpeedProfilerParams().pose_timeout_s
               + braking_distance(v0, a0, limits.max_decel_mps2, limits.max_jerk_mps3))
    travelled = crawler.core.lseg - start_m
    assert travelled <= allowed + 0.02
    assert travelled > 0.8 * allowed  # a ramp, not a step to zero
    v = np.array([v0] + [s.speed for s in stop])
    a = np.array([a0] + [s.accel for s in stop])
    assert np.all(np.diff(v) / DT >= -limits.max_decel_mps2 - 1e-6)
    assert np.all(np.abs(np.diff(a)) / DT <= limits.max_jerk_mps3 + 1e-6)
    drive(clock, bus, crawler, profiler, t, 2.0)
    assert speeds[-1].speed > 0.5 and speeds[-1].stop_reason == "" \
        and status[-1].state == "moving"


def test_a_scan_of_nan_is_stale_after_the_scan_timeout():
    clock, bus, crawler, profiler, speeds, status = profiler_rig()
    good = np.full(301, 5.0, dtype=np.float32)
    t = drive(clock, bus, crawler, profiler, 0.0, 3.0, scan=good)
    assert speeds[-1].stop_reason == ""
    nan = np.full(301, np.nan, dtype=np.float32)
    drive(clock, bus, crawler, profiler, t, SpeedProfilerParams().scan_timeout_s - DT,
          scan=nan)
    assert speeds[-1].stop_reason == ""
    t = drive(clock, bus, crawler, profiler, t + 0.2 - DT, 2 * DT, scan=nan)
    assert speeds[-1].stop_reason == "stale_scan" and status[-1].state == "stale_scan"
    t = drive(clock, bus, crawler, profiler, t, 3.0, scan=nan)
    assert speeds[-1].speed == 0.0
    drive(clock, bus, crawler, profiler, t, 2.0, scan=good)
    assert speeds[-1].speed > 0.3


def test_steering_stops_when_speed_nominal_goes_silent():
    clock = Clock()
    bus = Bus(clock)
    node = Steering(SteeringParams(controller="linear"), ROBOT).bind(bus)
    cmds = []
    bus.on("cmd_vel", cmds.append)
    bus.publish("path_list", PathList(0.0, 1, (sg.line(0, 0, 0, 20.0, LIM),)))
    for k in range(250):
        clock.now = now = DT * k
        v = min(0.5 * now, 1.0) if k < 100 else None
        bus.publish("pose_actual", PoseEstimate(now, 0.5 * now, 0.0, 0.0, min(now, 1.0)))
        bus.publish("crawler_des_state", CrawlerState(now, 1, 0, 0.5 * now, 0.5 * now, 0, 0,
                                                      0, SegType.LINE, v or 0.0))
        if v is not None:
            bus.publish("speed_nominal", SpeedNominal(now, 1, v))
        node.step(now)
    assert cmds[99].speed > 0.5
    # silent from 2.0 s: a rate-limited stop once older than input_timeout_s
    assert cmds[-1].speed == 0.0 and node.last_command.source == "stale_speed"
    drops = np.diff([c.speed for c in cmds[99:]]) / DT
    assert drops.min() >= -ROBOT.max_decel_mps2 - 1e-6


def test_pose_estimator_publishes_nothing_and_fuses_no_fix_without_odometry():
    clock = Clock()
    bus = Bus(clock)
    node = PoseEstimatorNode(PoseEstimatorParams(), ROBOT, datum=(41.5, -81.6)).bind(bus)
    poses = []
    bus.on("pose_actual", poses.append)
    for k in range(100):
        clock.now = now = DT * k
        if not 25 <= k < 75:  # odometry silent for 1 s
            bus.publish("odom_raw", RawOdometry(now, 0.5 * now, 0.5 * now, 0.5, 0.5, 0.0))
        if k % 10 == 0:
            lat, lon, _ = enu_to_geodetic(0.5 * now, 0.0, 41.5, -81.6)
            bus.publish("gps/fix", GpsFix(now, float(lat), float(lon)))
        node.step(now)
    stamps = np.array([p.stamp for p in poses])
    gap = stamps[(stamps > 0.5) & (stamps < 1.5)]
    assert gap.max() <= 0.48 + PoseEstimatorParams().odom_timeout_s + 1e-9
    assert stamps.max() == pytest.approx(1.98)
    assert node.rejected["fix_without_odometry"] == 5  # fixes at 0.6, 0.8 .. 1.4 s
    assert poses[-1].x == pytest.approx(0.99, abs=0.05)  # wheel travel bridged the gap
