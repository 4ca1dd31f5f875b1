"""MovingAI grid benchmark files (Sturtevant 2012): ``.map`` grids and ``.scen`` queries.

A ``.map`` is ``type octile / height H / width W / map`` then H rows of W characters; '.',
'G' and 'S' are passable, everything else ('@', 'O', 'T', 'W') is blocked. Row 0 is the top
of the picture. A ``.scen`` line is ``bucket map width height start_x start_y goal_x goal_y
optimal_length`` with x the column and y the row; the length is the optimal 8-connected cost
(diagonal sqrt(2), no corner cutting).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from optctl.core.errors import FormatError

PASSABLE = frozenset(".GS")


@dataclass(frozen=True, slots=True)
class Scenario:
    bucket: int
    map_name: str
    width: int
    height: int
    start_col: int
    start_row: int
    goal_col: int
    goal_row: int
    optimal_length: float
    line: int


def _text(path: str | Path) -> str:
    try:
        return Path(path).read_bytes().decode("ascii")
    except FileNotFoundError:
        raise FormatError("file not found", str(path)) from None
    except UnicodeDecodeError as problem:
        raise FormatError(f"not an ASCII MovingAI file ({problem.reason})", str(path)) from None
    except OSError as problem:
        raise FormatError(f"cannot read: {problem.strerror}", str(path)) from None


def parse_map(text: str, file: str | None = None) -> np.ndarray:
    """Blocked-cell mask, shape (height, width), row 0 = the file's first map row (top)."""
    lines = text.splitlines()
    header: dict[str, str] = {}
    for number, line in enumerate(lines, start=1):
        parts = line.split()
        if parts == ["map"]:
            body_start = number
            break
        if len(parts) != 2:
            raise FormatError(f"expected a 'key value' header line, got {line!r}", file, number)
        header[parts[0]] = parts[1]
    else:
        raise FormatError("no 'map' line ends the header", file, None)
    try:
        height, width = int(header["height"]), int(header["width"])
    except KeyError as missing:
        raise FormatError(f"header has no {missing.args[0]!r}", file, None) from None
    except ValueError:
        raise FormatError("height and width must be integers", file, None) from None
    if height <= 0 or width <= 0:
        raise FormatError(f"map size must be positive, got {width}x{height}", file, None)
    rows = lines[body_start:body_start + height]
    if len(rows) < height:
        raise FormatError(f"map has {len(rows)} rows, header says {height}", file,
                          body_start + len(rows))
    rows = [row.rstrip("\r") for row in rows]
    for r, row in enumerate(rows):  # before allocating: the header may claim any size
        if len(row) != width:
            raise FormatError(f"row has {len(row)} cells, header says {width}", file,
                              body_start + r + 1)
    blocked = np.empty((height, width), dtype=bool)
    for r, row in enumerate(rows):
        blocked[r] = [c not in PASSABLE for c in row]
    return blocked


def read_map(path: str | Path) -> np.ndarray:
    return parse_map(_text(path), str(path))


def parse_scen(text: str, file: str | None = None) -> list[Scenario]:
    scenarios: list[Scenario] = []
    for number, line in enumerate(text.splitlines(), start=1):
        if not line.strip() or line.startswith("version"):
            continue
        parts = line.split("\t") if "\t" in line else line.split()
        if len(parts) != 9:
            raise FormatError(f"expected 9 fields, got {len(parts)}", file, number)
        try:
            ints = [int(p) for p in (parts[0], *parts[2:8])]
            length = float(parts[8])
        except ValueError:
            raise FormatError("fields 1 and 3-8 must be integers, 9 a number", file,
                              number) from None
        bucket, width, height, sx, sy, gx, gy = ints
        if not (math.isfinite(length) and length >= 0):
            raise FormatError(f"optimal length {parts[8]!r} is not a finite number >= 0",
                              file, number)
        if not (0 <= sx < width and 0 <= gx < width and 0 <= sy < height and 0 <= gy < height):
            raise FormatError("start or goal outside the map", file, number)
        scenarios.append(Scenario(bucket, Path(parts[1]).name, width, height, sx, sy, gx, gy,
                                  length, number))
    return scenarios


def read_scen(path: str | Path) -> list[Scenario]:
    return parse_scen(_text(path), str(path))


def spread(scenarios: list[Scenario], limit: int | None) -> list[Scenario]:
    """``limit`` lines taken evenly over the whole file, so every bucket is represented."""
    if limit is None or limit >= len(scenarios):
        return list(scenarios)
    picks = np.linspace(0, len(scenarios) - 1, limit).round().astype(int)
    return [scenarios[i] for i in picks]
