"""LIDAR and sonar mappers in the simulator: a drive through a known world, a removed
obstacle. The robot follows waypoints with a small pursuit law on the true pose (no
planner); the mappers get the true pose on ``pose_actual`` so the map is what is judged."""

from __future__ import annotations

import math

import numpy as np
from scipy import ndimage

from optctl.app.registry import Config
from optctl.core.executors import SimExecutor
from optctl.core.messages import GroundTruth, PoseEstimate, VelocityCommand
from optctl.core.node import Node
from perception.lidar_mapper import LidarMapperNode
from perception.sonar_mapper import SonarMapperNode
from robot_io.sim.scene import Box, MovingObstacle, Pose2D, Wall
from robot_io.sim.simulation import build_simulation
from robot_io.sim.world import World, load_world

ROOM_TOUR = [(3.0, 2.0), (4.5, 4.0), (7.5, 4.0), (10.0, 6.2), (10.8, 3.5), (7.5, 4.0),
             (4.5, 4.0), (2.5, 4.8), (1.5, 3.0)]


class WaypointDriver(Node):
    """Turn toward the next waypoint, drive when roughly facing it."""

    def __init__(self, sim, waypoints):
        super().__init__("driver", rate_hz=20.0)
        self.sim = sim
        self.waypoints = list(waypoints)
        self.out = self.advertise("cmd_vel", VelocityCommand)

    def step(self, now):
        s = self.sim.robot.state
        while self.waypoints and math.hypot(self.waypoints[0][0] - s.x,
                                            self.waypoints[0][1] - s.y) < 0.3:
            self.waypoints.pop(0)
        if not self.waypoints:
            self.out.publish(VelocityCommand(now, 0.0, 0.0))
            return
        gx, gy = self.waypoints[0]
        err = math.remainder(math.atan2(gy - s.y, gx - s.x) - s.psi, 2 * math.pi)
        speed = 0.6 * max(0.0, math.cos(err)) if abs(err) < 0.6 else 0.0
        self.out.publish(VelocityCommand(now, speed, max(-1.0, min(1.0, 2.0 * err))))


class TruePose(Node):
    """``sim/ground_truth`` -> ``pose_actual``."""

    def __init__(self):
        super().__init__("true_pose")
        self.truth = self.subscribe("sim/ground_truth", GroundTruth, depth=10)
        self.out = self.advertise("pose_actual", PoseEstimate)

    def step(self, now):
        for t in self.truth.take():
            self.out.publish(PoseEstimate(t.stamp, t.x, t.y, t.psi, t.speed, t.spin))


def _run(world, sensors, mapper_cls, section, waypoints=(), start=None):
    config = Config()
    sim = build_simulation(world, config.robot, config.sim, seed=4, sensors=sensors, start=start)
    mapper = mapper_cls(getattr(config, section), config.robot)
    nodes = [*sim.nodes, WaypointDriver(sim, waypoints), TruePose(), mapper]
    executor = SimExecutor(nodes, raise_errors=True)
    return sim, mapper, executor


