"""CARMEN / GMapping text logs: ``FLASER``, ``ROBOTLASER1``, ``LASER_READING`` and ``ODOM``.

One record per line, whitespace separated, plain or gzipped (detected by the magic bytes):

- ``FLASER n r1..rn x y theta odom_x odom_y odom_theta timestamp host logger_timestamp``
  (old front-laser format: 180° field of view starting at -90°, beam spacing 180°/n, which
  gives 1° for 180 beams and 0.5° for 360; ``x y theta`` is the laser's pose);
- ``ROBOTLASER1 type start_angle fov resolution max_range accuracy remission_mode n r1..rn
  m rem1..remm laser_x laser_y laser_theta robot_x robot_y robot_theta tv rv fwd side turn
  timestamp host logger_timestamp``;
- ``LASER_READING n r1..rn x y theta timestamp`` (GMapping's ``.gfs`` output; the pose is
  the scan's odometry pose);
- ``ODOM x y theta tv rv accel timestamp host logger_timestamp`` or GMapping's short
  ``ODOM x y theta timestamp``.

Other record types (``PARAM``, ``NEFF``, ``SM_UPDATE``, comments, ...) are skipped silently.
A known record that is truncated or does not parse is counted in ``CarmenLog.skipped``, its
line number and reason kept in ``CarmenLog.problems``, and skipped; with ``strict=True`` it
raises :class:`~optctl.errors.FormatError` naming the file and the line instead.
"""

from __future__ import annotations

import gzip
import math
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from optctl.core.errors import FormatError
from optctl.core.messages import LaserScan

#: values at or above this are the SICK's "no return" code in the logs we know (81.83, 81.91)
DEFAULT_RANGE_MAX_M = 80.0
#: problems kept with their line numbers (all are counted)
PROBLEMS_KEPT = 50


@dataclass(frozen=True, slots=True)
class CarmenScan:
    """One laser record; ``x, y, theta`` is the laser's world pose as logged."""

    line: int
    kind: str
    stamp: float
    angle_min: float
    angle_increment: float
    ranges: np.ndarray
    x: float
    y: float
    theta: float
    odom_x: float
    odom_y: float
    odom_theta: float
    range_max: float = DEFAULT_RANGE_MAX_M

    def to_message(self, stamp: float | None = None, range_min: float = 0.0,
                   range_max: float | None = None) -> LaserScan:
        """The scan as a ``LaserScan`` (``stamp`` overrides the log's own)."""
        return LaserScan(self.stamp if stamp is None else stamp, self.angle_min,
                         self.angle_increment, self.ranges, range_min,
                         self.range_max if range_max is None else range_max)


@dataclass(frozen=True, slots=True)
class CarmenOdom:
    """One ``ODOM`` record: the odometry pose (m, rad) and, when logged, tv/rv."""

    line: int
    stamp: float
    x: float
    y: float
    theta: float
    tv: float = math.nan
    rv: float = math.nan


class _Malformed(Exception):
    pass


def _floats(parts: list[str], start: int, count: int) -> list[float]:
    if len(parts) < start + count:
        raise _Malformed(f"truncated: expected at least {start + count} fields, "
                         f"got {len(parts)}")
    try:
        values = [float(p) for p in parts[start:start + count]]
    except ValueError as problem:
        raise _Malformed(f"not a number ({problem})") from None
    return values


def _count(parts: list[str], index: int) -> int:
    if len(parts) <= index:
        raise _Malformed("truncated: beam count missing")
    try:
        n = int(parts[index])
    except ValueError:
        raise _Malformed(f"beam count {parts[index]!r} is not an integer") from None
    if not 0 < n <= 100_000:
        raise _Malformed(f"beam count {n} out of range")
    return n


def _finite(values: list[float], what: str) -> None:
    if not all(math.isfinite(v) for v in values):
        raise _Malformed(f"{what} not finite")


def _flaser(parts: list[str], line: int) -> CarmenScan:
    n = _count(parts, 1)
    ranges = _floats(parts, 2, n)
    pose = _floats(parts, 2 + n, 7)
    _finite(pose, "pose or timestamp")
    increment = math.pi / n
    return CarmenScan(line, "FLASER", pose[6], -math.pi / 2, increment,
                      np.asarray(ranges, dtype=np.float32), *pose[:6])


def _robotlaser1(parts: list[str], line: int) -> CarmenScan:
    head = _floats(parts, 2, 6)  # start_angle fov resolution max_range accuracy mode
    n = _count(parts, 8)
    ranges = _floats(parts, 9, n)
    m = _count(parts, 9 + n) if len(parts) > 9 + n and parts[9 + n] != "0" else 0
    tail = _floats(parts, 10 + n + m, 12)
    _finite(head[:4] + tail, "header, pose or timestamp")
    start, _fov, resolution, max_range = head[:4]
    return CarmenScan(line, "ROBOTLASER1", tail[11], start, resolution,
                      np.asarray(ranges, dtype=np.float32), tail[0], tail[1], tail[2],
                      tail[3], tail[4], tail[5], range_max=max_range)


