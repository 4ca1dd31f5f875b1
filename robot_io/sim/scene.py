"""The YAML scene format of simulated worlds, validated like the configuration file.

A scene is walls, boxes, circles (barrels), white ground lines, obstacles that appear,
vanish or move at given times, an optional occupancy grid underneath (a MovingAI ``.map``
or an image), a start pose and a goal sequence. The schema is these dataclasses, checked by
:func:`optctl.config.load_text`, so an unknown key, a wrong type or an out-of-range value
raises :class:`~optctl.config.ConfigError` naming the key, the file and the line. Example::

    name: demo
    walls:   [{start: [0, 0], end: [10, 0], thickness_m: 0.2}]
    boxes:   [{x: 4, y: 3, size: [1.0, 0.5], yaw: 0.3}]
    circles: [{x: 6, y: 2, radius_m: 0.3, color: orange}]
    lines:   [{points: [[0, 1], [10, 1]], width_m: 0.08}]
    dynamic: [{shape: circle, x: 8, y: 5, velocity: [0, -0.5], move_start_s: 5,
               move_end_s: 10, appear_s: 2}]
    start:   {x: 1, y: 2, psi: 0}
    goals:   [{x: 9, y: 2}, {x: 9, y: 8, psi: 1.57}]
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from optctl.core.config import ConfigError, load_text, param
from optctl.core.messages import Goal

COORD = 1e6  # |coordinate| bound, metres
COLORS = ("orange", "white", "gray")


@dataclass(frozen=True)
class Pose2D:
    """A planar pose in the world (``map``) frame: metres, yaw CCW from +x (east)."""

    x: float = param(lo=-COORD, hi=COORD)
    y: float = param(lo=-COORD, hi=COORD)
    psi: float = param(0.0, lo=-4 * math.pi, hi=4 * math.pi)


@dataclass(frozen=True)
class Wall:
    """A straight wall: the segment ``start``-``end``, ``thickness_m`` across (centred)."""

    start: tuple[float, float] = param(lo=-COORD, hi=COORD)
    end: tuple[float, float] = param(lo=-COORD, hi=COORD)
    thickness_m: float = param(0.1, lo=0.0, hi=100.0)
    height_m: float = param(1.0, lo=0.0, hi=100.0)


@dataclass(frozen=True)
class Box:
    """A rectangle centred at (x, y); ``size`` is (length along ``yaw``, width)."""

    x: float = param(lo=-COORD, hi=COORD)
    y: float = param(lo=-COORD, hi=COORD)
    size: tuple[float, float] = param((1.0, 1.0), lo=0.0, hi=1000.0)
    yaw: float = param(0.0, lo=-4 * math.pi, hi=4 * math.pi)
    height_m: float = param(1.0, lo=0.0, hi=100.0)
    color: str = param("gray", choices=COLORS)


@dataclass(frozen=True)
class Circle:
    """A barrel (a vertical cylinder); ``color`` is what the camera sees."""

    x: float = param(lo=-COORD, hi=COORD)
    y: float = param(lo=-COORD, hi=COORD)
    radius_m: float = param(0.3, lo=0.0, hi=100.0, open_lo=True)
    height_m: float = param(1.0, lo=0.0, hi=100.0)
    color: str = param("orange", choices=COLORS)


@dataclass(frozen=True)
class GroundLine:
    """Paint on the ground (a polyline ``width_m`` wide): seen by cameras, not by LIDAR."""

    points: tuple[tuple[float, float], ...] = param(lo=-COORD, hi=COORD)
    width_m: float = param(0.08, lo=0.0, hi=10.0, open_lo=True)
    color: str = param("white", choices=COLORS)

    def __post_init__(self):
        if len(self.points) < 2:
            raise ValueError("a ground line needs at least 2 points")


@dataclass(frozen=True)
class MovingObstacle:
    """A circle or box present for ``appear_s <= t < disappear_s``.

    It sits at (x, y) until ``move_start_s``, then moves at ``velocity`` (m/s) until
    ``move_end_s`` (None: for ever) and stays where it stopped.
    """

    x: float = param(lo=-COORD, hi=COORD)
    y: float = param(lo=-COORD, hi=COORD)
    shape: str = param("circle", choices=("circle", "box"))
    radius_m: float = param(0.3, lo=0.0, hi=100.0, open_lo=True)
    size: tuple[float, float] = param((0.5, 0.5), lo=0.0, hi=1000.0)
    yaw: float = param(0.0, lo=-4 * math.pi, hi=4 * math.pi)
    height_m: float = param(1.0, lo=0.0, hi=100.0)
    color: str = param("orange", choices=COLORS)
    appear_s: float = param(0.0, lo=0.0, hi=1e7)
    disappear_s: float | None = param(None, lo=0.0, hi=1e7)
    velocity: tuple[float, float] = param((0.0, 0.0), lo=-100.0, hi=100.0)
    move_start_s: float = param(0.0, lo=0.0, hi=1e7)
    move_end_s: float | None = param(None, lo=0.0, hi=1e7)

    def __post_init__(self):
        if self.disappear_s is not None and self.disappear_s <= self.appear_s:
            raise ValueError("disappear_s must be after appear_s")
        if self.move_end_s is not None and self.move_end_s < self.move_start_s:
            raise ValueError("move_end_s must not be before move_start_s")

    def present(self, t: float) -> bool:
        return self.appear_s <= t and (self.disappear_s is None or t < self.disappear_s)

    def position(self, t: float) -> tuple[float, float]:
        """Centre at time ``t`` (whether or not it is present then)."""
        end = math.inf if self.move_end_s is None else self.move_end_s
        moved = min(max(t, self.move_start_s), end) - self.move_start_s
        return self.x + self.velocity[0] * moved, self.y + self.velocity[1] * moved


@dataclass(frozen=True)
class GridSpec:
    """An occupancy grid under the scene: a MovingAI ``.map`` or an image (PNG/PGM)."""

    file: str = param()
    resolution_m: float = param(lo=0.0, hi=100.0, open_lo=True)
    origin: tuple[float, float] = param((0.0, 0.0), lo=-COORD, hi=COORD)


@dataclass(frozen=True)
class Scene:
    """A whole YAML scene; ``bounds`` is (xmin, ymin, xmax, ymax), default: fitted."""

    name: str = param("scene")
    bounds: tuple[float, float, float, float] | None = param(None, lo=-COORD, hi=COORD)
    grid: GridSpec | None = param(None)
    walls: tuple[Wall, ...] = param(())
    boxes: tuple[Box, ...] = param(())
    circles: tuple[Circle, ...] = param(())
    lines: tuple[GroundLine, ...] = param(())
    dynamic: tuple[MovingObstacle, ...] = param(())
    start: Pose2D | None = param(None)
    goals: tuple[Goal, ...] = param(())

    def __post_init__(self):
        if self.bounds is not None:
            xmin, ymin, xmax, ymax = self.bounds
            if not (xmax > xmin and ymax > ymin):
                raise ValueError("bounds must be [xmin, ymin, xmax, ymax] with max > min")


def parse_scene(text: str, file: str | None = None) -> Scene:
    """A validated :class:`Scene` from YAML text (errors name key, file and line)."""
    return load_text(text, Scene, file)


def read_scene(path: str | Path) -> Scene:
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError("<file>", "world file not found", str(path)) from None
    except (OSError, UnicodeDecodeError) as problem:
        raise ConfigError("<file>", f"cannot read: {problem}", str(path)) from None
    return parse_scene(text, str(path))