def test_lidar_map_of_a_drive_matches_the_world():
    world = load_world("room")
    sim, mapper, ex = _run(world, ("lidar",), LidarMapperNode, "lidar_mapper",
                           ROOM_TOUR)
    lidar = sim.lidar
    seen = []

    def visible(scan):  # true surface cells the scanner saw: the recall's denominator
        s = sim.robot.state
        c, sn = math.cos(s.psi), math.sin(s.psi)
        m = lidar.mount
        lx, ly = s.x + c * m.x - sn * m.y, s.y + sn * m.x + c * m.y
        a = lidar.local_angles + s.psi + m.yaw
        r = world.raycast(lx, ly, a, 30.0)
        ok = np.isfinite(r)
        r = r[ok] + 0.01  # just inside the surface
        seen.append(np.stack([lx + r * np.cos(a[ok]), ly + r * np.sin(a[ok])], 1))

    ex.bus.on("scan", visible)
    ex.run_until(90.0, until=lambda: not ex.nodes[-3].waypoints)
    assert not ex.nodes[-3].waypoints, "the scripted tour did not finish"
    assert sim.collisions == 0
    g = mapper.grid
    truth = world.occupancy(g.resolution_m)
    true_occ = truth.cells == 100
    mapped = g.occupied()
    rows, cols = np.nonzero(mapped)
    mx = g.origin_x + (cols + 0.5) * g.resolution_m
    my = g.origin_y + (rows + 0.5) * g.resolution_m
    near_truth = ndimage.binary_dilation(true_occ, np.ones((3, 3), bool))
    precision = float(np.mean(_lookup(near_truth, truth, mx, my)))
    pts = np.concatenate(seen)
    vc, vr = truth.world_to_cell(pts[:, 0], pts[:, 1])
    visible_cells = np.unique(np.stack([vr, vc], 1), axis=0)
    vx, vy = truth.cell_center(visible_cells[:, 1], visible_cells[:, 0])
    near_map = ndimage.binary_dilation(mapped, np.ones((3, 3), bool))
    recall = float(np.mean(_lookup_grid(near_map, g, vx, vy)))
    print(f"room tour: {mapper.integrated} scans, {len(rows)} occupied cells, "
          f"precision {precision:.3f}, recall {recall:.3f} over {len(vx)} visible cells")
    assert mapper.integrated > 2000 and not mapper.rejected
    assert precision >= 0.9 and recall >= 0.9


def _lookup(mask, grid, x, y):
    col, row = grid.world_to_cell(x, y)
    inside = (col >= 0) & (col < grid.width) & (row >= 0) & (row < grid.height)
    out = np.zeros(len(x), dtype=bool)
    out[inside] = mask[row[inside], col[inside]]
    return out


def _lookup_grid(mask, g, x, y):
    col, row = np.floor(g.to_cells(x, y)).astype(int)
    h, w = mask.shape
    inside = (col >= 0) & (col < w) & (row >= 0) & (row < h)
    out = np.zeros(len(x), dtype=bool)
    out[inside] = mask[row[inside], col[inside]]
    return out


def test_removed_obstacle_clears_within_two_seconds():
    walls = [Wall(start=(-1.0, -3.0), end=(-1.0, 3.0)), Wall(start=(6.0, -3.0), end=(6.0, 3.0)),
             Wall(start=(-1.0, -3.0), end=(6.0, -3.0)), Wall(start=(-1.0, 3.0), end=(6.0, 3.0))]
    gone_at = 4.0
    box = MovingObstacle(x=3.0, y=0.0, shape="box", size=(0.6, 0.6), disappear_s=gone_at)
    world = World(name="removal", walls=walls, dynamic=[box], start=Pose2D(0.0, 0.0, 0.0))
    sim, mapper, ex = _run(world, ("lidar",), LidarMapperNode, "lidar_mapper")
    published = []
    ex.bus.on("cspace/lidar", published.append)
    ex.run_until(gone_at)
    g = mapper.grid
    xs, ys = np.meshgrid(np.linspace(2.72, 3.28, 12), np.linspace(-0.28, 0.28, 12))
    col, row = np.floor(g.to_cells(xs.ravel(), ys.ravel())).astype(int)
    assert g.occupied()[row, col].any(), "the box was never mapped"
    front = g.occupied()[row, col].sum()
    cleared_at = None
    t = gone_at
    while t < gone_at + 3.0:
        t += 0.05
        ex.run_until(t)
        if not g.occupied()[row, col].any():
            cleared_at = t
            break
    print(f"box: {front} occupied cells; cleared {cleared_at - gone_at:.2f} s after removal")
    assert cleared_at is not None and cleared_at - gone_at <= 2.0
    ex.run_until(cleared_at + 0.6)  # the next full map (2 Hz) shows it free
    last = published[-1]
    assert last.cost_at(3.0, 0.0) < 100


