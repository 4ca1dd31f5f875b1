"""The simulated world: grid mappings, scene files, exact ray casting, collisions, raster."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from scipy import ndimage

from optctl.core.config import ConfigError
from optctl.core.robot import RobotProfile
from robot_io.formats.movingai import read_map
from robot_io.sim.raycast import raycast_numpy
from robot_io.sim.world import World, builtin_worlds, load_world, world_from_text

SMALL_MAP = """type octile
height 3
width 4
map
...@
....
@...
"""


def test_movingai_cell_maps_to_documented_world_point(tmp_path):
    path = tmp_path / "small.map"
    path.write_text(SMALL_MAP)
    r = 0.5
    world = World.from_movingai(path, r)
    assert world.bounds == (0.0, 0.0, 2.0, 1.5)
    # (col, row) -> ((col + 0.5) r, (H - row - 0.5) r), row 0 = the file's top line
    x, y = world.cell_to_world(3, 0)
    assert (x, y) == pytest.approx(((3 + 0.5) * r, (3 - 0 - 0.5) * r))
    assert world.world_to_cell(x, y) == (3, 0)
    grid = world.occupancy(r)
    assert grid.cost_at(*world.cell_to_world(3, 0)) == 100  # '@' at the top right
    assert grid.cost_at(*world.cell_to_world(0, 2)) == 100  # '@' at the bottom left
    assert grid.cost_at(*world.cell_to_world(0, 0)) == 0
    assert int((grid.cells == 100).sum()) == 2
    # a ray east along the top row from the centre of cell (0, 0) stops at cell (3, 0)
    cx, cy = world.cell_to_world(0, 0)
    assert world.raycast(cx, cy, [0.0], 10.0)[0] == pytest.approx(3 * r - 0.5 * r)


def test_real_movingai_map_matches_file(shared_data):
    path = shared_data / "movingai" / "maps" / "den312d.map"
    blocked = read_map(path)
    world = World.from_movingai(path, 0.1)
    grid = world.occupancy(0.1)
    rows, cols = np.nonzero(np.ones_like(blocked))
    cost = grid.cost_at(*world.cell_to_world(cols, rows))
    assert np.array_equal(cost == 100, blocked[rows, cols])


def test_image_world_dark_is_occupied_top_is_max_y(tmp_path):
    image = np.full((10, 20), 255, np.uint8)
    image[0, 3] = 0  # top row, column 3
    path = tmp_path / "map.pgm"
    cv2.imwrite(str(path), image)
    world = World.from_image(path, 0.2)
    grid = world.occupancy(0.2)
    assert int((grid.cells == 100).sum()) == 1
    assert grid.cost_at(3.5 * 0.2, (10 - 0.5) * 0.2) == 100


def test_raycast_exact_against_walls_circles_and_boxes():
    world = world_from_text("""
walls: [{start: [5.0, -5.0], end: [5.0, 5.0], thickness_m: 0.2}]
circles: [{x: 0.0, y: 3.0, radius_m: 0.5}]
boxes: [{x: -4.0, y: 0.0, size: [1.0, 2.0], yaw: 0.0}]
""")
    ranges = world.raycast(0.0, 0.0, [0.0, math.pi / 2, math.pi, -math.pi / 2], 80.0)
    assert ranges[0] == pytest.approx(4.9, abs=1e-12)  # wall face at x = 4.9
    assert ranges[1] == pytest.approx(2.5, abs=1e-12)  # circle surface
    assert ranges[2] == pytest.approx(3.5, abs=1e-12)  # box face at x = -3.5
    assert math.isinf(ranges[3])  # nothing to the south
    # slanted beam onto the wall: 4.9 / cos(a)
    a = 0.4
    assert world.raycast(0.0, 0.0, [a], 80.0)[0] == pytest.approx(4.9 / math.cos(a))
    assert math.isinf(world.raycast(0.0, 0.0, [0.0], 4.0)[0])  # beyond max range


def test_numba_raycast_matches_numpy_reference(shared_data):
    world = World.from_movingai(shared_data / "movingai" / "maps" / "den312d.map", 0.1)
    igvc = load_world("igvc")
    rng = np.random.default_rng(3)
    for w in (world, igvc):
        xmin, ymin, xmax, ymax = w.bounds
        for _ in range(50):
            x, y = rng.uniform(xmin, xmax), rng.uniform(ymin, ymax)
            angles = rng.uniform(-np.pi, np.pi, 64)
            fast = w.raycast(x, y, angles, 80.0)
            ref = raycast_numpy(x, y, angles, 80.0, w.grid, *w.grid_origin,
                                w.grid_resolution_m, w._segments, w._circles)
            assert np.array_equal(np.isinf(fast), np.isinf(ref))
            finite = np.isfinite(fast)
            assert np.abs(fast[finite] - ref[finite]).max(initial=0.0) < 1e-9


def test_collides_touching_counts_and_ground_lines_do_not():
    world = world_from_text("""
