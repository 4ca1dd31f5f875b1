"""Collision guard: a command is judged by where the base really goes, braking included.

The cause it guards against (bench_faults, room and clutter runs): at speed the old guard
rolled a command out as if it took effect at once, for half a second; it cut the speed of
a turn toward a wall and let the spin through ("spin only"), but a base moving at 1 m/s
with both wheels braking at their limit keeps its spin for the whole metre it needs to stop,
so the robot braked along an arc into the wall.
"""

import math
from dataclasses import replace

import numpy as np

from optctl.app.registry import Config
from optctl.control.collision_guard import CollisionGuard, CollisionGuardParams
from optctl.core.executors import SimExecutor
from optctl.core.messages import CSpaceGrid, GroundTruth, PoseEstimate, VelocityCommand
from optctl.core.node import Node
from perception.inflation import CostModel
from robot_io.sim.scene import Pose2D, Scene, Wall
from robot_io.sim.simulation import build_simulation
from robot_io.sim.world import World

CONFIG = Config()
PROFILE = CONFIG.robot
RES = 0.05


def wall_world() -> World:
    """A 20 m wall along y = 0; the robot starts 1 m north of it, heading east."""
    scene = Scene(name="wall", bounds=(0.0, -1.0, 20.0, 4.0),
                  walls=(Wall(start=(0.0, 0.0), end=(20.0, 0.0), thickness_m=0.2),),
                  start=Pose2D(1.0, 1.0, 0.0))
    return World.from_scene(scene)


def true_cspace(world: World) -> CSpaceGrid:
    occupancy = world.occupancy(RES)
    costs = CostModel(RES, PROFILE.inscribed_radius_m, 0.3, 10.0).costs(occupancy.cells >= 100)
    return replace(occupancy, cells=costs.astype(np.int8), source="lidar")


class TruePose(Node):
    """``pose_actual`` from the simulator's truth (speed and spin included), and the true
    C-space on ``cspace/lidar``: only the guard is under test."""

    def __init__(self, grid: CSpaceGrid):
        super().__init__("true_pose", rate_hz=None)
        self.truth_in = self.subscribe("sim/ground_truth", GroundTruth)
        self.pose_out = self.advertise("pose_actual", PoseEstimate)
        self.map_out = self.advertise("cspace/lidar", CSpaceGrid, latched=True)
        self.grid = grid

    def step(self, now):
        if self.grid is not None:
            self.map_out.publish(replace(self.grid, stamp=now))
            self.grid = None
        t = self.truth_in.latest()
        if t is not None:
            self.pose_out.publish(PoseEstimate(now, t.x, t.y, t.psi, t.speed, t.spin))


class Swerve(Node):
    """Cruises east at 1 m/s, then from ``turn_s`` on asks for a right turn into the wall
    (as steering does when it corrects a following error toward an obstacle)."""

    def __init__(self, turn_s: float, spin: float):
        super().__init__("swerve", rate_hz=50.0)
        self.out = self.advertise("cmd_vel/steering", VelocityCommand)
        self.turn_s = turn_s
        self.spin = spin

    def step(self, now):
        spin = self.spin if now >= self.turn_s else 0.0
        self.out.publish(VelocityCommand(now, 1.0, spin))


def run_swerve(spin: float = -0.6):
    world = wall_world()
    sim = build_simulation(world, CONFIG.robot, CONFIG.sim, seed=5, sensors=())
    guard = CollisionGuard(CollisionGuardParams(), PROFILE)
    executor = SimExecutor([*sim.nodes, TruePose(true_cspace(world)), Swerve(3.0, spin),
                            guard], raise_errors=True)
    track = []
    executor.bus.on("sim/ground_truth", lambda t: track.append(
        (t.stamp, t.x, t.y, t.psi, t.speed, t.spin)))
    executor.run_until(8.0)
    return sim, guard, np.array(track)


def test_a_turn_into_a_wall_at_speed_is_braked_to_rest_short_of_it():
    sim, guard, track = run_swerve()
    t, speed = track[:, 0], track[:, 4]
    cruising = speed[(t > 2.5) & (t < 3.0)]
    rest = t[np.argmax((t > 3) & (np.abs(speed) < 0.01))]
    print(f"cruise {cruising.mean():.2f} m/s; at rest from t = {rest:.2f} s, "
          f"y {track[-1, 2]:.2f} m, heading {track[-1, 3]:.2f} rad; guard stops {guard.stops}, "
          f"spin only {guard.spin_only}, contacts {sim.collisions}")
    assert cruising.min() > 0.95  # it was really going 1 m/s when the turn came
    assert sim.collisions == 0
    assert guard.stops + guard.spin_only > 0
    assert np.all(np.abs(speed[t > 6.0]) < 0.01)  # held at rest, not creeping on
    # and it did turn toward the wall before stopping (the guard let the free part through)
    assert track[-1, 3] < -0.1


def test_inside_the_padding_the_robot_keeps_its_clearance_and_touching_only_leaves():
    """Closer than its padding to the wall, the robot may drive along it but not closer
    (the estimate that put it there may be off by the padding); with the bare body on the
    wall only a command that gets it clear passes, and a small spin that stays gets a plain
    stop, not "spin only" (a tie goes to the stop)."""
    world = wall_world()
    guard = CollisionGuard(CollisionGuardParams(), PROFILE)
    grid = true_cspace(world)
    # padded right edge at y = 0.05, inside the wall (top at y = 0.1); bare edge at 0.15
    inside = PoseEstimate(0.0, 5.0, 0.45, 0.0)
    out, why = guard.guard(VelocityCommand(0.0, 0.5, 0.0), inside, grid)
    assert why == "" and out.speed == 0.5
    moving = PoseEstimate(0.0, 5.0, 0.45, 0.0, speed=0.5)
    out, why = guard.guard(VelocityCommand(0.0, 0.5, 0.0), moving, grid)
    assert why == ""
    out, why = guard.guard(VelocityCommand(0.0, 0.5, -0.6), moving, grid)  # toward it
    assert why in ("spin_only", "stop") and out.speed == 0.0
    # bare right edge at y = 0.05: on the wall
    touching = PoseEstimate(0.0, 5.0, 0.35, 0.0)
    out, why = guard.guard(VelocityCommand(0.0, 0.7, -0.05), touching, grid)
    assert why == "stop" and (out.speed, out.spin) == (0.0, 0.0)
    # a way out (driving north, away from the wall) is let through
    away = PoseEstimate(0.0, 5.0, 0.35, math.pi / 2)
    out, why = guard.guard(VelocityCommand(0.0, 0.5, 0.0), away, grid)
    assert why == "" and out.speed == 0.5
