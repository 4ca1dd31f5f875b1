"""MPC steering: analytic cases, cvxpy agreement, fallbacks, bad input, closed loop."""

import math
import time
from dataclasses import replace

import numpy as np
import pytest

from benchmarks.bench_control import ClosedLoop, cvxpy_step_ms, obstacle_trial, tracking_paths
from optctl.app.registry import Config
from optctl.control.control_laws import ControlLimits, LinearLaw, Pose, PurePursuit, Reference
from optctl.control.mpc import MpcController, SolveStatus
from optctl.control.steering import Steering, SteeringParams
from optctl.core.bus import Bus
from optctl.core.messages import CrawlerState, PathList, PoseEstimate, SegType, SpeedNominal
from optctl.core.robot import RobotProfile
from planning import segments as sg

ROBOT = RobotProfile()
LIMITS = ControlLimits.from_robot(ROBOT, 0.02, 0.3)


@pytest.fixture(scope="module")
def mpc():
    return MpcController(LIMITS, time_budget_s=1.0)


def straight(v=0.8, n=20):
    return Reference(0.0, 0.0, 0.0, np.full(n, v), np.zeros(n))


def test_on_the_reference_the_mpc_commands_the_reference(mpc):
    mpc.reset()
    mpc.speed_est, mpc.spin_est = 0.8, 0.0
    out = mpc.command(Pose(0.0, 0.0, 0.0), straight(), (0.8, 0.0))
    assert out.source == "mpc"
    assert (out.speed, out.spin) == (pytest.approx(0.8, abs=2e-3), pytest.approx(0.0, abs=2e-3))


def test_steady_arc_needs_spin_kappa_v(mpc):
    mpc.reset()
    v, kappa = 0.6, 0.5
    mpc.speed_est, mpc.spin_est = v, kappa * v
    ref = Reference(0.0, 0.0, 0.0, np.full(20, v), np.full(20, kappa * v))
    out = mpc.command(Pose(0.0, 0.0, 0.0), ref, (v, kappa * v))
    assert out.spin == pytest.approx(kappa * v, abs=3e-3)


def test_left_of_path_turns_right_and_agrees_with_cvxpy(mpc):
    mpc.reset()
    mpc.speed_est, mpc.spin_est = 0.8, 0.0
    out = mpc.command(Pose(0.0, 0.1, 0.0), straight(), (0.8, 0.0))
    assert out.spin < 0
    _, diff = cvxpy_step_ms(mpc)
    assert diff < 0.02


def test_forced_solver_failure_falls_back_and_is_counted():
    m = MpcController(LIMITS, time_budget_s=1.0)

    m.set_solve_hook(lambda: SolveStatus.INFEASIBLE)
    out = m.command(Pose(0.0, 0.1, 0.0), straight(), (0.8, 0.0))
    assert out.source == "fallback:infeasible" and m.fallbacks["infeasible"] == 1
    assert m.last_status is SolveStatus.INFEASIBLE
    # OSQP out of time: over budget
    m = MpcController(LIMITS, time_budget_s=1e-9)
    out = m.command(Pose(0.0, 0.1, 0.0), straight(), (0.8, 0.0))
    assert out.source == "fallback:over_budget" and m.fallbacks["over_budget"] == 1


def test_a_solve_found_late_is_used_and_counted_not_replaced():
    # the step held up before the solve (another thread held the interpreter): the QP is
    # still solved within OSQP's own time limit, so its command goes out, counted as late
    budget_s = 0.05  # OSQP solves this QP in a few ms: room for a loaded machine
    m = MpcController(LIMITS, time_budget_s=budget_s)
    on_time = MpcController(LIMITS, time_budget_s=1.0)
    m.set_solve_hook(lambda: time.sleep(2 * budget_s))
    out = m.command(Pose(0.0, 0.1, 0.0), straight(), (0.8, 0.0))
    expected = on_time.command(Pose(0.0, 0.1, 0.0), straight(), (0.8, 0.0))
    assert out.source == "mpc" and m.late_solves == 1 and sum(m.fallbacks.values()) == 0
    assert out.solve_ms > 1e3 * budget_s
    assert (out.speed, out.spin) == pytest.approx((expected.speed, expected.spin), abs=1e-3)


@pytest.mark.parametrize("controller", ["mpc", "linear", "pure_pursuit"])
def test_desired_state_far_away_saturates_safely(controller, mpc):
    law = {"mpc": mpc, "linear": LinearLaw(LIMITS), "pure_pursuit": PurePursuit(LIMITS)}
    c = law[controller]
    c.reset()
    ref = Reference(30.0, -40.0, 2.5, np.full(20, 1.0), np.zeros(20), carrot=(31.0, -40.0))
    last = (0.5, 0.0)
    out = c.command(Pose(0.0, 0.0, -1.0), ref, last)
    assert abs(out.speed - last[0]) <= ROBOT.max_accel_mps2 * 0.02 + 1e-9
    assert abs(out.spin - last[1]) <= ROBOT.max_spin_accel_radps2 * 0.02 + 1e-9
    assert abs(out.speed) + abs(out.spin) * ROBOT.track_width_m / 2 \
        <= ROBOT.max_wheel_speed_mps + 1e-9


