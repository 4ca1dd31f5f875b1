"""The simulated world: static geometry, timed obstacles, a start pose and goals.

A :class:`World` comes from a MovingAI ``.map`` (``World.from_movingai``), an occupancy
image (``World.from_image``: dark = occupied), or a YAML scene (``World.from_scene``, format
in :mod:`robot_io.sim.scene`); :func:`load_world` picks by file suffix and also knows the
shipped worlds by name (``igvc`` is the default, plus ``corridor``, ``room``, ``clutter``).

Frames: x east, y north (the ``map`` frame). A grid is stored with row 0 at the bottom
(row = +y, as :class:`~optctl.messages.CSpaceGrid`), so MovingAI cell (col, row) — row 0 at
the top of the file — has its centre at ((col + 0.5)·r, (H − row − 0.5)·r). Images follow
the same rule (top of the image = largest y).

The simulated devices (LIDAR, sonar, collision check) query it with exact geometry
(:mod:`robot_io.sim.raycast`); ``occupancy`` gives planners and tests the true map.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

from optctl.core.errors import FormatError, UserError
from optctl.core.messages import CSpaceGrid, Goal
from robot_io.formats.map_server import is_map_yaml, read_map_yaml
from robot_io.formats.movingai import read_map
from robot_io.sim import raycast as rc
from robot_io.sim.scene import (
    Box,
    Circle,
    GroundLine,
    MovingObstacle,
    Pose2D,
    Scene,
    Wall,
    parse_scene,
    read_scene,
)

WORLDS_DIR = Path(__file__).resolve().parent / "worlds"
DEFAULT_WORLD = "igvc"

_NO_GRID = np.zeros((0, 0), dtype=np.uint8)
_NO_QUADS = np.zeros((0, 4, 2))
_NO_CIRCLES = np.zeros((0, 3))


def rectangle(cx: float, cy: float, length: float, width: float, yaw: float) -> np.ndarray:
    """Corners (4, 2), counter-clockwise, of a rectangle centred at (cx, cy)."""
    c, s = math.cos(yaw), math.sin(yaw)
    hl, hw = length / 2, width / 2
    local = np.array([(hl, -hw), (hl, hw), (-hl, hw), (-hl, -hw)])
    return local @ np.array([[c, s], [-s, c]]) + (cx, cy)


def wall_quad(wall: Wall) -> np.ndarray:
    (x0, y0), (x1, y1) = wall.start, wall.end
    length = math.hypot(x1 - x0, y1 - y0)
    yaw = math.atan2(y1 - y0, x1 - x0)
    return rectangle((x0 + x1) / 2, (y0 + y1) / 2, length, wall.thickness_m, yaw)


def footprint_polygon(footprint, x: float, y: float, psi: float) -> np.ndarray:
    """A ``base_link`` polygon (N, 2) placed at pose (x, y, psi) in the world."""
    local = np.asarray(footprint, dtype=np.float64)
    c, s = math.cos(psi), math.sin(psi)
    return local @ np.array([[c, s], [-s, c]]) + (x, y)


def _quad_edges(quads: np.ndarray) -> np.ndarray:
    """Segments (4Q, 4) as (ax, ay, bx, by) of every quad's edges."""
    if not len(quads):
        return np.zeros((0, 4))
    a = quads.reshape(-1, 2)
    b = np.roll(quads, -1, axis=1).reshape(-1, 2)
    return np.ascontiguousarray(np.hstack([a, b]))


