"""The one C-space input: full maps and tiles, validated, patched and fused the same way for
every consumer; the collision guard sees a tile-only obstacle before the next full map."""

import math

import numpy as np

from optctl.control.collision_guard import CollisionGuard, CollisionGuardParams
from optctl.core.bus import Bus
from optctl.core.messages import CSpaceGrid, CSpaceTile, PoseEstimate, VelocityCommand
from optctl.core.node import Node
from optctl.core.robot import RobotProfile
from perception.cspace_input import CSPACE_TOPICS, CSpaceInput

RES = 0.05
PROFILE = RobotProfile()


class Reader(Node):
    """A bare node with the input, as a consumer holds it."""

    def __init__(self, tiles: bool = True):
        super().__init__("reader", rate_hz=10.0)
        self.cspace = CSpaceInput(self, tiles=tiles)

    def step(self, now):
        pass


def free_grid(stamp=0.0, shape=(40, 64), value=0, origin=(0.0, 0.0), source="lidar"):
    return CSpaceGrid(stamp, RES, origin[0], origin[1], np.full(shape, value, np.int8),
                      source=source)


def tile(stamp, col, row, value, shape=(8, 8)):
    return CSpaceTile(stamp, col, row, np.full(shape, value, np.int8))


def test_full_maps_and_tiles_patch_the_one_fused_grid():
    bus = Bus()
    reader = Reader().bind(bus)
    bus.publish("cspace/lidar", free_grid(0.0))
    sonar = np.zeros((40, 64), np.int8)
    sonar[0:4, 0:4] = 40
    bus.publish("cspace/sonar", CSpaceGrid(0.0, RES, 0.0, 0.0, sonar))
    first = reader.cspace.grid()
    assert first.cells[0, 0] == 40 and first.cells[20, 30] == 0  # the maximum of both
    assert reader.cspace.grid() is first  # nothing new: the same object (caches stay)
    bus.publish("cspace/lidar/updates", tile(0.05, 24, 16, 100))
    bus.publish("cspace/lidar/updates", tile(0.10, 0, 0, 70, shape=(2, 2)))
    patched = reader.cspace.grid()
    assert patched is not first and reader.cspace.tiles_applied == 2
    assert np.all(patched.cells[16:24, 24:32] == 100)
    assert patched.cells[0, 0] == 70 and patched.cells[3, 3] == 40  # max with the sonar
    assert patched.cells[15, 24] == 0 and patched.cells[16, 32] == 0  # only the tile
    assert reader.cspace.source("cspace/lidar").stamp == 0.10
    # a new full map replaces the patched one (tiles sent before it are superseded)
    bus.publish("cspace/lidar", free_grid(0.5))
    bus.publish("cspace/lidar/updates", tile(0.45, 24, 16, 100))
    fresh = reader.cspace.grid()
    assert fresh.cells[20, 30] == 0 and reader.cspace.superseded == 1
    assert not reader.cspace.rejected


def test_bad_maps_and_tiles_are_refused_and_counted():
    bus = Bus()
    reader = Reader().bind(bus)
    cspace = reader.cspace
    bus.publish("cspace/lidar/updates", tile(0.0, 0, 0, 100))  # no map of this source yet
    assert cspace.grid() is None
    assert cspace.rejected["cspace/lidar/updates"] == 1
    bus.publish("cspace/lidar", free_grid(1.0))
    assert cspace.grid() is not None
    bus.publish("cspace/lidar", free_grid(0.5, value=100))  # older than the one held
    bus.publish("cspace/sonar", free_grid(1.0, origin=(math.nan, 0.0)))  # NaN origin
    bus.publish("cspace/vision", CSpaceGrid(1.0, RES, 0.0, 0.0, np.zeros((0, 0), np.int8)))
    grid = cspace.grid()
    assert np.all(grid.cells == 0)
    assert (cspace.rejected["cspace/lidar"], cspace.rejected["cspace/sonar"],
            cspace.rejected["cspace/vision"]) == (1, 1, 1)
    bus.publish("cspace/lidar/updates", tile(1.1, 60, 0, 100))  # sticks out of the map
    bus.publish("cspace/lidar/updates", tile(1.1, 0, 38, 100))
    bus.publish("cspace/lidar/updates", tile(math.nan, 0, 0, 100))
    bus.publish("cspace/lidar/updates", CSpaceTile(1.1, -1, 0, np.full((1, 1), 100)))
    assert cspace.grid() is grid and np.all(grid.cells == 0)
    assert cspace.rejected["cspace/lidar/updates"] == 5 and cspace.tiles_applied == 0


def test_a_reader_of_full_maps_only_ignores_the_tiles():
    bus = Bus()
    reader = Reader(tiles=False).bind(bus)
    assert set(reader.inputs) == set(CSPACE_TOPICS)
    bus.publish("cspace/lidar", free_grid(0.0))
    assert reader.cspace.update() and not reader.cspace.update()
    bus.publish("cspace/lidar/updates", tile(0.05, 0, 0, 100))
    assert not reader.cspace.update() and reader.cspace.grid().cells[0, 0] == 0


def test_tiles_reach_a_tile_reader_at_once_and_the_guard_with_the_next_full_map():
    """A box appears 0.3 m ahead of a robot at 1 m/s (it needs about 0.75 m to stop): the
    mapper sends it as tiles (20 Hz) long before its next full map (2 Hz). A reader of
    tiles (the speed profiler's) sees it at once; the guard, on full maps, stops the robot
    on the next full map."""
    bus = Bus()
    guard = CollisionGuard(CollisionGuardParams(), PROFILE).bind(bus)
    reader = Reader(tiles=True).bind(bus)
    out = []
    bus.on("cmd_vel", out.append)
    bus.publish("cspace/lidar", free_grid(0.0, shape=(80, 160)))  # 8 x 4 m, all free
    bus.publish("pose_actual", PoseEstimate(0.0, 2.0, 2.0, 0.0, speed=1.0))
    bus.publish("cmd_vel/steering", VelocityCommand(0.0, 1.0, 0.0))
    guard.step(0.0)
    assert (out[-1].speed, guard.stops) == (1.0, 0)
    # lethal cells from the front of the padded body on (x = 2.8 .. 4.0 m), tiles only: the
    # obstacle behind them (the inflation undone) starts 0.275 m further, at x = 3.075 m
    for col in (56, 64, 72):
        for row in (32, 40):
            bus.publish("cspace/lidar/updates", tile(0.05, col, row, 100))
    grid = reader.cspace.grid()
    assert grid.stamp == 0.05 and grid.cells[40, 60] == 100
    assert guard.cspace.grid().cells[40, 60] == 0
    bus.publish("cmd_vel/steering", VelocityCommand(0.05, 1.0, 0.0))
    guard.step(0.05)
    assert (out[-1].speed, guard.stops) == (1.0, 0)
    bus.publish("cspace/lidar", CSpaceGrid(0.5, RES, 0.0, 0.0, grid.cells.copy(),
                                           source="lidar"))
    bus.publish("cmd_vel/steering", VelocityCommand(0.5, 1.0, 0.0))
    guard.step(0.5)
    assert (out[-1].speed, out[-1].spin, guard.stops) == (0.0, 0.0, 1)
