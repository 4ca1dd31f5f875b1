"""Message types of every topic in the node graph (DESIGN.md §1).

Messages are frozen dataclasses; array fields are copied to read-only numpy arrays on
construction, so a message passed by reference between nodes can never be changed by a
receiver. Stamps are seconds on the executor's clock (simulated or wall). Units are SI and
angles follow REP-103 (counter-clockwise from +x).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import IntEnum
from typing import Annotated

import numpy as np

# Wire widths, where a field is narrower on the wire than Python's int and float (the ROS 2
# field types ``robot_io.msgdefs`` generates ``optctl_msgs`` from; float is float64, int
# int32 unless annotated).
UInt32 = Annotated[int, "uint32"]
Float32 = Annotated[float, "float32"]
Float32Array = Annotated[np.ndarray, "float32[]"]


def frozen_array(values, dtype=np.float64) -> np.ndarray:
    """A read-only copy of ``values``; the one way arrays enter a message."""
    array = np.array(values, dtype=dtype, copy=True)
    array.setflags(write=False)
    return array


def _freeze(message, name: str, dtype=np.float64) -> None:
    object.__setattr__(message, name, frozen_array(getattr(message, name), dtype))


class MessageError(ValueError):
    """A message was built from inconsistent fields (a user or driver mistake)."""


# --------------------------------------------------------------------------- pose and goals


@dataclass(frozen=True, slots=True)
class PoseEstimate:
    """``pose_actual``: the pose estimator's belief, in the ``map`` frame.

    ``covariance`` is 5x5 over (x, y, psi, speed, spin).
    """

    stamp: float
    x: float
    y: float
    psi: float
    speed: float = 0.0
    spin: float = 0.0
    covariance: np.ndarray = field(default_factory=lambda: np.zeros((5, 5)))

    def __post_init__(self):
        _freeze(self, "covariance")
        if self.covariance.shape != (5, 5):
            raise MessageError(f"pose covariance must be 5x5, got {self.covariance.shape}")

    @property
    def is_finite(self) -> bool:
        return all(math.isfinite(v) for v in (self.x, self.y, self.psi, self.speed, self.spin))


@dataclass(frozen=True, slots=True)
class Goal:
    """One goal pose; ``psi`` None means any final heading will do."""

    x: float
    y: float
    psi: float | None = None
    tolerance_m: float = 0.2


@dataclass(frozen=True, slots=True)
class PoseGoal:
    """``pose_goal``: the goal to drive to now.

    ``alternatives`` are equivalent goals (the planner picks the quickest one); ``index`` and
    ``count`` place it in a sequence of sub-goals; ``goal_id`` changes whenever the goal does.
    """

    stamp: float
    goal_id: UInt32
    alternatives: tuple[Goal, ...]
    index: UInt32 = 0
    count: UInt32 = 1

    def __post_init__(self):
        if not self.alternatives:
            raise MessageError("a pose goal needs at least one alternative")


# --------------------------------------------------------------------------- sensors


@dataclass(frozen=True, slots=True)
class LaserScan:
    """``scan``: ranges in metres, counter-clockwise from ``angle_min``, zero along +x.

    Ranges outside [range_min, range_max] (or not finite) are "no return", not obstacles.
    """

    stamp: float
    angle_min: float
    angle_increment: float
    ranges: np.ndarray
    range_min: float
    range_max: float
    frame_id: str = "laser"

    def __post_init__(self):
        _freeze(self, "ranges", np.float32)
        if self.ranges.ndim != 1:
            raise MessageError("scan ranges must be a 1-D array")

    @property
    def angle_max(self) -> float:
        return self.angle_min + self.angle_increment * (len(self.ranges) - 1)

    def angles(self) -> np.ndarray:
        return self.angle_min + self.angle_increment * np.arange(len(self.ranges))

    def valid(self) -> np.ndarray:
        """Mask of beams with a return."""
        r = self.ranges
        with np.errstate(invalid="ignore"):
            return np.isfinite(r) & (r >= self.range_min) & (r <= self.range_max)


@dataclass(frozen=True, slots=True)
class SonarPings:
    """``sonar_pings``: one range per sonar of the robot profile's ring, in metres.

    A reading at or beyond ``range_max`` means no echo.
    """

    stamp: float
    ranges: Float32Array
    range_min: Float32
    range_max: Float32

    def __post_init__(self):
        _freeze(self, "ranges", np.float32)


@dataclass(frozen=True, slots=True)
class Image:
    """``camera/image``: an 8-bit image, ``bgr8`` (OpenCV order) unless said otherwise."""

    stamp: float
    data: np.ndarray
    encoding: str = "bgr8"
    frame_id: str = "camera"

    def __post_init__(self):
        _freeze(self, "data", np.uint8)

    @property
    def height(self) -> int:
        return int(self.data.shape[0])

    @property
    def width(self) -> int:
        return int(self.data.shape[1])


class FixStatus(IntEnum):
    """As sensor_msgs/NavSatStatus."""

    NO_FIX = -1
    FIX = 0
    SBAS_FIX = 1
    GBAS_FIX = 2


@dataclass(frozen=True, slots=True)
class GpsFix:
    """``gps/fix``: WGS-84 position as sensor_msgs/NavSatFix, plus NMEA quality figures."""

    stamp: float
    latitude_deg: float
    longitude_deg: float
    altitude_m: float = 0.0
    status: FixStatus = FixStatus.FIX
    hdop: float = 1.0
    satellites: int = 0
    position_variance_m2: float = 1.0
    utc_time_s: float = math.nan  # receiver's UTC time (Unix seconds); NaN before a date
    ground_speed_mps: float = math.nan  # speed over ground (RMC/VTG); NaN when unknown
    track_rad: float = math.nan  # course over ground, clockwise from true north (NMEA)


@dataclass(frozen=True, slots=True)
class RawOdometry:
    """``odom_raw``: what the base controller (Newman's cRIO) reports.

    Wheel travel is cumulative since start (robust to a dropped message); speeds are the
    wheels' current ground speeds; ``gyro_z`` is the yaw-rate gyro in rad/s.
    """

    stamp: float
    left_distance_m: float
    right_distance_m: float
    left_speed_mps: float
    right_speed_mps: float
    gyro_z: float


# --------------------------------------------------------------------------- maps


@dataclass(frozen=True, slots=True)
class CSpaceGrid:
    """``cspace/*``: a C-space cost grid in the ``map`` frame (nav_msgs/OccupancyGrid layout).

    ``cells[row, col]`` is row-major from the origin cell (row = +y, col = +x); values are
    0..100 or -1 unknown: 100 (``LETHAL``) within the robot's inscribed radius of an
    obstacle, 99 (``UNSEEN``) the same for a cell no sensor has seen, which may itself be
    part of the obstacle, below that the cost fall-off; ``origin_x``/``origin_y`` is the
    world position of the corner of cell (0, 0).
    """

    stamp: float
    resolution_m: float
    origin_x: float
    origin_y: float
    cells: np.ndarray
    source: str = ""

    LETHAL = 100
    UNSEEN = 99
    UNKNOWN = -1

    def __post_init__(self):
        _freeze(self, "cells", np.int8)
        if self.cells.ndim != 2:
            raise MessageError("grid cells must be a 2-D array")
        if not self.resolution_m > 0:
            raise MessageError(f"grid resolution must be > 0, got {self.resolution_m}")

    @property
    def height(self) -> int:
        return int(self.cells.shape[0])

    @property
    def width(self) -> int:
        return int(self.cells.shape[1])

    def world_to_cell(self, x, y):
        """(col, row) indices of world points; may lie outside the grid."""
        col = np.floor((np.asarray(x) - self.origin_x) / self.resolution_m).astype(np.int64)
        row = np.floor((np.asarray(y) - self.origin_y) / self.resolution_m).astype(np.int64)
        return col, row

    def cell_center(self, col, row):
        return (
            self.origin_x + (np.asarray(col) + 0.5) * self.resolution_m,
            self.origin_y + (np.asarray(row) + 0.5) * self.resolution_m,
        )

    def cost_at(self, x, y, outside: int = -1) -> np.ndarray:
        """Cost of the cells under world points; ``outside`` for points off the grid."""
        col, row = self.world_to_cell(x, y)
        inside = (col >= 0) & (col < self.width) & (row >= 0) & (row < self.height)
        out = np.full(np.shape(col), outside, dtype=np.int16)
        out[inside] = self.cells[row[inside], col[inside]]
        return out


@dataclass(frozen=True, slots=True)
class CSpaceTile:
    """``cspace/*/updates``: changed cells of a published grid (map_msgs/OccupancyGridUpdate).

    ``col``/``row`` is the tile's lower-left cell in the grid of the last full message with
    the same origin and resolution.
    """

    stamp: float
    col: int
    row: int
    cells: np.ndarray
    source: str = ""

    def __post_init__(self):
        _freeze(self, "cells", np.int8)


@dataclass(frozen=True, slots=True)
class GridTiles:
    """Changed tiles of a C-space grid, for links where whole maps are too big (WiFi).

    ``reset``: the grid was resized or moved; cells outside the tiles are unknown (-1).
    The transport's wire form of a ``cspace/*`` grid (never a topic of its own).
    """

    stamp: float
    resolution: Float32
    origin_x: float
    origin_y: float
    width: UInt32
    height: UInt32
    reset: bool
    tiles: tuple[CSpaceTile, ...]


# --------------------------------------------------------------------------- paths


class SegType(IntEnum):
    LINE = 1
    ARC = 2
    SPIN_IN_PLACE = 3
    REVERSE_LINE = 4


@dataclass(frozen=True, slots=True)
class PathSegment:
    """One segment of DESIGN.md §4.

    LINE: ``ref`` is the start, ``init_tan_angle`` the heading, ``length`` metres.
    ARC: ``ref`` is the centre, radius 1/|curvature|, curvature > 0 turns left, ``length``
    metres along the arc. REVERSE_LINE: a line driven backwards, ``init_tan_angle`` the
    body's heading (it moves towards the opposite one). SPIN_IN_PLACE: ``ref`` is the
    pivot, ``length`` the turn in radians, sign of ``curvature`` the direction. Limits are
    this segment's own.
    """

    seg_type: SegType
    ref_x: float
    ref_y: float
    init_tan_angle: float
    length: float
    curvature: float
    max_speed: float
    max_spin: float
    max_accel: float
    max_decel: float


@dataclass(frozen=True, slots=True)
class PathList:
    """``path_list``: the planner's segment list; ``path_id`` changes with every new plan.

    ``from_robot``: the path starts where the robot is (planned from its pose, the desired
    pose having run out of its reach), so the crawler enters it at its start, not at the
    point nearest the old desired pose."""

    stamp: float
    path_id: UInt32
    segments: tuple[PathSegment, ...]
    goal_id: UInt32 = 0
    from_robot: bool = False


@dataclass(frozen=True, slots=True)
class CrawlerState:
    """``crawler_des_state``: Newman's desired state (segment number, lsegDes, xDes, ...).

    ``lseg_des`` is metres along lines and arcs, radians on spins. ``remaining`` is the
    path length left in metres (spins count zero) so followers can see the end coming.
    """

    stamp: float
    path_id: UInt32
    seg_index: UInt32
    lseg_des: float
    x_des: float
    y_des: float
    psi_des: float
    rho_des: float
    seg_type: SegType
    speed_des: float
    done: bool = False
    remaining_m: float = 0.0


@dataclass(frozen=True, slots=True)
class SpeedNominal:
    """``speed_nominal``: the profiler's speed along the path (m/s; rad/s on spins).

    ``preview`` is the speed schedule ahead, sampled every ``preview_dt_s`` from now (the
    first sample is ``speed``): the speed extrapolated with ``accel`` and capped by the
    profile's braking curve from the crawler state the profiler used, so followers (the
    steering MPC) see stops at spins and at the end coming without planning the profile
    again. Empty when the crawler is not on this path yet.
    """

    stamp: float
    path_id: UInt32
    speed: float
    accel: float = 0.0
    stop_reason: str = ""
    preview_dt_s: float = 0.0
    preview: tuple[float, ...] = ()


@dataclass(frozen=True, slots=True)
class VelocityCommand:
    """``cmd_vel``: forward speed (m/s) and spin (rad/s), as geometry_msgs/Twist."""

    stamp: float
    speed: float
    spin: float


@dataclass(frozen=True, slots=True)
class Status:
    """A node's status line (planner ``planner/status``, profiler ``speed_profiler/status``)."""

    stamp: float
    node: str
    state: str
    detail: str = ""
    counters: tuple[tuple[str, int], ...] = ()


@dataclass(frozen=True, slots=True)
class GroundTruth:
    """``sim/ground_truth``: the simulator's true robot state (never used by the stack)."""

    stamp: float
    x: float
    y: float
    psi: float
    speed: float
    spin: float
    collided: bool = False
