"""LIDAR mapper: the kernel, growth, C-space, bad input, publication, forgetting."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from benchmarks.bench_mapping import naive_integrate
from optctl.core.bus import Bus
from optctl.core.messages import CSpaceGrid, CSpaceTile, LaserScan, PoseEstimate
from optctl.core.robot import MountPose, RobotProfile
from perception.grid import TILE, GridParams, LogOddsGrid
from perception.inflation import CostModel, IncrementalCSpace, compose
from perception.lidar_mapper import LidarMapper, LidarMapperNode, LidarMapperParams
from perception.mapper_base import PoseBuffer

ROBOT = RobotProfile(lidar_mount=MountPose())


def box_scan(x, y, psi, beams=181, fov=math.pi, half=4.0, stamp=0.0, range_max=30.0):
    """Exact ranges from (x, y, psi) to the walls of the square |x|, |y| <= half."""
    a = -fov / 2 + fov / (beams - 1) * np.arange(beams) + psi
    c, s = np.cos(a), np.sin(a)
    with np.errstate(divide="ignore"):
        tx = np.where(c > 0, (half - x) / c, np.where(c < 0, (-half - x) / c, np.inf))
        ty = np.where(s > 0, (half - y) / s, np.where(s < 0, (-half - y) / s, np.inf))
    r = np.minimum(tx, ty)
    return LaserScan(stamp, -fov / 2, fov / (beams - 1), r, 0.05, range_max)


def square_mapper(**overrides) -> LidarMapper:
    params = LidarMapperParams(grid=GridParams(initial_size_m=12.0), **overrides)
    m = LidarMapper(params, ROBOT)
    for k in range(8):
        psi = k * math.pi / 4
        m.integrate(box_scan(0.3 * math.cos(psi), 0.2, psi), (0.3 * math.cos(psi), 0.2, psi))
    return m


def test_kernel_matches_plain_python_bresenham():
    rng = np.random.default_rng(3)
    fast = LidarMapper(LidarMapperParams(), ROBOT)
    slow = LidarMapper(LidarMapperParams(), ROBOT)
    mark: dict = {}
    for k in range(1, 6):
        pose = (rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(-3, 3))
        scan = box_scan(*pose)
        ranges = np.array(scan.ranges)
        ranges[rng.integers(0, 181, 10)] = np.inf  # some no-return beams
        scan = dataclasses.replace(scan, ranges=ranges)
        fast.integrate(scan, pose)
        naive_integrate(slow.grid, scan, pose, k, mark)
    assert np.count_nonzero(fast.grid.logodds) > 5000
    np.testing.assert_allclose(fast.grid.logodds, slow.grid.logodds, atol=1e-5)


def test_walls_occupied_inside_free():
    m = square_mapper()
    g = m.grid
    occ = g.occupied()
    rows, cols = np.nonzero(occ)
    x = g.origin_x + (cols + 0.5) * g.resolution_m
    y = g.origin_y + (rows + 0.5) * g.resolution_m
    wall_distance = np.minimum(np.abs(np.abs(x) - 4.0), np.abs(np.abs(y) - 4.0))
    assert len(rows) > 500
    assert np.mean(wall_distance <= g.resolution_m) > 0.99
    col, row = np.floor(g.to_cells(np.array([0.0, 1.5, -1.5]),
                                   np.array([0.0, -1.5, 1.5]))).astype(int)
    assert (g.logodds[row, col] < g.model.free_below).all()


def test_grid_grows_and_keeps_world_coordinates():
    m = LidarMapper(LidarMapperParams(grid=GridParams(initial_size_m=4.0)), ROBOT)
    m.integrate(box_scan(0, 0, 0, half=1.5), (0.0, 0.0, 0.0))
    g = m.grid
    xs, ys = _occupied_xy(g)
    probe = (xs, ys)
    values = g.logodds[_cells(g, *probe)]
    shape = g.shape
    m.integrate(box_scan(0, 0, 0, half=15.0), (0.0, 0.0, 0.0))  # reaches well past the edge
    assert g.grown >= 1 and g.shape[0] > shape[0] and g.shape[1] > shape[1]
    tiles = g.origin_x / (TILE * g.resolution_m)
    assert tiles == pytest.approx(round(tiles), abs=1e-9)  # tile edges stay put in the world
    assert g.logodds[_cells(g, 15.01, 0.0)] > 0  # the far wall is where it is in the world
    grown = g.shape
    assert g.ensure_contains(-40.0, -1.0, 1.0, 1.0)  # growth alone moves no cell
    assert g.shape[1] > grown[1] and g.shape[0] == grown[0]
    before = g.logodds[_cells(g, 15.01, 0.0)]
    assert before > 0
    assert len(values) > 50 and (values > 0).all()
    # every updated cell stays inside the extent forgetting sweeps, through the growths
    r0, r1, c0, c1 = g.extent
    outside = g.logodds.copy()
    outside[r0:r1, c0:c1] = 0
    assert not outside.any() and (r1 - r0) * (c1 - c0) < 0.5 * g.logodds.size
    g.decay(10.0)
    assert not g.logodds.any()


def _cells(g: LogOddsGrid, x, y):
    col, row = np.floor(g.to_cells(x, y)).astype(int)
    return row, col


def _occupied_xy(g: LogOddsGrid):
    rows, cols = np.nonzero(g.occupied())
    return g.origin_x + (cols + 0.5) * g.resolution_m, g.origin_y + (rows + 0.5) * g.resolution_m


def test_cost_model_lethal_then_falls_off():
    model = CostModel(0.05, 0.3, 0.3, 10.0)
    occ = np.zeros((101, 101), dtype=bool)
    occ[50, 50] = True
    costs = model.costs(occ)
    d = np.hypot(*np.meshgrid(np.arange(101) - 50, np.arange(101) - 50)) * 0.05
    assert (costs[d <= 0.29] == 100).all()
    ring = (d > 0.31) & (d < 0.59)
    assert (costs[ring] >= 1).all() and (costs[ring] < 100).all()
    assert (costs[d > 0.62] == 0).all()
    # monotone fall-off along a ray
    line = costs[50, 50:]
    assert (np.diff(line.astype(int)) <= 0).all()
    np.testing.assert_array_equal(costs, model.costs_scipy(occ))


def test_incremental_cspace_equals_full_recompute():
    rng = np.random.default_rng(0)
    m = square_mapper()
    cs = m.cspace
    cs.full_refresh()
    for k in range(10):
        pose = (rng.uniform(-2, 2), rng.uniform(-2, 2), rng.uniform(-3, 3))
        scan = box_scan(*pose)
        ranges = np.array(scan.ranges)
        ranges[rng.integers(0, 181, 20)] = rng.uniform(0.5, 3.0, 20)  # clutter
        m.integrate(dataclasses.replace(scan, ranges=ranges), pose)
        if k % 3 == 0:
            m.grid.decay(0.3)
        cs.refresh()
    incremental = cs.cells.copy()
    cs.full_refresh()
    np.testing.assert_array_equal(incremental, cs.cells)
    assert (incremental == 100).sum() > 1000 and (incremental == -1).sum() > 1000


def test_local_recost_matches_opencv_and_reports_exactly_the_changed_tiles():
    rng = np.random.default_rng(4)
    grid = LogOddsGrid(0.05, 0.0, 0.0, 32.0)
    model = CostModel(0.05, 0.3, 0.3, 10.0)
    cs = IncrementalCSpace(grid, CostModel(0.05, 0.3, 0.3, 10.0))
    whole = []  # transforms of the whole grid: none, every refresh here is local
    cs.model.costs = lambda occupied: whole.append(1) or model.costs(occupied)
    h, w = grid.shape
    for k in range(40):
        before = cs.cells.copy()
        rows, cols = rng.integers(0, h, 12), rng.integers(0, w, 12)
        if k % 3 == 0:  # walls along a row and along a column, from the grid's edges
            r, c = int(rng.integers(0, h)), int(rng.integers(0, w))
            rows = np.concatenate([rows, np.full(90, r), np.arange(90) + (h - 90) * (k % 2)])
            cols = np.concatenate([cols, np.arange(90) + (w - 90) * (k % 2), np.full(90, c)])
        grid.apply(rows, cols, rng.choice([3.0, -2.0, -0.3], len(rows)))
        if k % 4 == 3:
            grid.decay(0.6)
        changed = cs.refresh()
        np.testing.assert_array_equal(cs.cells, compose(model.costs(grid.occupied()),
                                                        grid.known()))
        differs = (before != cs.cells).reshape(h // TILE, TILE, w // TILE, TILE).any(axis=(1, 3))
        np.testing.assert_array_equal(changed, differs)
    assert not whole and (cs.cells >= CSpaceGrid.UNSEEN).sum() > 3000


def test_bad_input_is_counted_and_never_reaches_the_map():
    m = square_mapper()
    before = m.grid.logodds.copy()
    good = box_scan(0, 0, 0)
    assert m.integrate(good, (math.nan, 0.0, 0.0)) == "bad_pose"
    assert m.integrate(dataclasses.replace(good, angle_increment=0.1), (0, 0, 0)) == \
        "beam_count"  # 181 beams cannot be 0.1 rad apart in one turn
    assert m.integrate(dataclasses.replace(good, angle_increment=math.nan), (0, 0, 0)) == \
        "bad_geometry"
    np.testing.assert_array_equal(m.grid.logodds, before)
    strict = LidarMapper(LidarMapperParams(expected_beams=361), ROBOT)
    assert strict.integrate(good, (0, 0, 0)) == "beam_count"
    # NaN, negative and -inf beams are skipped, the rest of the scan is used as usual
    ranges = np.array(good.ranges)
    ranges[:30] = np.nan
    ranges[30:40] = -1.0
    ranges[40:45] = -np.inf
    bad = dataclasses.replace(good, ranges=ranges)
    ref = square_mapper()
    clean = np.array(good.ranges)
    assert m.integrate(bad, (0, 0, 0)) is None
    assert m.bad_beams == 45
    ref.integrate(dataclasses.replace(good, ranges=np.where(np.arange(181) < 45, np.nan,
                                                            clean)), (0, 0, 0))
    np.testing.assert_array_equal(m.grid.logodds, ref.grid.logodds)
    assert np.isfinite(m.grid.logodds).all()


def test_no_return_clears_but_marks_nothing():
    params = LidarMapperParams(no_return_clear_m=3.0)
    m = LidarMapper(params, ROBOT)
    scan = LaserScan(0.0, -0.1, 0.1, np.full(3, np.inf), 0.05, 30.0)
    m.integrate(scan, (0.0, 0.0, 0.0))
    g = m.grid
    assert not g.occupied().any()
    col, row = np.floor(g.to_cells(np.array([2.9, 3.2]), np.array([0.0, 0.0]))).astype(int)
    assert g.logodds[row[0], col[0]] < 0 and g.logodds[row[1], col[1]] == 0


def test_pose_buffer_interpolates_and_refuses_stale():
    buf = PoseBuffer(max_age_s=0.1)
    assert buf.add(PoseEstimate(1.0, 0.0, 0.0, 3.0)) is None
    assert buf.add(PoseEstimate(1.1, 1.0, 2.0, -3.0)) is None
    x, y, psi = buf.at(1.05)
    assert (x, y) == pytest.approx((0.5, 1.0))
    assert math.remainder(psi - math.pi, 2 * math.pi) == pytest.approx(0.0, abs=1e-9)
    assert buf.at(1.15) == (1.0, 2.0, -3.0)
    assert buf.at(1.5) is None
    assert buf.add(PoseEstimate(1.0, 0.0, 0.0, 0.0)) == "pose_time_backwards"
    assert buf.add(PoseEstimate(1.2, math.nan, 0.0, 0.0)) == "bad_pose"


def _node(decay_per_s: float = 0.05, **grid):
    params = LidarMapperParams(grid=GridParams(initial_size_m=12.0, **grid),
                               decay_per_s=decay_per_s)
    node = LidarMapperNode(params, ROBOT)
    bus = Bus()
    node.bind(bus)
    maps, tiles = [], []
    bus.on("cspace/lidar", maps.append)
    bus.on("cspace/lidar/updates", tiles.append)
    return node, bus, maps, tiles


def test_node_publishes_full_map_then_tiles_that_rebuild_it():
    node, bus, maps, tiles = _node(full_map_rate_hz=0.5, updates_rate_hz=50.0)
    t = 0.0
    for k in range(40):
        t = 0.02 * k
        pose = (0.5 * math.sin(t), 0.3, 0.4 * t)
        bus.publish("pose_actual", PoseEstimate(t, *pose))
        bus.publish("scan", box_scan(*pose, stamp=t))
        node.step(t)
    assert node.integrated == 40 and not node.rejected
    assert len(maps) == 1 and len(tiles) > 0
    rebuilt = np.array(maps[0].cells)
    for tile in tiles:
        assert isinstance(tile, CSpaceTile)
        h, w = tile.cells.shape
        rebuilt[tile.row:tile.row + h, tile.col:tile.col + w] = tile.cells
    node.cspace.refresh()
    np.testing.assert_array_equal(rebuilt, node.cspace.cells)
    late = []
    bus.on("cspace/lidar", late.append)  # latched: a late joiner gets the last full map
    assert isinstance(late[0], CSpaceGrid) and late[0].source == "lidar"


def test_node_counts_time_backwards_missing_and_bad_poses():
    node, bus, maps, _ = _node(decay_per_s=0.0)
    bus.publish("pose_actual", PoseEstimate(1.0, 0.0, 0.0, 0.0))
    bus.publish("scan", box_scan(0, 0, 0, stamp=1.0))
    node.step(1.0)
    before = node.grid.logodds.copy()
    bus.publish("scan", box_scan(0, 0, 0, stamp=0.5))  # time going backwards
    bus.publish("pose_actual", PoseEstimate(1.1, math.nan, 0.0, 0.0))
    node.step(1.1)
    bus.publish("scan", box_scan(0, 0, 0, stamp=3.0))  # no pose anywhere near
    node.step(3.2)
    assert node.rejected == {"time_backwards": 1, "bad_pose": 1, "no_pose": 1}
    assert node.integrated == 1
    np.testing.assert_array_equal(node.grid.logodds, before)


def test_scan_waits_for_its_pose():
    node, bus, _, _ = _node()
    bus.publish("pose_actual", PoseEstimate(1.0, 0.0, 0.0, 0.0))
    bus.publish("scan", box_scan(0.1, 0, 0, stamp=1.01))
    node.step(1.01)
    assert node.integrated == 0 and len(node.pending) == 1
    bus.publish("pose_actual", PoseEstimate(1.02, 0.2, 0.0, 0.0))
    node.step(1.02)
    assert node.integrated == 1 and not node.rejected


def test_forgetting_decays_to_unknown():
    node, bus, _, _ = _node(decay_interval_s=0.1)
    bus.publish("pose_actual", PoseEstimate(0.0, 0.0, 0.0, 0.0))
    bus.publish("scan", box_scan(0, 0, 0, stamp=0.0))
    node.step(0.0)
    occupied = node.grid.occupied().sum()
    assert occupied > 100
    # nothing re-observed: one hit (0.85) stays above 0.5 for 0.35 / 0.05 = 7 s, then the
    # wall is gone, and every cell is unknown once it reaches 0
    for k in range(1, 200):
        node.step(0.5 * k)
        if k == 12:
            assert node.grid.occupied().sum() == occupied
        if k == 16:
            assert node.grid.occupied().sum() == 0
    assert node.grid.occupied().sum() == 0
    assert not node.grid.known().any()


def test_node_sends_a_full_map_when_the_grid_grows():
    node, bus, maps, tiles = _node(full_map_rate_hz=0.1, updates_rate_hz=100.0)
    bus.publish("pose_actual", PoseEstimate(0.0, 0.0, 0.0, 0.0))
    bus.publish("scan", box_scan(0, 0, 0, stamp=0.0))
    node.step(0.0)
    assert len(maps) == 1
    for k in range(1, 4):
        t = 0.1 * k
        x = 10.0 * k  # drives off the 12 m grid
        bus.publish("pose_actual", PoseEstimate(t, x, 0.0, 0.0))
        bus.publish("scan", box_scan(0, 0, 0, stamp=t))
        node.step(t)
    assert node.grid.grown >= 2 and len(maps) >= 3
    last = maps[-1]
    assert (last.origin_x, last.origin_y) == (node.grid.origin_x, node.grid.origin_y)
    assert last.cells.shape == node.grid.shape
    assert last.cost_at(34.01, 0.0) == 100  # the wall 4 m ahead of the last pose


def test_the_grid_starts_around_the_robot_and_grows_to_hold_the_goal_within_its_bounds():
    """A robot starting 500 m from the map origin (a GPS datum far off) gets a grid around
    itself, not 500 m of empty cells; a goal 70 m away that it has not seen is on the map
    (the planner plans to it through unknown space), one beyond ``grid.max_size_m`` is not
    (the planner says goal_off_map)."""
    from optctl.core.messages import Goal, PoseGoal

    node, bus, maps, _ = _node(max_size_m=120.0)
    bus.publish("pose_goal", PoseGoal(0.0, 1, (Goal(570.0, 300.0),)))
    bus.publish("pose_actual", PoseEstimate(0.0, 500.0, 300.0, 0.0))
    node.step(0.0)
    grid = maps[-1]
    width_m, height_m = grid.width * grid.resolution_m, grid.height * grid.resolution_m
    assert grid.origin_x <= 500.0 - 6.0 and grid.origin_y <= 300.0 - 6.0  # around the robot
    assert grid.origin_x >= 500.0 - 12.0 and width_m < 100.0  # and not from (0, 0)
    assert grid.origin_x + width_m >= 570.0 + 5.0  # the goal, with room around it
    assert height_m < 20.0  # grown only where the goal lies
    cells = grid.width * grid.height
    bus.publish("pose_goal", PoseGoal(1.0, 2, (Goal(800.0, 300.0),)))  # 300 m out: no
    node.step(1.0)
    assert node.grid.shape[0] * node.grid.shape[1] == cells
    assert node.grid.origin_x + node.grid.shape[1] * grid.resolution_m < 800.0


def _ring_shares(mapper, seed: int = 5) -> tuple[float, float]:
    """40 noisy 360-degree scans (1 cm range noise) inside the square room |x|, |y| <= 4,
    whose walls lie on cell edges: the share of the floor's outermost cells the mapper
    marks occupied, and of the walls' innermost."""
    rng = np.random.default_rng(seed)
    res = mapper.grid.resolution_m
    for k in range(40):
        pose = (rng.uniform(-2, 2), rng.uniform(-2, 2), rng.uniform(-3, 3))
        scan = box_scan(*pose, beams=360, fov=2 * math.pi - 2 * math.pi / 360)
        noisy = np.asarray(scan.ranges) + rng.normal(0.0, 0.01, 360)
        mapper.integrate(dataclasses.replace(scan, ranges=noisy, stamp=0.1 * k), pose)
    grid = mapper.grid
    rows, cols = grid.shape
    xs = grid.origin_x + (np.arange(cols) + 0.5) * res
    ys = grid.origin_y + (np.arange(rows) + 0.5) * res
    ring = np.maximum(np.abs(xs)[None, :], np.abs(ys)[:, None])
    occupied = grid.occupied()
    front = (ring > 4.0 - res) & (ring < 4.0)  # the floor's outermost cells
    wall = (ring > 4.0) & (ring < 4.0 + res)  # the walls' innermost
    wall &= (np.abs(xs)[None, :] < 3.9) | (np.abs(ys)[:, None] < 3.9)  # not corners
    return occupied[front].mean(), occupied[wall].mean()


