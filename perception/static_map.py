"""The prior map (Nav2's static layer): a map_server map as C-space on ``cspace/static``.

A building's map from ``optctl map`` (or map_server, slam_toolbox) gives the planner, the
speed profiler and the collision guard the walls the sensors have not reached yet. It is
inflated with the live mappers' own cost model (:func:`perception.mapper_base.cost_model`,
the LIDAR mapper's grid), so a wall costs the same wherever it was seen, and fused with the
live maps by the one C-space input as the cell-wise maximum: a live sensor adds obstacles
but never erases a wall of the map (a door the map shows shut stays shut: make a new map).
Occupied are the cells map_saver writes as occupied (p >= 0.65, ``occupied_from``) and, by default
(``unknown_is_obstacle``), the cells the map does not know: planning through them would
send the robot into the walls' insides and the space outside the building.

The fused grid is the first source's (:data:`perception.cspace_input.CSPACE_TOPICS` lists
this one first): with a prior map, planning covers the map's extent, not only what the
robot has seen. The grid is republished every ``republish_s`` for consumers that join late
(another process over Zenoh); unchanged cells cost its consumers one comparison.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import cv2
import numpy as np

from optctl.core.config import param
from optctl.core.messages import CSpaceGrid
from optctl.core.node import Node
from optctl.core.robot import RobotProfile
from perception.cspace_input import STATIC_TOPIC
from perception.grid import GridParams
from perception.inflation import inflate
from perception.mapper_base import cost_model


@dataclass(frozen=True)
class StaticMapParams:
    file: str = param("", doc="a map_server YAML map (optctl map --out, map_saver, "
                              "slam_toolbox): the prior map fused with the live ones "
                              "('' none; optctl run --map sets it)")
    occupied_from: int = param(65, lo=1, hi=100,
                               doc="a map cell this likely occupied (percent) or more is a "
                                   "wall: 65 is what map_saver writes as occupied")
    unknown_is_obstacle: bool = param(True, doc="a cell the map does not know is an "
                                                "obstacle (the map is the building: the "
                                                "robot that made it never got there); "
                                                "false: unknown, for the live maps to judge")
    republish_s: float = param(2.0, lo=0.1, hi=3600.0,
                               doc="the map goes out again this often (late joiners)")


def prior_walls(cells: np.ndarray, occupied_from: int = 65,
                unknown_is_obstacle: bool = True) -> np.ndarray:
    """The cells of a map as read (int8: 100 occupied, 0 free, -1 unknown) that are walls:
    at least ``occupied_from`` likely occupied, and the unknown ones if
    ``unknown_is_obstacle``."""
    return (cells >= occupied_from) | ((cells < 0) if unknown_is_obstacle else False)


class WallMask:
    """A prior map's walls in world coordinates (row 0 at the bottom), for the LIDAR mapper
    to put the returns it sees of them onto them (:meth:`snap`)."""

    def __init__(self, walls: np.ndarray, resolution_m: float, origin_x: float,
                 origin_y: float):
        self.walls = np.asarray(walls, dtype=bool)
        self.resolution_m = float(resolution_m)
        self.origin_x, self.origin_y = float(origin_x), float(origin_y)
        # every cell's nearest wall cell (row, col): one distance transform, then a look-up
        # per return
        free = np.where(self.walls, 0, 255).astype(np.uint8)
        if self.walls.any():
            _, labels = cv2.distanceTransformWithLabels(free, cv2.DIST_L2, 5,
                                                        labelType=cv2.DIST_LABEL_PIXEL)
            wall_rows, wall_cols = np.nonzero(self.walls)
            by_label = np.zeros((labels.max() + 1, 2), dtype=np.int32)  # 8 B a cell
            by_label[labels[wall_rows, wall_cols]] = np.column_stack((wall_rows, wall_cols))
            self.nearest = by_label[labels]
        else:
            self.nearest = None

    @classmethod
    def of(cls, prior, occupied_from: int = 65, unknown_is_obstacle: bool = True) -> WallMask:
        """The walls of a map as read (``MapImage``), as the static map takes them."""
        return cls(prior_walls(prior.cells, occupied_from, unknown_is_obstacle),
                   prior.resolution_m, prior.origin_x, prior.origin_y)

    def snap(self, x: np.ndarray, y: np.ndarray, reach_m: float) -> tuple[np.ndarray, np.ndarray]:
        """Return points within ``reach_m`` of a wall cell, outside it, moved to that cell's
        centre; the rest as they are.

        Range noise and the pose's error put a return from a wall's face in the free cell
        before it about as often as in the wall (a face on a cell edge: at a coin's odds;
        seen at a grazing angle, a cell off across the wall is far along the beam); marked
        there, the wall grows a cell and a door narrows by two.
        """
        x, y = np.array(x, dtype=np.float64), np.array(y, dtype=np.float64)
        if self.nearest is None or reach_m <= 0 or not len(x):
            return x, y
        res = self.resolution_m
        cols = np.floor((x - self.origin_x) / res).astype(np.int64)
        rows = np.floor((y - self.origin_y) / res).astype(np.int64)
        height, width = self.walls.shape
        on = (rows >= 0) & (rows < height) & (cols >= 0) & (cols < width)
        on[on] = ~self.walls[rows[on], cols[on]]
        wall = self.nearest[rows[on], cols[on]]
        wx = self.origin_x + (wall[:, 1] + 0.5) * res
        wy = self.origin_y + (wall[:, 0] + 0.5) * res
        gap = np.hypot(np.maximum(np.abs(x[on] - wx) - res / 2, 0.0),
                       np.maximum(np.abs(y[on] - wy) - res / 2, 0.0))
        close = gap <= reach_m
        index = np.nonzero(on)[0][close]
        x[index], y[index] = wx[close], wy[close]
        return x, y


def static_cspace(prior, grid: GridParams, robot: RobotProfile, occupied_from: int = 65,
                  unknown_is_obstacle: bool = True, stamp: float = 0.0) -> CSpaceGrid:
    """A map as read (``robot_io.formats.map_server.MapImage``: int8 cells, 100 occupied, 0
    free, -1 unknown, row 0 at the bottom) as C-space at ``grid``'s resolution (nearest
    cell if the map's differs), inflated as the mappers inflate."""
    cells = prior.cells
    scale = prior.resolution_m / grid.resolution_m
    if abs(scale - 1.0) > 1e-9:  # resample: each grid cell takes the map cell at its centre
        rows = int(round(cells.shape[0] * scale))
        cols = int(round(cells.shape[1] * scale))
        r = np.minimum(((np.arange(rows) + 0.5) / scale).astype(int), cells.shape[0] - 1)
        c = np.minimum(((np.arange(cols) + 0.5) / scale).astype(int), cells.shape[1] - 1)
        cells = cells[np.ix_(r, c)]
    occupied = prior_walls(cells, occupied_from, unknown_is_obstacle)
    known = (cells >= 0) | occupied
    cspace = inflate(occupied, known, cost_model(grid, robot))
    return CSpaceGrid(stamp, grid.resolution_m, prior.origin_x, prior.origin_y, cspace,
                      source="static")


class StaticMapNode(Node):
    """The prior map on ``cspace/static``; ``prior`` is the map as read (see
    :func:`static_cspace`; the app reads the file ``params.file`` names)."""

    def __init__(self, params: StaticMapParams, prior, grid: GridParams, robot: RobotProfile,
                 *, topic: str = STATIC_TOPIC, name: str = "static_map"):
        super().__init__(name, rate_hz=1.0 / params.republish_s)
        self.grid = static_cspace(prior, grid, robot, params.occupied_from,
                                  params.unknown_is_obstacle)
        self.map_out = self.advertise(topic, CSpaceGrid, latched=True)

    def step(self, now: float) -> None:
        self.map_out.publish(replace(self.grid, stamp=now))
