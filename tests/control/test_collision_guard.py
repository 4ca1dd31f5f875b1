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
import pytest

from optctl.app.faults import outline
from optctl.app.registry import Config
from optctl.control.collision_guard import CollisionGuard, CollisionGuardParams, sonar_points
from optctl.core.executors import SimExecutor
from optctl.core.messages import CSpaceGrid, GroundTruth, PoseEstimate, SonarPings, VelocityCommand
from optctl.core.node import Node
from perception.inflation import CostModel
from robot_io.sim.scene import MovingObstacle, Pose2D, Scene, Wall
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
    # and it did turn toward the wall before stopping (the guard let the free part through)
    assert track[-1, 3] < -0.1
    # at rest it may still turn on the spot (its padding shrinking as a path's first spin
    # may) and edge on keeping the clearance it has, but not drive on: it ends at rest
    # within its padding of where it stopped, the bare body never on the wall
    assert abs(speed[-1]) < 0.01
    moved = np.hypot(*(track[-1, 1:3] - track[t == rest][0, 1:3]))
    assert moved < PROFILE.footprint_padding_m
    assert min(bare_clearance(*pose) for pose in track[:, 1:4]) > 0.0


def bare_clearance(x: float, y: float, psi: float) -> float:
    """How far the bare footprint at (x, y, psi) is from the top of wall_world's wall."""
    corners = np.asarray(PROFILE.footprint, dtype=float)
    return float(np.min(y + corners[:, 0] * math.sin(psi) + corners[:, 1] * math.cos(psi))
                 - 0.1)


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


def test_from_rest_a_spin_on_the_spot_may_give_up_padding_but_a_moving_turn_may_not():
    """The planner starts a path with a spin on the spot where only the bare body fits the
    whole turn (a tight gap); the guard lets that spin through, as the path's check did, or
    the robot stands there until the run times out (BARN worlds 231, 237). A turn that
    travels keeps the padding, and a spin that would put the bare body on the wall is
    still stopped."""
    world = wall_world()
    grid = true_cspace(world)
    guard = CollisionGuard(CollisionGuardParams(hold_s=0.5), PROFILE)
    # heading -0.5: the padded body fits; spinning right swings the 0.7 m nose toward the
    # wall: the padded body would meet it (by up to 0.04 m), the bare one stays 0.09 clear
    at_rest = PoseEstimate(0.0, 5.0, 0.95, -0.5)
    out, why = guard.guard(VelocityCommand(0.0, 0.0, -2.0), at_rest, grid)
    assert why == "" and out.spin == -2.0
    out, why = guard.guard(VelocityCommand(0.0, 0.3, -2.0), at_rest, grid)
    assert why == "spin_only" and (out.speed, out.spin) == (0.0, -2.0)
    rolling = PoseEstimate(0.0, 5.0, 0.95, -0.5, speed=0.3)
    out, why = guard.guard(VelocityCommand(0.0, 0.0, -2.0), rolling, grid)
    assert why == "stop"
    # 0.1 m closer the bare nose would reach the wall
    out, why = guard.guard(VelocityCommand(0.0, 0.0, -2.0),
                           PoseEstimate(0.0, 5.0, 0.85, -0.5), grid)
    assert why == "stop"


class PopUp(Node):
    """A barrel of radius 0.3 m appears ``gap_m`` ahead of the footprint's front, on the
    robot's line, at the first step from ``at_s`` on."""

    def __init__(self, sim, at_s: float, gap_m: float):
        super().__init__("popup", rate_hz=100.0)
        self.sim, self.at_s, self.gap_m = sim, at_s, gap_m
        self.barrel: MovingObstacle | None = None

    def step(self, now):
        if self.barrel is None and now >= self.at_s:
            state = self.sim.robot.state
            front = max(x for x, _ in PROFILE.footprint)
            self.barrel = MovingObstacle(x=state.x + front + self.gap_m + 0.3, y=state.y,
                                         radius_m=0.3, appear_s=now)
            self.sim.world.dynamic = (*self.sim.world.dynamic, self.barrel)


class Cruise(Node):
    """Asks for 1 m/s straight ahead, for ever (a stack that does not know the barrel)."""

    def __init__(self):
        super().__init__("cruise", rate_hz=50.0)
        self.out = self.advertise("cmd_vel/steering", VelocityCommand)

    def step(self, now):
        self.out.publish(VelocityCommand(now, 1.0, 0.0))


def run_popup(scan_topic: str = "scan"):
    """No maps at all (a mapper that died before the run): the guard has its raw points."""
    world = wall_world()
    sim = build_simulation(world, CONFIG.robot, CONFIG.sim, seed=5, sensors=("lidar",))
    popup = PopUp(sim, 3.0, 1.2)
    guard = CollisionGuard(CollisionGuardParams(), PROFILE, scan_topic=scan_topic)
    executor = SimExecutor([*sim.nodes, TruePose(None), Cruise(), popup, guard],
                           raise_errors=True)
    needed, braked = [], []

    def saw(scan):  # the first scan after which the command in force must be braked for
        if popup.barrel is None or needed:
            return
        t = sim.robot.state
        truth = PoseEstimate(scan.stamp, t.x, t.y, t.psi, t.speed, t.spin)
        if guard.first_hit(None, truth, (1.0, 0.0), outline(popup.barrel, scan.stamp)) < math.inf:
            needed.append(scan.stamp)

    executor.bus.on("scan", saw)
    executor.bus.on("cmd_vel", lambda c: braked.append(c.stamp)
                    if popup.barrel and not braked and c.speed < 0.5 else None)
    executor.run_until(7.0)
    state = sim.robot.state
    front = state.x + max(x for x, _ in PROFILE.footprint)
    clearance = popup.barrel.x - popup.barrel.radius_m - front
    return sim, guard, needed, braked, clearance


