"""Fault injection in simulation: topic, device and node faults, in and out of their windows."""

import math
import time
from dataclasses import replace

import numpy as np
import pytest

from optctl.app.faults import FaultInjector, FaultParams
from optctl.app.registry import Config
from optctl.app.stack import StackOptions, build_stack
from optctl.control.steering import Steering, SteeringParams
from optctl.core.executors import RealTimeExecutor, SimExecutor
from optctl.core.geodesy import geodetic_to_enu
from optctl.core.messages import (
    CrawlerState,
    PathList,
    PoseEstimate,
    SegType,
    SpeedNominal,
    VelocityCommand,
)
from optctl.core.node import Node
from planning import segments as sg
from robot_io.sim.params import SIM_DATUM
from robot_io.sim.simulation import build_simulation
from robot_io.sim.world import load_world

CONFIG = Config()
DATUM = SIM_DATUM
ONSET = dict(onset_min_s=1.0, onset_max_s=1.0)


class Forward(Node):
    """Drives the simulated base straight on at 0.5 m/s."""

    def __init__(self):
        super().__init__("forward", 50.0)
        self.out = self.advertise("cmd_vel", VelocityCommand)

    def step(self, now):
        self.out.publish(VelocityCommand(now, 0.5, 0.0))


def sim_with(faults: FaultParams, nodes=None, seed=3):
    world = load_world("corridor")
    sim = build_simulation(world, CONFIG.robot, CONFIG.sim, seed)
    executor = SimExecutor(sim.nodes)
    executor.add(Forward())
    injector = FaultInjector(faults, CONFIG.robot, DATUM, sim, seed).attach(executor, nodes or {})
    log = {"scan": [], "gps/fix": [], "truth": []}
    executor.bus.on("scan", lambda m: log["scan"].append((executor.now, m)))
    executor.bus.on("gps/fix", lambda m: log["gps/fix"].append((executor.now, m)))
    executor.bus.on("sim/ground_truth", lambda m: log["truth"].append(m))
    return executor, injector, sim, log


def test_lidar_dropout_delay_and_nan_burst_act_only_in_their_windows():
    executor, injector, _, log = sim_with(FaultParams(lidar_dropout_s=0.5, **ONSET))
    executor.run_until(2.0)
    arrivals = np.array([t for t, _ in log["scan"]])
    assert np.count_nonzero((arrivals >= 1.0) & (arrivals < 1.5)) == 0
    assert np.count_nonzero(arrivals < 1.0) == 75 and injector.injected["lidar_dropout"] == 38

    executor, injector, _, log = sim_with(FaultParams(lidar_delay_s=0.3,
                                                      lidar_delay_window_s=0.5, **ONSET))
    executor.run_until(2.0)
    late = np.array([t - m.stamp for t, m in log["scan"]])
    stamps = np.array([m.stamp for _, m in log["scan"]])
    inside = (stamps >= 1.0) & (stamps < 1.5)
    assert inside.sum() == 38 and np.all((late[inside] >= 0.3) & (late[inside] < 0.311))
    assert np.all(late[~inside] == 0.0)

    executor, injector, _, log = sim_with(FaultParams(scan_nan_s=0.5, scan_nan_fraction=0.5,
                                                      **ONSET))
    executor.run_until(2.0)
    share = np.array([np.isnan(m.ranges).mean() for _, m in log["scan"]])
    stamps = np.array([m.stamp for _, m in log["scan"]])
    inside = (stamps >= 1.0) & (stamps < 1.5)
    assert share[inside].mean() == pytest.approx(0.5, abs=0.05) and share[~inside].max() == 0