def _laser_reading(parts: list[str], line: int) -> CarmenScan:
    n = _count(parts, 1)
    ranges = _floats(parts, 2, n)
    pose = _floats(parts, 2 + n, 4)
    _finite(pose, "pose or timestamp")
    return CarmenScan(line, "LASER_READING", pose[3], -math.pi / 2, math.pi / n,
                      np.asarray(ranges, dtype=np.float32), pose[0], pose[1], pose[2],
                      pose[0], pose[1], pose[2])


def _odom(parts: list[str], line: int) -> CarmenOdom:
    if len(parts) == 5:  # GMapping: ODOM x y theta timestamp
        v = _floats(parts, 1, 4)
        _finite(v, "pose or timestamp")
        return CarmenOdom(line, v[3], v[0], v[1], v[2])
    v = _floats(parts, 1, 7)
    _finite(v[:3] + v[6:], "pose or timestamp")
    return CarmenOdom(line, v[6], v[0], v[1], v[2], v[3], v[4])


_PARSERS = {"FLASER": _flaser, "ROBOTLASER1": _robotlaser1, "LASER_READING": _laser_reading,
            "ODOM": _odom}


class CarmenLog:
    """Iterate over the records of one log; a new pass re-reads the file.

    ``kinds`` limits the records returned (default: all four); ``skipped`` counts the
    records dropped by reason and ``problems`` holds ``(line, reason)`` of the first ones.

    >>> log = CarmenLog("intel-corrected.log.gz")
    >>> for scan in log.scans(): ...
    """

    def __init__(self, path: str | Path, kinds: tuple[str, ...] | None = None,
                 strict: bool = False):
        self.path = Path(path)
        self.kinds = tuple(_PARSERS) if kinds is None else kinds
        unknown = set(self.kinds) - set(_PARSERS)
        if unknown:
            raise ValueError(f"unknown CARMEN record kinds {sorted(unknown)}")
        self.strict = strict
        self.skipped: dict[str, int] = {}
        self.problems: list[tuple[int, str]] = []
        self.lines = 0

    def _open(self):
        try:
            with self.path.open("rb") as probe:
                gzipped = probe.read(2) == b"\x1f\x8b"
        except FileNotFoundError:
            raise FormatError("file not found", str(self.path)) from None
        except OSError as problem:
            raise FormatError(f"cannot read: {problem.strerror}", str(self.path)) from None
        if gzipped:
            return gzip.open(self.path, "rt", encoding="ascii", errors="replace")
        return self.path.open("rt", encoding="ascii", errors="replace")

    def _skip(self, line: int, reason: str, key: str) -> None:
        if self.strict:
            raise FormatError(reason, str(self.path), line)
        self.skipped[key] = self.skipped.get(key, 0) + 1
        if len(self.problems) < PROBLEMS_KEPT:
            self.problems.append((line, reason))

    def __iter__(self) -> Iterator[CarmenScan | CarmenOdom]:
        self.skipped = {}
        self.problems = []
        self.lines = 0
        wanted = self.kinds
        try:
            with self._open() as stream:
                for number, text in enumerate(stream, start=1):
                    self.lines = number
                    parts = text.split()
                    if not parts or parts[0] not in wanted:
                        continue
                    try:
                        yield _PARSERS[parts[0]](parts, number)
                    except _Malformed as problem:
                        key = "truncated" if str(problem).startswith("truncated") \
                            else "malformed"
                        self._skip(number, f"{parts[0]}: {problem}", key)
        except (EOFError, gzip.BadGzipFile, OSError) as problem:  # cut-off gzip stream
            self._skip(self.lines + 1, f"file ends early ({problem})", "truncated_file")

    def scans(self) -> Iterator[CarmenScan]:
        """Laser records only, in file order."""
        for record in self:
            if isinstance(record, CarmenScan):
                yield record

    def odometry(self) -> Iterator[CarmenOdom]:
        for record in self:
            if isinstance(record, CarmenOdom):
                yield record

    def report(self) -> str:
        """One line on what was skipped, with the first line numbers."""
        if not self.skipped:
            return ""
        counts = ", ".join(f"{n} {k}" for k, n in sorted(self.skipped.items()))
        first = "; ".join(f"line {line}: {why}" for line, why in self.problems[:3])
        return f"{self.path.name}: skipped {counts} ({first})"


def read_scans(path: str | Path, strict: bool = False) -> Iterator[CarmenScan]:
    """The laser scans of a log (``FLASER``, ``ROBOTLASER1``, ``LASER_READING``)."""
    return CarmenLog(path, kinds=("FLASER", "ROBOTLASER1", "LASER_READING"),
                     strict=strict).scans()
