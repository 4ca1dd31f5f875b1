"""The Hokuyo URG-04LX log format of BreezySLAM / CoreSLAM (``../shared/data/urg04lx``).

The recordings come from the Mines ParisTech robot used in the CoreSLAM paper (Steux and El
Hamzaoui, ICARCV 2010) and are shipped with BreezySLAM (LGPL-3.0). One line per scan,
whitespace-separated; as BreezySLAM's ``examples/mines.py`` reads it:

* token 0: timestamp in microseconds;
* tokens 2 and 3: left and right wheel encoder counts, 2000 counts per wheel turn, on wheels
  of radius 77 mm with a half axle of 165 mm;
* tokens 24 .. n-2: the 682 ranges of the URG-04LX in millimetres (the last token is not a
  beam; BreezySLAM drops it too). Values below 20 mm are the sensor's error codes: 0 means
  nothing was detected in range, 1..19 are faults (low intensity, multipath, ...).

Tokens 1 and 4..23 are not documented by the format's source and are not used. The 682
beams are the URG-04LX's steps 44..725 of 1024 per turn, step 384 straight ahead, counted
counter-clockwise (as the encoders' yaw, ``(right - left) / axle``, turns the same way). The
laser sits 145 mm ahead of the axle (BreezySLAM's ``MinesLaser`` offset).
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from optctl.core.errors import FormatError
from optctl.core.messages import LaserScan, RawOdometry

BEAMS = 682
FIRST_RANGE_TOKEN = 24
MIN_TOKENS = FIRST_RANGE_TOKEN + BEAMS + 1
STEPS_PER_TURN = 1024
FIRST_STEP = 44
FRONT_STEP = 384
ANGLE_INCREMENT_RAD = 2 * math.pi / STEPS_PER_TURN
ANGLE_MIN_RAD = (FIRST_STEP - FRONT_STEP) * ANGLE_INCREMENT_RAD
RANGE_MIN_M = 0.02
RANGE_MAX_M = 5.6
WHEEL_RADIUS_M = 0.077
HALF_AXLE_M = 0.165
COUNTS_PER_TURN = 2000
LASER_OFFSET_M = 0.145
METRES_PER_COUNT = 2 * math.pi * WHEEL_RADIUS_M / COUNTS_PER_TURN
_INT32_MAX = np.iinfo(np.int32).max
_INT64_MAX = np.iinfo(np.int64).max


@dataclass(frozen=True)
class UrgLog:
    """A whole log as arrays: one row per accepted line, times in the log's own seconds."""

    stamps_s: np.ndarray          # (n,)
    left_counts: np.ndarray       # (n,) int64
    right_counts: np.ndarray      # (n,) int64
    ranges_mm: np.ndarray         # (n, 682) int32
    skipped_lines: tuple[int, ...]  # 1-based numbers of malformed lines (counted, skipped)
    file: str = ""

    def __len__(self) -> int:
        return len(self.stamps_s)


def read_urg(path: str | Path) -> UrgLog:
    """Read a log; malformed lines (a truncated last line, say) are skipped and listed."""
    try:
        text = Path(path).read_bytes().decode("ascii", errors="replace")
    except FileNotFoundError:
        raise FormatError("file not found", str(path)) from None
    except OSError as problem:
        raise FormatError(f"cannot read: {problem.strerror}", str(path)) from None
    return parse_urg(text, str(path))


def parse_urg(text: str, file: str = "") -> UrgLog:
    stamps, left, right, ranges, skipped = [], [], [], [], []
    for number, line in enumerate(text.splitlines(), start=1):
        tokens = line.split()
        if not tokens:
            continue
        try:
            if len(tokens) < MIN_TOKENS:
                raise ValueError(f"{len(tokens)} fields, expected at least {MIN_TOKENS}")
            row = np.array(tokens[FIRST_RANGE_TOKEN:FIRST_RANGE_TOKEN + BEAMS], dtype=np.int64)
            stamp = int(tokens[0]) * 1e-6
            counts = int(tokens[2]), int(tokens[3])
        except (ValueError, OverflowError):  # not integers, or past int64 / float range
            skipped.append(number)
            continue
        if (row < 0).any() or (row > _INT32_MAX).any() or (stamps and stamp <= stamps[-1]) \
                or max(abs(counts[0]), abs(counts[1])) > _INT64_MAX:
            skipped.append(number)  # negative or absurd range, time going backwards
            continue
        stamps.append(stamp)
        left.append(counts[0])
        right.append(counts[1])
        ranges.append(row)
    if not stamps:
        raise FormatError("no URG-04LX scan lines (expected timestamp, encoders and "
                          f"{BEAMS} ranges per line)", file or None)
    return UrgLog(np.array(stamps), np.array(left, dtype=np.int64),
                  np.array(right, dtype=np.int64),
                  np.array(ranges, dtype=np.int32), tuple(skipped), file)