def test_gps_jump_moves_fixes_by_its_size_and_wheel_slip_shortens_ground_travel():
    faults = FaultParams(gps_jump_m=10.0, gps_jump_s=4.0, wheel_slip=0.3, wheel_slip_s=2.0,
                         **ONSET)
    executor, injector, sim, log = sim_with(faults)
    encoders = []
    executor.bus.on("odom_raw", lambda m: encoders.append(m))
    executor.run_until(6.0)
    datum = SIM_DATUM
    truth = {round(m.stamp, 2): m for m in log["truth"]}
    errors = []
    for t, fix in log["gps/fix"]:
        e, n, _ = geodetic_to_enu(fix.latitude_deg, fix.longitude_deg, *datum)
        s = truth[round(t, 2)]
        errors.append((t, math.hypot(float(e) - s.x, float(n) - s.y)))
    jumped = [err for t, err in errors if 1.0 <= t < 5.0]
    clean = [err for t, err in errors if not 1.0 <= t < 5.0]
    assert len(jumped) == 4 and min(jumped) > 7.0 and max(clean) < 4.0
    # over the slip window the ground moves 70 % of what the encoders count
    ground = [m.x for m in log["truth"] if 1.1 <= m.stamp <= 2.9]
    wheels = [0.5 * (m.left_distance_m + m.right_distance_m) for m in encoders
              if 1.1 <= m.stamp <= 2.9]
    ratio = (ground[-1] - ground[0]) / (wheels[-1] - wheels[0])
    assert ratio == pytest.approx(0.7, abs=0.02) and injector.injected["wheel_slip"] > 100


def test_forced_mpc_failure_falls_back_to_newmans_law_and_is_counted():
    # a generous time budget: a loaded machine must not turn MPC steps into fallbacks
    steering = Steering(SteeringParams(time_budget_ms=500.0), CONFIG.robot)
    faults = FaultParams(mpc_failure_s=0.5, **ONSET)
    executor, injector, _, _ = sim_with(faults, nodes={"steering": steering})
    executor.add(steering)
    bus = executor.bus
    bus.publish("path_list", PathList(0.0, 1, (sg.line(1.0, 1.0, 0.0, 15.0,
                                                       sg.SegmentLimits(1, 1, 0.5, 0.5)),)))
    sources = []

    def feed(now):
        bus.publish("pose_actual", PoseEstimate(now, 1.0 + 0.4 * now, 1.02, 0.0, 0.4))
        bus.publish("crawler_des_state", CrawlerState(now, 1, 0, 0.4 * now, 1.0 + 0.4 * now,
                                                      1.0, 0.0, 0.0, SegType.LINE, 0.4))
        bus.publish("speed_nominal", SpeedNominal(now, 1, 0.4))

    for k in range(100):
        now = 0.02 * k
        feed(now)
        executor.run_until(now + 0.02)
        if steering.last_command is not None:
            sources.append((now, steering.last_command.source))
    forced = [s for t, s in sources if 1.0 <= t < 1.5]
    assert set(forced) == {"fallback:solver_failed"}
    assert steering.fallbacks["solver_failed"] >= injector.injected["mpc_failure"]
    assert 25 <= injector.injected["mpc_failure"] <= 26  # 0.5 s of 50 Hz steps
    assert {s for t, s in sources if t >= 1.52} == {"mpc"}


def run_faulted(faults: FaultParams, duration_s: float, realtime=False, seed=2):
    world = load_world("igvc")
    config = replace(CONFIG, faults=faults)
    stack = build_stack(config, world, [world.goals[0]], None,
                        StackOptions(seed=seed, duration_s=duration_s, vision=False,
                                     realtime=realtime))
    injector = next(n for n in stack.executor.nodes if isinstance(n, FaultInjector))
    return stack, injector


def run_until_popup_stopped(stack, injector, end_s: float) -> None:
    """Run until 0.5 s after the pop-up's stop (or ``end_s``)."""
    try:
        while stack.executor.now < end_s:
            stack.executor.run_for(0.5)
            if injector.events and injector.events[0]["stop_m"] is not None:
                stack.executor.run_for(0.5)
                break
    finally:
        stack.close()


def test_popup_inside_the_lookahead_is_stopped_short_of_or_planned_around():
    """A box drops onto the path within the braking distance plus the reaction: the
    profiler brakes for it, or the planner has a path around it within the reaction time
    (the map that shows it reaches both alike); either way no contact, clearance kept."""
    stack, injector = run_faulted(FaultParams(popup_speed_mps=0.8, **ONSET), 14.0)
    stopped, plans = [], []
    stack.executor.bus.on("speed_profiler/status", lambda s: stopped.append(s.state))
    stack.executor.bus.on("path_list", lambda m: plans.append(m.stamp))
    run_until_popup_stopped(stack, injector, 14.0)
    (event,) = injector.report()
    reaction_s = FaultParams().popup_reaction_s
    planned_around = any(event["t_s"] <= t <= event["t_s"] + reaction_s for t in plans)
    assert event["speed_mps"] >= 0.8 and ("blocked" in stopped or planned_around)
    braking = event["speed_mps"] ** 2 / (2 * CONFIG.robot.max_decel_mps2)
    p = FaultParams()
    assert event["gap_m"] == pytest.approx(
        p.popup_reaction_s * event["speed_mps"] + p.popup_braking_factor * braking, abs=1e-3)
    assert not event["contact"] and event["min_clearance_m"] > 0.05
    assert stack.simulation.collisions == 0
    assert event["stop_m"] is not None  # it came to rest (or swerved round) with clearance
    assert stack.simulation.world.dynamic == ()  # the world is given back