def test_an_obstacle_that_pops_up_is_braked_for_within_the_scan_that_shows_it():
    """With no map at all, a barrel that appears 1.2 m ahead at 1 m/s is stopped for from
    the raw scan: the stop goes out at the instant of the first scan after which the
    cruise, rolled out from the true state against the true barrel, would meet it (not
    before: the guard is the last resort, the profiler brakes gently earlier when the map
    has the barrel), and the robot comes to rest short of it. A guard with maps only, and
    no map, runs into it."""
    sim, guard, needed, braked, clearance = run_popup()
    print(f"braking needed from the scan at {needed}, braked at {braked}, clearance at rest "
          f"{clearance:.3f} m, contacts {sim.collisions}, stops {guard.stops}")
    assert needed and braked
    # at that instant (simulated time), or a scan before it (range noise, the margin)
    assert needed[0] - 0.03 <= braked[0] <= needed[0] + 1e-9
    assert sim.collisions == 0 and clearance > 0.0
    assert abs(sim.robot.state.speed) < 0.01
    blind_sim, *_ = run_popup(scan_topic="no_scan")
    assert blind_sim.collisions > 0


def test_raw_points_keep_the_margin_and_a_robot_that_close_may_only_back_away():
    guard = CollisionGuard(CollisionGuardParams(), PROFILE)
    front = max(x for x, _ in PROFILE.footprint)
    ahead = lambda d: np.array([[front + d, 0.0]])  # noqa: E731 - a point d ahead
    moving = PoseEstimate(0.0, 0.0, 0.0, 0.0, speed=0.5)
    # at 0.5 m/s the base needs about 0.25 m (lag, then braking at the wheels' limit)
    assert guard.guard(VelocityCommand(0.0, 0.5, 0.0), moving, None, ahead(0.2))[1] == "stop"
    assert guard.guard(VelocityCommand(0.0, 0.5, 0.0), moving, None, ahead(0.45))[1] == ""
    standing = PoseEstimate(0.0, 0.0, 0.0, 0.0)
    near = ahead(0.03)  # inside the 0.05 m margin
    assert guard.guard(VelocityCommand(0.0, 0.3, 0.0), standing, None, near)[1] == "stop"
    out, why = guard.guard(VelocityCommand(0.0, -0.3, 0.0), standing, None, near)
    assert why == "" and out.speed == -0.3  # away from it


def test_sonar_echoes_become_arcs_across_the_beam_only_within_reach():
    pings = SonarPings(0.0, np.array([0.5, 0.9, 5.0], dtype=np.float32), 0.1, 5.0)
    sensors = [(0.0, 0.0, 0.0), (1.0, 0.0, math.pi / 2), (2.0, 0.0, 0.0)]
    points = sonar_points(pings, sensors, 0.4, 0.6)
    assert len(points) >= 5  # only the first: the second is beyond reach, the third no echo
    assert np.allclose(np.hypot(*points.T), 0.5)
    bearings = np.arctan2(points[:, 1], points[:, 0])
    assert bearings.min() == pytest.approx(-0.2) and bearings.max() == pytest.approx(0.2)


def test_when_commands_come_late_a_command_is_rolled_out_until_the_next_can_take_over():
    """On an overloaded computer (CI's run: the steering loop's p99 period 63 ms, the
    physics thread up to 94 ms late) a command drives the base until the next one arrives,
    from a pose already old: a point the base stops short of with commands at 50 Hz is
    too close when they come 0.25 s apart and the pose is 0.1 s old."""
    front = max(x for x, _ in PROFILE.footprint)
    point = np.array([[front + 0.8, 0.0]])
    command = VelocityCommand(0.0, 1.0, 0.0)

    def verdict(gap_s: float, pose_age_s: float) -> str:
        guard = CollisionGuard(CollisionGuardParams(), PROFILE)
        for k in range(10):
            guard.note_command(k * gap_s, PoseEstimate(k * gap_s - pose_age_s, 0.0, 0.0, 0.0,
                                                       speed=1.0))
        pose = PoseEstimate(9 * gap_s - pose_age_s, 0.0, 0.0, 0.0, speed=1.0)
        return guard.guard(command, pose, None, point)[1]

    assert verdict(0.02, 0.0) == ""  # on time: held hold_s (0.1 s), then braked, it stops
    assert verdict(0.25, 0.1) == "stop"
    guard = CollisionGuard(CollisionGuardParams(), PROFILE)
    guard.note_command(0.0, None)
    guard.note_command(3.0, None)  # a pause of the stream (the base's watchdog stops it)
    assert guard.hold_s == CollisionGuardParams().hold_s