def test_node_skips_nan_pose_and_stops_when_pose_is_stale():
    bus = Bus()
    node = Steering(SteeringParams(controller="linear"), ROBOT).bind(bus)
    cmds = []
    bus.on("cmd_vel", cmds.append)
    seg = sg.line(0, 0, 0, 5.0, sg.SegmentLimits(1, 1, 0.5, 0.5))
    bus.publish("path_list", PathList(0.0, 1, ()))
    bus.publish("path_list", PathList(0.0, 1, (seg,)))
    bus.publish("crawler_des_state", CrawlerState(0.0, 1, 0, 0.0, 0, 0, 0, 0,
                                                  SegType.LINE, 0.5))
    bus.publish("speed_nominal", SpeedNominal(0.0, 1, 0.5))
    bus.publish("pose_actual", PoseEstimate(0.0, 0.0, 0.05, 0.0))
    node.step(0.0)
    bus.publish("pose_actual", PoseEstimate(0.02, math.nan, 0.0, 0.0))
    node.step(0.02)
    assert node.rejected == {"pose": 1, "path": 0, "empty_path": 1}
    assert cmds[-1].spin < 0  # still steering from the last good pose
    for k in range(2, 40):
        node.step(0.02 * k)
    assert node.stale_stops > 0 and cmds[-1].speed == 0.0


def test_closed_loop_mpc_beats_baselines_within_limits():
    # a generous time budget: a loaded test machine must not turn MPC steps into fallbacks
    config = Config(steering=replace(SteeringParams(), time_budget_ms=1000.0))
    _, path = tracking_paths(ROBOT)[1]
    results = {c: ClosedLoop(path, c, 0, config).run()
               for c in ("mpc", "linear", "pure_pursuit")}
    rms = {c: float(np.sqrt(np.mean(r.lateral_m ** 2))) for c, r in results.items()}
    mpc_run = results["mpc"]
    assert mpc_run.lateral_m.max() <= 0.05
    assert mpc_run.final_position_m <= 0.03 and mpc_run.final_heading_rad <= 0.02
    assert rms["mpc"] <= 0.5 * min(rms["linear"], rms["pure_pursuit"])
    assert max(mpc_run.limit_ratios.values()) <= 1.01
    assert sum(mpc_run.fallbacks.values()) == 0


def test_obstacle_on_path_stops_without_contact_and_resumes():
    config = Config()
    for seed in range(3):
        trial = obstacle_trial(seed, config=config)
        assert trial.stopped_before and not trial.contact and trial.resumed


def test_a_reverse_line_is_driven_backwards_on_the_line_then_the_robot_turns_and_drives_on():
    """Backing out of a place the body cannot turn in: the wheels run backwards at no more
    than the segment's speed, the body stays on the line facing the way it faced, and the
    robot comes to rest before it spins and drives forwards again."""
    config = Config(steering=replace(SteeringParams(), time_budget_ms=1000.0))
    limits = sg.SegmentLimits.from_profile(ROBOT)
    back = sg.reverse_line(0.0, 0.0, 0.3, 1.2, replace(limits, max_speed=0.3))
    x, y, psi = sg.end_pose(back)
    turn = sg.spin(x, y, psi, math.pi / 2, limits)
    ahead = sg.line(x, y, psi + math.pi / 2, 1.5, limits)
    loop = ClosedLoop((back, turn, ahead), "mpc", 0, config)
    backwards, forwards = [], []
    while loop.now < 0.1 or (loop.now < 30.0 and not loop.crawler.core.done):
        loop.tick()
        speed = loop.commands[-1][0] if loop.commands else 0.0
        s = loop.model.state
        if loop.crawler.core.seg_index == 0:
            backwards.append((speed, abs(-math.sin(0.3) * s.x + math.cos(0.3) * s.y),
                              abs(math.remainder(s.psi - 0.3, 2 * math.pi))))
        elif loop.crawler.core.seg_index == 2:
            forwards.append(speed)
    result = loop.run(max_time_s=loop.now + 10.0)
    speed, lateral, heading = np.array(backwards).T
    assert speed.min() >= -0.3 * 1.01 and speed.min() < -0.25  # backwards, at its speed
    assert speed.max() <= 0.05  # never forwards along a line it is to back along
    assert lateral.max() <= 0.03 and heading.max() <= 0.05
    assert min(forwards) >= -0.05 and max(forwards) > 0.3
    assert result.final_position_m <= 0.03
    assert sum(result.fallbacks.values()) == 0