walls: [{start: [2.0, -1.0], end: [2.0, 1.0], thickness_m: 0.0}]
circles: [{x: 0.0, y: 5.0, radius_m: 1.0}]
lines: [{points: [[-3.0, -3.0], [3.0, -3.0]], width_m: 0.1}]
""")
    square = np.array([(-0.5, -0.5), (0.5, -0.5), (0.5, 0.5), (-0.5, 0.5)])
    assert not world.collides(square + (1.4, 0.0))
    assert world.collides(square + (1.5, 0.0))  # edge exactly on the wall
    assert world.collides(square + (0.0, 3.5))  # edge exactly on the circle
    assert not world.collides(square + (0.0, 3.49))
    assert world.collides(square * 0.1 + (0.0, 5.0))  # inside the circle
    assert not world.collides(square + (0.0, -3.0))  # paint is not solid
    assert math.isinf(world.raycast(0.0, 0.0, [-math.pi / 2], 80.0)[0])


def test_dynamic_obstacles_appear_move_and_vanish():
    world = world_from_text("""
dynamic:
  - {shape: circle, x: 5.0, y: 0.0, radius_m: 0.5, velocity: [-1.0, 0.0],
     move_start_s: 2.0, move_end_s: 4.0, appear_s: 1.0, disappear_s: 10.0}
""")
    def ahead(t):
        return world.raycast(0.0, 0.0, [0.0], 80.0, t)[0]

    assert math.isinf(ahead(0.5))  # not yet there
    assert ahead(1.5) == pytest.approx(4.5)
    assert ahead(3.0) == pytest.approx(3.5)  # moving at 1 m/s toward the sensor
    assert ahead(8.0) == pytest.approx(2.5)  # stopped at move_end_s
    assert math.isinf(ahead(10.0))  # gone
    assert world.occupancy(0.1, t=8.0).cost_at(3.0, 0.0) == 100
    assert world.occupancy(0.1, t=0.0).cost_at(3.0, 0.0) == 0
    assert [round(b.x, 6) for b in world.barrels_at(3.0)] == [4.0]


@pytest.mark.parametrize("text, key, line", [
    ("circles:\n  - {x: 1, y: 2}\n  - {x: 1, y: 2, colour: red}\n", "circles[1].colour", 3),
    ("circles:\n  - {x: 1, y: 2, color: purple}\n", "circles[0].color", 2),
    ("walls:\n  - {start: [0, 0], end: [1, 1], thickness_m: -0.1}\n",
     "walls[0].thickness_m", 2),
    ("start: {x: one, y: 2}\n", "start.x", 1),
    ("\n\ndynamic:\n  - {x: 1, y: 1, appear_s: 5, disappear_s: 2}\n", "dynamic[0]", 4),
])
def test_scene_errors_name_key_file_and_line(text, key, line):
    with pytest.raises(ConfigError) as caught:
        world_from_text(text, file="bad.yaml")
    error = caught.value
    assert (error.key, error.file, error.line) == (key, "bad.yaml", line)
    assert key in str(error) and "bad.yaml" in str(error)


def test_shipped_worlds_goals_reachable_with_wide_gaps():
    assert {"igvc", "corridor", "room", "clutter"} <= set(builtin_worlds())
    profile = RobotProfile()
    half_width = 0.3
    for name in builtin_worlds():
        world = load_world(name)
        res = 0.05
        grid = world.occupancy(res)
        clearance = ndimage.distance_transform_edt(grid.cells != 100) * res
        labels, _ = ndimage.label(clearance > half_width + res)
        poses = [world.start, *world.goals]
        cols, rows = grid.world_to_cell([p.x for p in poses], [p.y for p in poses])
        assert len(set(labels[rows, cols])) == 1 and labels[rows[0], cols[0]] > 0, name
        assert not world.collides_pose(profile.footprint, world.start.x, world.start.y,
                                       world.start.psi), name
    igvc = load_world("igvc")
    assert 10 <= len(igvc.circles) <= 15 and len(igvc.lines) == 2 and len(igvc.walls) >= 1
    assert 3 <= len(igvc.goals) <= 4
    centres = np.array([(c.x, c.y) for c in igvc.circles])
    gaps = np.linalg.norm(centres[:, None] - centres[None], axis=2) - 0.6
    assert gaps[~np.eye(len(centres), dtype=bool)].min() >= 1.2
    assert {c.color for c in igvc.circles} == {"orange", "white"}


def test_load_world_errors_are_user_errors(tmp_path):
    from optctl.core.errors import UserError

    path = tmp_path / "small.map"
    path.write_text(SMALL_MAP)
    with pytest.raises(UserError, match="resolution"):
        load_world(path)
    with pytest.raises(UserError, match="no such world"):
        load_world(tmp_path / "missing.map", 0.1)
    assert load_world(path, 0.25).grid.shape == (3, 4)