def test_sonar_map_sees_the_room():
    world = load_world("room")
    sim, mapper, ex = _run(world, ("sonar",), SonarMapperNode, "sonar_mapper",
                           ROOM_TOUR[:4])
    ex.run_until(40.0, until=lambda: not ex.nodes[-3].waypoints)
    g = mapper.grid
    truth = world.occupancy(g.resolution_m)
    near_truth = ndimage.binary_dilation(truth.cells == 100, np.ones((9, 9), bool))
    rows, cols = np.nonzero(g.occupied())
    mx = g.origin_x + (cols + 0.5) * g.resolution_m
    my = g.origin_y + (rows + 0.5) * g.resolution_m
    precision = float(np.mean(_lookup(near_truth, truth, mx, my)))
    free_rows, free_cols = np.nonzero(g.logodds < g.model.free_below)
    fx = g.origin_x + (free_cols + 0.5) * g.resolution_m
    fy = g.origin_y + (free_rows + 0.5) * g.resolution_m
    free_ok = float(np.mean(~_lookup(truth.cells == 100, truth, fx, fy)))
    print(f"sonar: {mapper.integrated} pings, {len(rows)} occupied cells within 0.2 m of a "
          f"wall: {precision:.3f}; free cells truly free: {free_ok:.3f}")
    assert mapper.integrated > 150 and not mapper.rejected
    assert len(rows) > 200 and precision > 0.8 and free_ok > 0.99


def test_a_robot_standing_by_a_box_corner_paints_no_sonar_arc_across_free_space():
    # A 5 m wide corridor; the robot stands at (3, 0) for 60 s. The box's corner is at the
    # edge of the 45-degree sonar's cone, 1.2 m out: only the cone's edge ray hits it, so
    # the echo's arc runs from the corner across free space. Heard 600 times from one
    # place, it used to be painted solid there.
    walls = [Wall(start=(-1.0, -2.5), end=(10.0, -2.5)), Wall(start=(-1.0, 2.5), end=(10.0, 2.5)),
             Wall(start=(-1.0, -2.5), end=(-1.0, 2.5)), Wall(start=(10.0, -2.5), end=(10.0, 2.5))]
    corner = (3.905, 1.192)
    box = Box(x=corner[0] - 0.3, y=(corner[1] + 2.5) / 2, size=(0.6, 2.5 - corner[1]))
    world = World(name="corner", walls=walls, boxes=[box], start=Pose2D(3.0, 0.0, 0.0))
    sim, mapper, ex = _run(world, ("sonar",), SonarMapperNode, "sonar_mapper")
    truth = world.occupancy(mapper.grid.resolution_m)
    near = ndimage.binary_dilation(truth.cells == 100, np.ones((7, 7), bool))  # 0.15 m
    worst = 0
    corner_evidence = 0.0
    t = 0.0
    while t < 60.0:
        t += 1.0
        ex.run_until(t)
        g = mapper.grid
        col, row = np.floor(g.to_cells(*corner)).astype(int)
        corner_evidence = max(corner_evidence, g.logodds[row - 2:row + 3, col - 2:col + 3].max())
        rows, cols = np.nonzero(g.occupied())
        mx = g.origin_x + (cols + 0.5) * g.resolution_m
        my = g.origin_y + (rows + 0.5) * g.resolution_m
        worst = max(worst, int(np.sum(~_lookup(near, truth, mx, my))))
    print(f"60 s standing: {mapper.integrated} pings, {mapper.mapper.repeated_pings} sonar "
          f"readings from an unchanged view; at worst {worst} occupied cells > 0.15 m from "
          f"any obstacle")
    assert sim.collisions == 0 and mapper.integrated >= 590
    assert worst == 0
    # the corner itself was heard (its arc held evidence, only not enough for a wall)
    assert corner_evidence > 0.1