class World:
    """Static geometry plus timed obstacles; every query takes the time ``t`` in seconds.

    ``grid`` is a bool array, row 0 at the bottom (+y up), of ``grid_resolution_m`` cells
    with its corner at ``grid_origin``. Walls and boxes are stored as quads (4 corners),
    circles as (x, y, r). Outside the grid and the shapes the world is free.
    """

    def __init__(self, *, name: str = "world", grid: np.ndarray | None = None,
                 grid_resolution_m: float = 1.0, grid_origin: tuple[float, float] = (0.0, 0.0),
                 walls: Sequence[Wall] = (), boxes: Sequence[Box] = (),
                 circles: Sequence[Circle] = (), lines: Sequence[GroundLine] = (),
                 dynamic: Sequence[MovingObstacle] = (), start: Pose2D | None = None,
                 goals: Sequence[Goal] = (),
                 bounds: tuple[float, float, float, float] | None = None):
        if not (grid_resolution_m > 0 and math.isfinite(grid_resolution_m)):
            raise UserError(f"grid resolution must be a finite number > 0 m, got "
                            f"{grid_resolution_m}")
        self.name = name
        self.grid = (np.ascontiguousarray(grid, dtype=np.uint8) if grid is not None
                     else _NO_GRID)
        self.grid.setflags(write=False)
        self.grid_resolution_m = float(grid_resolution_m)
        self.grid_origin = (float(grid_origin[0]), float(grid_origin[1]))
        self.walls = tuple(walls)
        self.boxes = tuple(boxes)
        self.circles = tuple(circles)
        self.lines = tuple(lines)
        self.dynamic = tuple(dynamic)
        self.start = start
        self.goals = tuple(goals)
        quads = [wall_quad(w) for w in self.walls]
        quads += [rectangle(b.x, b.y, b.size[0], b.size[1], b.yaw) for b in self.boxes]
        self._quads = np.ascontiguousarray(np.array(quads).reshape(-1, 4, 2))
        self._segments = _quad_edges(self._quads)
        self._circles = np.ascontiguousarray(
            np.array([(c.x, c.y, c.radius_m) for c in self.circles]).reshape(-1, 3))
        self.bounds = bounds if bounds is not None else self._fit_bounds()
        self._raster_cache: dict[float, np.ndarray] = {}
        #: the ray-casting kernel; ``raycast.raycast_numpy`` is a drop-in (slower) peer
        self.raycast_kernel = rc.raycast_kernel

    # -- construction ---------------------------------------------------------------------
    @classmethod
    def from_movingai(cls, path: str | Path, resolution_m: float, **kwargs) -> World:
        """A grid world from a MovingAI ``.map`` (row 0 of the file is the top, max y)."""
        blocked = read_map(path)
        kwargs.setdefault("name", Path(path).stem)
        return cls(grid=blocked[::-1], grid_resolution_m=resolution_m, **kwargs)

    @classmethod
    def from_image(cls, path: str | Path, resolution_m: float, occupied_below: int = 128,
                   **kwargs) -> World:
        """A grid world from a PNG/PGM: pixels darker than ``occupied_below`` are occupied."""
        image = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        if image is None:
            if not Path(path).is_file():
                raise FormatError("file not found", str(path))
            raise FormatError("not an image OpenCV can read", str(path))
        kwargs.setdefault("name", Path(path).stem)
        return cls(grid=(image < occupied_below)[::-1], grid_resolution_m=resolution_m,
                   **kwargs)

    @classmethod
    def from_map_server(cls, path: str | Path, unknown_solid: bool = True, **kwargs) -> World:
        """A grid world from a ROS map_server YAML map: its occupied cells are solid, and so
        by default are its unknown ones (space nobody has seen; ``unknown_solid=False``
        makes them free)."""
        m = read_map_yaml(path)
        solid = (m.cells == 100) | ((m.cells < 0) if unknown_solid else False)
        kwargs.setdefault("name", Path(path).stem)
        return cls(grid=solid, grid_resolution_m=m.resolution_m,
                   grid_origin=(m.origin_x, m.origin_y), **kwargs)

    @classmethod
    def from_scene(cls, scene: Scene, base_dir: str | Path = ".") -> World:
        """A world from a validated scene; a grid file is relative to ``base_dir``."""
        kwargs = dict(name=scene.name, walls=scene.walls, boxes=scene.boxes,
                      circles=scene.circles, lines=scene.lines, dynamic=scene.dynamic,
                      start=scene.start, goals=scene.goals, bounds=scene.bounds)
        if scene.grid is None:
            return cls(**kwargs)
        file = Path(base_dir) / scene.grid.file
        grid_world = _grid_world(file, scene.grid.resolution_m)
        return cls(grid=grid_world.grid, grid_resolution_m=scene.grid.resolution_m,
                   grid_origin=scene.grid.origin, **kwargs)

    # -- queries --------------------------------------------------------------------------
    @property
    def has_grid(self) -> bool:
        return self.grid.size > 0

    def cell_to_world(self, col, row) -> tuple[np.ndarray, np.ndarray]:
        """Centre of a grid-file cell (col, row), row 0 = the file's top row (MovingAI)."""
        r = self.grid_resolution_m
        h = self.grid.shape[0]
        return (self.grid_origin[0] + (np.asarray(col) + 0.5) * r,
                self.grid_origin[1] + (h - np.asarray(row) - 0.5) * r)

    def world_to_cell(self, x, y) -> tuple[np.ndarray, np.ndarray]:
        """Grid-file cell (col, row from the top) of world points; may be off the grid."""
        r = self.grid_resolution_m
        col = np.floor((np.asarray(x) - self.grid_origin[0]) / r).astype(np.int64)
        row_up = np.floor((np.asarray(y) - self.grid_origin[1]) / r).astype(np.int64)
        return col, self.grid.shape[0] - 1 - row_up

    def dynamic_at(self, t: float) -> list[tuple[MovingObstacle, float, float]]:
        """The moving obstacles present at time ``t``, with their centres then."""
        return [(m, *m.position(t)) for m in self.dynamic if m.present(t)]

    def barrels_at(self, t: float = 0.0) -> list[Circle]:
        """Every circle present at ``t`` (static and moving), for cameras and tests."""
        moving = [Circle(x=x, y=y, radius_m=m.radius_m, height_m=m.height_m, color=m.color)
                  for m, x, y in self.dynamic_at(t) if m.shape == "circle"]
        return list(self.circles) + moving

    def shapes_at(self, t: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """All solid shapes present at ``t``: quads (Q, 4, 2) and circles (K, 3)."""
        if not self.dynamic:
            return self._quads, self._circles
        quads, circles = [self._quads], [self._circles]
        for m, x, y in self.dynamic_at(t):
            if m.shape == "circle":
                circles.append(np.array([[x, y, m.radius_m]]))
            else:
                quads.append(rectangle(x, y, m.size[0], m.size[1], m.yaw)[None])
        return (np.ascontiguousarray(np.concatenate(quads)),
                np.ascontiguousarray(np.concatenate(circles)))

    def raycast(self, x: float, y: float, angles, max_range: float,
                t: float = 0.0) -> np.ndarray:
        """Range (m) to the first solid hit along each world angle from (x, y); inf if none
        within ``max_range``; 0 from inside an obstacle. Ground lines are not solid."""
        angles = np.ascontiguousarray(angles, dtype=np.float64)
        if self.dynamic:
            quads, circles = self.shapes_at(t)
            segments = _quad_edges(quads)
        else:
            segments, circles = self._segments, self._circles
        return self.raycast_kernel(float(x), float(y), angles, float(max_range), self.grid,
                                 self.grid_origin[0], self.grid_origin[1],
                                 self.grid_resolution_m, segments, circles)

    def collides(self, polygon, t: float = 0.0) -> bool:
        """True if the world polygon (N, 2) touches any solid shape or occupied cell."""
        polygon = np.ascontiguousarray(polygon, dtype=np.float64)
        quads, circles = self.shapes_at(t)
        return bool(rc.collides_kernel(polygon, quads, circles, self.grid,
                                       self.grid_origin[0], self.grid_origin[1],
                                       self.grid_resolution_m))

    def collides_pose(self, footprint, x: float, y: float, psi: float,
                      t: float = 0.0) -> bool:
        """``collides`` for a ``base_link`` footprint placed at (x, y, psi)."""
        return self.collides(footprint_polygon(footprint, x, y, psi), t)

    def free_fraction(self, footprint, x: float, y: float, psi: float, speed: float,
                      spin: float, dt: float, t: float = 0.0, iterations: int = 12) -> float:
        """How much of a constant-(speed, spin) step of ``dt`` s along the exact arc a
        ``base_link`` footprint can travel before it first touches the world: 1.0 if the
        step's end pose is free, else the last free fraction found by bisection."""
        quads, circles = self.shapes_at(t)
        return float(rc.free_fraction_kernel(
            np.ascontiguousarray(footprint, dtype=np.float64), float(x), float(y),
            float(psi), float(speed), float(spin), float(dt), quads, circles, self.grid,
            self.grid_origin[0], self.grid_origin[1], self.grid_resolution_m, iterations))

    def occupancy(self, resolution_m: float, t: float = 0.0,
                  stamp: float | None = None) -> CSpaceGrid:
        """The true occupancy over ``bounds``: 100 where a cell's interior meets a solid
        shape or an occupied grid cell, else 0 (no inflation, nothing unknown)."""
        if not resolution_m > 0:
            raise UserError(f"resolution must be > 0 m, got {resolution_m}")
        xmin, ymin, xmax, ymax = self.bounds
        w = max(1, math.ceil((xmax - xmin) / resolution_m - 1e-9))
        h = max(1, math.ceil((ymax - ymin) / resolution_m - 1e-9))
        static = self._raster_cache.get(resolution_m)
        if static is None:
            static = np.zeros((h, w), dtype=np.int8)
            rc.rasterize_kernel(static, xmin, ymin, resolution_m, self._quads, self._circles,
                                self.grid, self.grid_origin[0], self.grid_origin[1],
                                self.grid_resolution_m)
            self._raster_cache[resolution_m] = static
        cells = static
        present = self.dynamic_at(t)
        if present:
            cells = static.copy()
            quads, circles = self.shapes_at(t)
            rc.rasterize_kernel(cells, xmin, ymin, resolution_m, quads[len(self._quads):],
                                circles[len(self._circles):], _NO_GRID, 0.0, 0.0, 1.0)
        return CSpaceGrid(stamp=t if stamp is None else stamp, resolution_m=resolution_m,
                          origin_x=xmin, origin_y=ymin, cells=cells, source="truth")

    # -- helpers --------------------------------------------------------------------------
    def _fit_bounds(self) -> tuple[float, float, float, float]:
        """The grid's extent joined with a 1 m margin around every shape, pose and line."""
        boxes = []
        if self.has_grid:
            h, w = self.grid.shape
            ox, oy = self.grid_origin
            boxes.append((ox, oy, ox + w * self.grid_resolution_m,
                          oy + h * self.grid_resolution_m))
        points = list(self._quads.reshape(-1, 2))
        for c in self.circles:
            points += [(c.x - c.radius_m, c.y - c.radius_m), (c.x + c.radius_m, c.y + c.radius_m)]
        for line in self.lines:
            points += list(line.points)
        for m in self.dynamic:
            end = m.move_end_s if m.move_end_s is not None else m.disappear_s
            points += [m.position(0.0)] + ([m.position(end)] if end is not None else [])
        if self.start is not None:
            points.append((self.start.x, self.start.y))
        points += [(g.x, g.y) for g in self.goals]
        if points:
            pts = np.asarray(points, dtype=np.float64)
            lo, hi = pts.min(axis=0) - 1.0, pts.max(axis=0) + 1.0
            boxes.append((lo[0], lo[1], hi[0], hi[1]))
        if not boxes:
            return (-10.0, -10.0, 10.0, 10.0)
        b = np.asarray(boxes)
        return (float(b[:, 0].min()), float(b[:, 1].min()), float(b[:, 2].max()),
                float(b[:, 3].max()))

    def __repr__(self) -> str:
        grid = f"grid {self.grid.shape[1]}x{self.grid.shape[0]}@{self.grid_resolution_m:g} m, " \
            if self.has_grid else ""
        return (f"<World {self.name!r}: {grid}{len(self.walls)} walls, {len(self.boxes)} boxes, "
                f"{len(self.circles)} circles, {len(self.dynamic)} moving, "
                f"bounds {tuple(round(b, 2) for b in self.bounds)}>")


def _grid_world(path: Path, resolution_m: float | None) -> World:
    if resolution_m is None:
        raise UserError(f"{path}: a grid world needs a resolution in metres (--resolution)")
    if path.suffix.lower() == ".map":
        return World.from_movingai(path, resolution_m)
    return World.from_image(path, resolution_m)


def builtin_worlds() -> list[str]:
    """Names of the shipped YAML worlds (``robot_io/sim/worlds/*.yaml``)."""
    return sorted(p.stem for p in WORLDS_DIR.glob("*.yaml"))


def load_world(source: str | Path | None = None, resolution_m: float | None = None,
               map_unknown_solid: bool = True) -> World:
    """A world from a file (``.yaml``/``.yml`` scene or ROS map_server map, ``.map``,
    ``.png``/``.pgm``/image)
    or a shipped world's name; None gives the default IGVC-like course. ``resolution_m``
    (``--resolution``) is for a ``.map`` or an image only: a scene sets its own;
    ``map_unknown_solid``: a map_server map's unknown cells are solid (else free)."""
    if resolution_m is not None and not (resolution_m > 0 and math.isfinite(resolution_m)):
        raise UserError(f"--resolution must be a finite number of metres per cell > 0, "
                        f"got {resolution_m}")
    if source is None:
        source = DEFAULT_WORLD
    path = Path(source)
    if not path.exists() and str(source) in builtin_worlds():
        path = WORLDS_DIR / f"{source}.yaml"
    if path.is_dir():
        raise UserError(f"{source}: is a folder, not a world file (a .yaml scene, a MovingAI "
                        ".map, a PNG/PGM image or a shipped world's name)")
    if path.suffix.lower() in (".yaml", ".yml"):
        if resolution_m is not None:
            raise UserError(f"--resolution {resolution_m:g} is for a .map or image world; "
                            f"the {source} YAML sets its own (drop --resolution)")
        if is_map_yaml(path):
            return World.from_map_server(path, unknown_solid=map_unknown_solid)
        return World.from_scene(read_scene(path), base_dir=path.parent)
    if not path.exists():
        known = ", ".join(builtin_worlds())
        raise UserError(f"{source}: no such world file (shipped worlds: {known})")
    return _grid_world(path, resolution_m)


def world_from_text(text: str, file: str | None = None, base_dir: str | Path = ".") -> World:
    """A world from YAML scene text (tests, generated scenes)."""
    return World.from_scene(parse_scene(text, file), base_dir=base_dir)


def default_world() -> World:
    return load_world(DEFAULT_WORLD)
