"""The pose estimate through odometry faults: a dropout and wheel slip.

Both causes of bench_faults contacts left the heading wrong by 0.15-0.3 rad, so every later
scan was mapped rotated against the earlier map and the footprint checks tested the wrong
place:

- odometry dropout: while odometry was silent the robot braked and stopped turning, but on
  its return the filter crossed the gap with its constant-velocity model, as if the robot
  had turned on at its old spin for the whole second. The encoders count through the gap;
  their travel says where the robot went.
- wheel slip: the wheels turned 1/0.7 times as far as the ground, and the filter, taking
  the wheels' yaw rate for as good as the gyro's, put the difference into the gyro bias and
  turned with the wheels. The wheels' yaw-rate error grows with the rate; the gyro's does
  not.
"""

import math

import numpy as np

from optctl.app.faults import FaultInjector, FaultParams
from optctl.app.registry import Config
from optctl.core.executors import SimExecutor
from optctl.core.messages import VelocityCommand
from optctl.core.node import Node
from perception.pose_estimator import PoseEstimatorNode
from robot_io.sim.params import SIM_DATUM
from robot_io.sim.scene import Pose2D
from robot_io.sim.simulation import build_simulation
from robot_io.sim.world import World

CONFIG = Config()
DATUM = SIM_DATUM
DROP_S = (2.0, 3.0)


class Script(Node):
    """Drives ``command(now) -> (speed, spin)`` on ``cmd_vel``."""

    def __init__(self, command):
        super().__init__("script", rate_hz=50.0)
        self.out = self.advertise("cmd_vel", VelocityCommand)
        self.command = command

    def step(self, now):
        self.out.publish(VelocityCommand(now, *self.command(now)))


def run_fault(faults: FaultParams, command, duration_s=5.0, seed=7):
    """Truth vs. estimate (stamp, position error, heading error, true spin) of a scripted
    drive in the open with one fault."""
    world = World(name="open", start=Pose2D(0.0, 0.0, 0.0))
    sim = build_simulation(world, CONFIG.robot, CONFIG.sim, seed=seed, sensors=("odometry",))
    estimator = PoseEstimatorNode(CONFIG.pose_estimator, CONFIG.robot)
    executor = SimExecutor([*sim.nodes, Script(command), estimator], raise_errors=True)
    injector = FaultInjector(faults, CONFIG.robot, DATUM, sim, seed).attach(executor, {})
    log = []

    def record(pose):
        s = sim.robot.state
        log.append((pose.stamp, math.hypot(pose.x - s.x, pose.y - s.y),
                    math.remainder(pose.psi - s.psi, 2 * math.pi), s.spin))

    executor.bus.on("pose_actual", record)
    executor.run_until(duration_s)
    return np.array(log), injector, sim, estimator


def test_the_estimate_follows_the_wheels_across_an_odometry_dropout():
    """A left arc at 0.8 m/s, 0.6 rad/s; stopped (as the stack stops once the pose goes
    stale) while odometry is silent."""
    faults = FaultParams(odom_dropout_s=DROP_S[1] - DROP_S[0], onset_min_s=DROP_S[0],
                         onset_max_s=DROP_S[0])
    moving = DROP_S[0] + 0.1
    log, injector, sim, _ = run_fault(faults, lambda now: (0.8, 0.6) if now < moving
                                      else (0.0, 0.0))
    t, err, heading = log[:, 0], log[:, 1], log[:, 2]
    after = t > DROP_S[1]
    turned = sim.robot.state.psi
    print(f"dropout {DROP_S} s: {injector.injected['odom_dropout']} messages dropped; after "
          f"it position error {err[after].max():.3f} m, heading error "
          f"{np.abs(heading[after]).max():.3f} rad (robot turned {turned:.2f} rad)")
    assert injector.injected["odom_dropout"] >= 45
    # no pose while odometry was silent (the watchdog), then one at once when it is back
    silent = (t > DROP_S[0] + 0.1 + 1e-9) & (t < DROP_S[1])
    assert not silent.any() and after.any()
    # the robot stopped turning in the gap; the estimate knows it (CV model: 0.15 rad off)
    assert abs(log[-1, 3]) < 0.01 and turned > 1.2
    assert np.abs(heading[after]).max() < 0.02
    assert err[after].max() < 0.05


def test_the_heading_follows_the_gyro_while_the_wheels_slip():
    """Straight at 0.5 m/s with small corrections, a 1 s right turn at 0.7 rad/s, all on
    ground where the wheels lose 30 % of their travel."""
    faults = FaultParams(wheel_slip=0.3, wheel_slip_s=3.0, onset_min_s=1.5, onset_max_s=1.5)

    def command(now):
        if now < 1.0:
            return 0.0, 0.0
        return 0.5, -0.7 if 2.0 < now < 3.0 else 0.15 * math.sin(now)

    log, injector, sim, estimator = run_fault(faults, command, duration_s=7.0, seed=3)
    t, heading = log[:, 0], np.abs(log[:, 2])
    bias = estimator.ekf.gyro_bias
    true_bias = CONFIG.sim.odometry.gyro_bias_radps
    print(f"slip 1.5-4.5 s: {injector.injected['wheel_slip']} slipping steps; heading error "
          f"{heading[t < 4.5].max():.3f} rad in it, {heading.max():.3f} rad at most; gyro bias "
          f"{bias:.4f} rad/s (true {true_bias})")
    assert injector.injected["wheel_slip"] >= 290
    assert sim.robot.state.psi < -0.4  # it did turn (the ground turned 0.7 x the wheels)
    assert heading.max() < 0.05  # taking the wheels for the gyro: 0.19 rad off
    assert abs(bias - true_bias) < 0.01  # and a bias of 0.03 rad/s learned from the slip
