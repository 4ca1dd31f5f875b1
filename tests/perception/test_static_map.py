"""The prior map (static layer): a map_server map as C-space, fused so that no live sensor
erases its walls, and a building run that goes straight to the door it shows."""

from __future__ import annotations

import json

import numpy as np
import pytest

from optctl.app.cli import main
from optctl.app.registry import Config
from optctl.core.messages import CSpaceGrid
from optctl.core.node import Node
from perception.cspace_input import CSpaceInput
from perception.static_map import static_cspace
from robot_io.formats.map_server import read_map_yaml, write_map_yaml

CONFIG = Config()
GRID = CONFIG.lidar_mapper.grid


def two_rooms(path, resolution_m: float = 0.05):
    """A 20 x 10 m floor split at y = 5 by a wall with a 2 m door at x = 17..19,
    outer walls round it; a strip of unknown along the west edge (x < 0.5)."""
    cols, rows = int(20 / resolution_m), int(10 / resolution_m)
    cells = np.zeros((rows, cols), dtype=np.int8)
    edge = int(0.2 / resolution_m)
    cells[:edge, :] = cells[-edge:, :] = cells[:, -edge:] = 100
    cells[:, :int(0.5 / resolution_m)] = -1
    wall = slice(int(4.9 / resolution_m), int(5.1 / resolution_m))
    cells[wall, :int(17.0 / resolution_m)] = 100
    cells[wall, int(19.0 / resolution_m):] = 100
    write_map_yaml(path, cells, resolution_m, 0.0, 0.0)
    return path


def cell(grid: CSpaceGrid, x: float, y: float) -> int:
    return int(grid.cells[int((y - grid.origin_y) / grid.resolution_m),
                          int((x - grid.origin_x) / grid.resolution_m)])


def test_a_map_becomes_the_mappers_cspace_with_its_unknown_an_obstacle(tmp_path):
    grid = static_cspace(read_map_yaml(two_rooms(tmp_path / "rooms.yaml")), GRID, CONFIG.robot)
    assert grid.resolution_m == GRID.resolution_m and grid.source == "static"
    assert cell(grid, 10.0, 5.0) == CSpaceGrid.LETHAL  # the wall
    inscribed = CONFIG.robot.inscribed_radius_m
    assert cell(grid, 10.0, 5.1 + inscribed / 2) == CSpaceGrid.LETHAL  # inflated
    assert 0 < cell(grid, 10.0, 5.1 + inscribed + 0.1) < CSpaceGrid.UNSEEN  # the fall-off
    assert cell(grid, 10.0, 2.5) == 0  # free, far from walls
    assert cell(grid, 18.0, 5.0) == 0  # the door
    assert cell(grid, 0.2, 2.5) == CSpaceGrid.LETHAL  # unknown: nobody was there
    kept = static_cspace(read_map_yaml(tmp_path / "rooms.yaml"), GRID, CONFIG.robot,
                         unknown_is_obstacle=False)
    assert cell(kept, 0.1, 2.5) == -1
    # a coarser map is read at the mappers' resolution, its walls where they were
    coarse = static_cspace(read_map_yaml(two_rooms(tmp_path / "coarse.yaml", 0.1)), GRID,
                           CONFIG.robot)
    assert coarse.cells.shape == grid.cells.shape
    assert cell(coarse, 10.0, 5.0) == CSpaceGrid.LETHAL and cell(coarse, 18.0, 5.0) == 0