ROOM = LidarMapperParams(grid=GridParams(initial_size_m=12.0))


def test_returns_just_short_of_a_prior_wall_mark_the_wall_not_the_floor_before_it():
    """Walls on cell edges seen with 1 cm range noise, every return marked where it lies:
    alone, the mapper marks the cells in front of them as often as the walls (the room
    shrinks a cell each side, a door narrows by two); with the prior map's walls, those
    returns are the walls."""
    from perception.static_map import WallMask
    from robot_io.formats.map_server import MapImage

    res = 0.05
    n = int(12.0 / res)  # a 12 m map about the room |x|, |y| <= 4
    centres = -6.0 + (np.arange(n) + 0.5) * res
    inside = (np.abs(centres) < 4.0)
    cells = np.where(inside[:, None] & inside[None, :], 0, 100).astype(np.int8)
    prior = WallMask.of(MapImage(cells, res, -6.0, -6.0))
    as_they_lie = dataclasses.replace(ROOM, return_depth_m=0.0)
    alone_front, _ = _ring_shares(LidarMapper(as_they_lie, ROBOT))
    snapped_front, snapped_wall = _ring_shares(LidarMapper(as_they_lie, ROBOT, prior=prior))
    assert alone_front > 0.9  # what the prior map's walls are for
    assert snapped_front < 0.05
    assert snapped_wall > 0.95