def test_a_raising_node_is_restarted_with_backoff_while_the_robot_is_held_stopped():
    faults = FaultParams(raise_node="pose_estimator", raise_s=1.5, onset_min_s=2.5,
                         onset_max_s=2.5)
    stack, injector = run_faulted(faults, 6.0, realtime=True)
    executor = stack.executor
    assert isinstance(executor, RealTimeExecutor)
    truth = []
    executor.bus.on("sim/ground_truth", truth.append)
    try:
        executor.start()
        time.sleep(5.5)
    finally:
        stack.close()
    failures = executor.failures.counts["pose_estimator"]
    # back-off 0.05, 0.1, 0.2, 0.4, 0.8 s: a handful of restarts, not one per period
    assert 3 <= executor.restarts["pose_estimator"] == failures <= 7
    assert failures == injector.injected["node_raise"]
    assert "InjectedFault" in executor.failures.last_error["pose_estimator"]
    stamps = np.array([m.stamp for m in truth])
    speed = np.array([abs(m.speed) + abs(m.spin) for m in truth])
    held = (stamps > 3.4) & (stamps < 4.0)  # after the brake ramp, before the restart
    assert held.any() and speed[held].max() < 0.05
    assert speed[stamps > 4.5].max() > 0.1  # moving again
    assert stack.simulation.collisions == 0


def test_a_popup_while_the_maps_are_frozen_is_stopped_for_by_the_guard_alone():
    """The mappers keep sending the map they had (fresh stamps, no tiles): the planner and
    the profiler are blind to a barrel that pops up, the guard's raw scan points are not.
    The guard brakes at the scan after which the cruise would meet the barrel (or a scan
    early), and the robot stops short of it."""
    stack, injector = run_faulted(FaultParams(map_frozen_s=20.0, popup_speed_mps=0.8,
                                              **ONSET), 16.0)
    maps, tiles = [], []
    stack.executor.bus.on("cspace/lidar", lambda m: maps.append(m))
    stack.executor.bus.on("cspace/lidar/updates", lambda m: tiles.append(m.stamp))
    run_until_popup_stopped(stack, injector, 16.0)
    (event,) = injector.report()
    onset = injector.windows["map_frozen"].start_s
    frozen = [m for m in maps if m.stamp > onset + 0.6]
    assert event["t_s"] >= onset and len(frozen) >= 2  # placed after the freeze began
    assert all(np.array_equal(m.cells, frozen[0].cells) for m in frozen)
    assert len({m.stamp for m in frozen}) == len(frozen)  # freshly stamped
    assert not [t for t in tiles if t > onset + 0.05]
    print(event)
    assert event["needed_s"] is not None and event["reaction_ms"] <= 1000 / 75 + 10
    assert not event["contact"] and stack.simulation.collisions == 0
    assert event["stop_m"] is not None


def test_killed_mappers_send_nothing_and_the_robot_is_stopped_for_stale_maps():
    stack, injector = run_faulted(FaultParams(mapper_killed_s=3.0, **ONSET), 6.0)
    maps, states = [], []
    for topic in ("cspace/lidar", "cspace/sonar"):
        stack.executor.bus.on(topic, lambda m: maps.append(m.stamp))
    stack.executor.bus.on("speed_profiler/status", lambda s: states.append((s.stamp, s.state)))
    try:
        stack.executor.run_for(6.0)
    finally:
        stack.close()
    window = injector.windows["mapper_killed"]
    assert not [t for t in maps if window.start_s <= t < window.end_s]
    assert [t for t in maps if t >= window.end_s]  # and they are back after it
    assert any(state.startswith("stale_") and window.start_s < t < window.end_s
               for t, state in states)
    assert stack.simulation.collisions == 0