def test_a_live_map_adds_obstacles_but_does_not_erase_a_wall_of_the_prior(tmp_path):
    prior = static_cspace(read_map_yaml(two_rooms(tmp_path / "rooms.yaml")), GRID,
                          CONFIG.robot)
    live = np.zeros((160, 160), dtype=np.int8)  # the LIDAR sees 8 x 8 m free ...
    live[100:110, 20:30] = CSpaceGrid.LETHAL  # ... but for a box the map does not have
    reader = Node("reader")
    maps = CSpaceInput(reader, ("cspace/static", "cspace/lidar"), tiles=False)
    from optctl.core.bus import Bus

    bus = Bus()
    reader.bind(bus)
    bus.publish("cspace/static", prior)
    bus.publish("cspace/lidar", CSpaceGrid(1.0, 0.05, 6.0, 1.0, live, source="lidar"))
    maps.update()
    fused = maps.grid()
    assert fused.cells.shape == prior.cells.shape  # the prior map's extent
    assert cell(fused, 10.0, 5.0) == CSpaceGrid.LETHAL  # seen free, still a wall
    assert cell(fused, 7.25, 6.25) == CSpaceGrid.LETHAL  # the box
    assert cell(fused, 10.0, 2.5) == 0


def run(args, capsys) -> dict:
    code = main(["run", *args, "--json", "--quiet"])
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    summary["exit"] = code
    return summary


def test_with_the_map_the_robot_goes_straight_to_the_door(tmp_path, capsys):
    """From the south room to the north one: exploring, the robot first heads for the wall
    and replans along it as it sees more (9 plans); with the map it plans through the door
    from the start (2 plans). It arrives only a little sooner (42.4 s against 44.6 s
    explored): the map's way cuts close past the door's jamb, where the guard and the
    profiler slow it down. The test asks that it gets through with fewer plans, not how
    soon."""
    rooms = str(two_rooms(tmp_path / "rooms.yaml"))
    trip = ["--world", rooms, "--start", "3,2.5,0", "--goal", "3,7.5", "--duration", "200"]
    explored = run(trip, capsys)
    known = run([*trip, "--map", rooms], capsys)
    print({k: (explored[k], known[k]) for k in ("sim_time_s", "plans",
                                                "optimal_time_ratio")})
    assert explored["exit"] == known["exit"] == 0
    assert known["collisions"] == explored["collisions"] == 0
    assert known["plans"] < explored["plans"]
    assert known["max_estimate_error_m"] < 0.1


def test_a_map_that_is_not_there_is_one_line_and_status_2(tmp_path, capsys):
    assert main(["run", "--map", str(tmp_path / "none.yaml"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "none.yaml" in err[0] and "not found" in err[0]


@pytest.mark.parametrize("text, words", [("image: x.pgm\n", "missing key"),
                                         ("- 1\n", "mapping")])
def test_a_malformed_map_is_named(tmp_path, capsys, text, words):
    bad = tmp_path / "bad.yaml"
    bad.write_text(text)
    assert main(["run", "--map", str(bad), "--quiet"]) == 2
    assert words in capsys.readouterr().err


def test_the_nodes_share_one_reading_of_the_map_and_the_lidar_mapper_gets_its_walls(
        tmp_path, monkeypatch):
    import dataclasses

    from optctl.app import registry

    rooms = two_rooms(tmp_path / "rooms.yaml")
    config = dataclasses.replace(CONFIG, static_map=dataclasses.replace(
        CONFIG.static_map, file=str(rooms)))
    reads = []
    monkeypatch.setattr(registry, "read_map_yaml",
                        lambda path: reads.append(path) or read_map_yaml(path))
    registry._read_map.cache_clear()
    for name in ("static_map", "pose_estimator", "lidar_mapper"):
        node = registry.build_node(name, config, registry.RunContext(start=(3.0, 2.5, 0.0)))
    assert len(reads) == 1
    walls = node.mapper.prior
    assert walls.walls.shape == read_map_yaml(rooms).cells.shape
    x, y = walls.snap(np.array([10.0, 10.0, 18.0]), np.array([4.86, 4.5, 4.86]), 0.05)
    assert (x[0], y[0]) == pytest.approx((10.025, 4.925))  # 4 cm short of the wall (y 4.9)
    assert (x[1], y[1]) == (10.0, 4.5) and (x[2], y[2]) == (18.0, 4.86)  # away, the door
    registry._read_map.cache_clear()
    no_map = registry.build_node("lidar_mapper", CONFIG)
    assert no_map.mapper.prior is None