def test_walls_are_drawn_where_they_are_not_a_cell_in_front():
    """Without a prior map: returns pushed 2 cm into the surface their neighbours show,
    and face-on rays clearing up to it, leave the floor's outermost cells free (a stray
    return there is cleared by the next beams) and mark the walls."""
    front, wall = _ring_shares(LidarMapper(ROOM, ROBOT))
    assert front < 0.05
    assert wall > 0.95


def test_returns_go_into_a_post_and_its_silhouette_stays_put():
    """A 0.15 m post: every return that moves goes into the post, none sideways past its
    edge (where a grazing beam's return pushed along the beam would grow it into the gap
    beside it), the two at its silhouette (a neighbour sees past it) stay put, and only
    rays that meet it face-on lose their hit margin."""
    from perception.lidar_mapper import into_surfaces

    cx, cy, radius = 0.013, 0.027, 0.15
    a = np.linspace(-0.3, 0.3, 121)  # from (1.5, 0) towards the post
    c, s = np.cos(math.pi + a), np.sin(math.pi + a)
    px, py = 1.5 - cx, -cy
    b = c * px + s * py
    disc = b * b - (px * px + py * py - radius ** 2)
    hit = disc >= 0
    r = np.where(hit, -b - np.sqrt(np.maximum(disc, 0.0)), 3.0)
    ex, ey = 1.5 + r * c, r * s
    x, y, margins = into_surfaces(ex, ey, 1.5, 0.0, hit, 0.02, 2)
    moved = np.hypot(x - ex, y - ey) > 1e-12
    inside = np.hypot(x - cx, y - cy)
    assert moved.sum() >= hit.sum() - 2
    np.testing.assert_allclose(inside[moved], radius - 0.02, atol=2e-3)
    edges = np.flatnonzero(hit)[[0, -1]]
    assert not moved[edges].any() and (margins[edges] == 2).all()
    incidence = np.arccos(np.clip(np.abs(
        ((ex - cx) * c + (ey - cy) * s) / radius), 0.0, 1.0))  # beam to the post's normal
    face_on = moved & (incidence <= math.radians(29.0))
    assert (margins[face_on] == 0).all()
    assert (margins[moved & (incidence >= math.radians(31.0))] == 2).all()