def ranges_to_metres(ranges_mm: np.ndarray) -> np.ndarray:
    """REP-117 ranges: 0 (nothing in range) -> +inf, error codes 1..19 -> NaN."""
    metres = np.asarray(ranges_mm, dtype=np.float64) * 1e-3
    metres[ranges_mm == 0] = np.inf
    metres[(ranges_mm > 0) & (ranges_mm < 20)] = np.nan
    return metres


def scan_message(ranges_mm: np.ndarray, stamp: float) -> LaserScan:
    return LaserScan(stamp=stamp, angle_min=ANGLE_MIN_RAD, angle_increment=ANGLE_INCREMENT_RAD,
                     ranges=ranges_to_metres(ranges_mm), range_min=RANGE_MIN_M,
                     range_max=RANGE_MAX_M, frame_id="laser")


def wheel_distances(log: UrgLog) -> tuple[np.ndarray, np.ndarray]:
    """Cumulative left/right wheel travel (m) since the first record."""
    return ((log.left_counts - log.left_counts[0]) * METRES_PER_COUNT,
            (log.right_counts - log.right_counts[0]) * METRES_PER_COUNT)


def odometry_messages(log: UrgLog, t0: float = 0.0) -> list[RawOdometry]:
    """Raw odometry per record, stamped ``t0 + (t - t_first)``; no gyro on this robot (NaN).

    Wheel speeds are the backward differences of the wheel travel (zero at the first record).
    """
    left, right = wheel_distances(log)
    t = log.stamps_s - log.stamps_s[0]
    dt = np.diff(t, prepend=np.nan)
    with np.errstate(invalid="ignore"):
        v_left = np.nan_to_num(np.diff(left, prepend=np.nan) / dt)
        v_right = np.nan_to_num(np.diff(right, prepend=np.nan) / dt)
    return [RawOdometry(stamp=t0 + float(t[i]), left_distance_m=float(left[i]),
                        right_distance_m=float(right[i]), left_speed_mps=float(v_left[i]),
                        right_speed_mps=float(v_right[i]), gyro_z=math.nan)
            for i in range(len(log))]


def encoder_poses(log: UrgLog, half_axle_m: float = HALF_AXLE_M) -> np.ndarray:
    """Robot poses (x, y, psi) per record from the encoders alone (midpoint integration)."""
    left, right = wheel_distances(log)
    d_left, d_right = np.diff(left), np.diff(right)
    d_centre = 0.5 * (d_left + d_right)
    d_psi = (d_right - d_left) / (2 * half_axle_m)
    psi = np.concatenate(([0.0], np.cumsum(d_psi)))
    mid = psi[:-1] + 0.5 * d_psi
    x = np.concatenate(([0.0], np.cumsum(d_centre * np.cos(mid))))
    y = np.concatenate(([0.0], np.cumsum(d_centre * np.sin(mid))))
    return np.column_stack((x, y, psi))


def scans_with_poses(log: UrgLog) -> Iterator[tuple[LaserScan, tuple[float, float, float]]]:
    """(scan, laser pose in the odometry frame) per record, poses from the encoders.

    The pose is the laser's, 145 mm ahead of the axle, so a mapper needs no mount offset.
    """
    poses = encoder_poses(log)
    t0 = log.stamps_s[0]
    for i in range(len(log)):
        x, y, psi = poses[i]
        pose = (float(x + LASER_OFFSET_M * math.cos(psi)),
                float(y + LASER_OFFSET_M * math.sin(psi)), float(psi))
        yield scan_message(log.ranges_mm[i], float(log.stamps_s[i] - t0)), pose
