"""Path segment geometry (DESIGN.md §4) on :class:`optctl.messages.PathSegment`.

LINE: ``ref`` is the start, ``init_tan_angle`` the heading. REVERSE_LINE: a line driven
backwards, ``init_tan_angle`` the body's heading (it moves towards the opposite one), so a
footprint check sees the body as it is; the way out of a place the body cannot turn in.
ARC: ``ref`` is the circle's
centre, radius 1/|curvature|, curvature > 0 turns left, ``init_tan_angle`` is the heading at
the arc's start. SPIN_IN_PLACE: ``ref`` is the pivot, ``length`` the turn in radians, the
sign of ``curvature`` its direction. Poses come straight from the distance along a segment
(no integration), so the crawler has no drift and can re-enter a replaced path anywhere.

Every function takes plain segments; ``s`` may be a scalar or an array and is clamped to
``[0, length]`` so a follower past the end holds the final pose.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from optctl.core.errors import UserError
from optctl.core.geometry import wrap_angle
from optctl.core.messages import PathList, PathSegment, SegType
from optctl.core.robot import Limits

#: continuity tolerances between consecutive segments (DESIGN.md §4, issue 4)
GAP_TOLERANCE_M = 1e-3
GAP_TOLERANCE_RAD = 1e-3
#: metres of position a radian of heading counts as when locating a pose on a path; small,
#: so position decides and heading only breaks ties (at a spin's pivot, at crossings)
HEADING_WEIGHT_M_PER_RAD = 0.1


class DiscontinuousPathError(UserError):
    """Segment ``index`` does not start where segment ``index - 1`` ends."""

    def __init__(self, index: int, gap_m: float, gap_rad: float):
        self.index = index
        self.gap_m = gap_m
        self.gap_rad = gap_rad
        super().__init__(
            f"path is discontinuous at segment {index}: it starts {gap_m:.4g} m and "
            f"{gap_rad:.4g} rad away from the end of segment {index - 1} (tolerance "
            f"{GAP_TOLERANCE_M:g} m, {GAP_TOLERANCE_RAD:g} rad)")


class InvalidSegmentError(UserError):
    """Segment ``index`` is malformed on its own (type, length, curvature or limits)."""

    def __init__(self, index: int, reason: str):
        self.index = index
        super().__init__(f"segment {index} is invalid: {reason}")


@dataclass(frozen=True, slots=True)
class SegmentLimits:
    """The limits every segment carries: m/s, rad/s, m/s²."""

    max_speed: float
    max_spin: float
    max_accel: float
    max_decel: float

    @classmethod
    def from_profile(cls, profile) -> SegmentLimits:
        """The robot's own limits (a :class:`optctl.core.robot.RobotProfile`)."""
        lim = Limits.from_robot(profile)
        return cls(lim.max_speed_mps, lim.max_spin_radps, lim.max_accel_mps2,
                   lim.max_decel_mps2)

    def scaled(self, speed_factor: float) -> SegmentLimits:
        """Speed and spin reduced by ``speed_factor`` (near obstacles); accelerations kept."""
        return SegmentLimits(self.max_speed * speed_factor, self.max_spin * speed_factor,
                             self.max_accel, self.max_decel)


# --------------------------------------------------------------------------- constructors


def _segment(seg_type: SegType, ref_x, ref_y, psi, length, curvature, limits) -> PathSegment:
    return PathSegment(seg_type, float(ref_x), float(ref_y),
                       wrap_angle(float(psi)), float(length), float(curvature),
                       limits.max_speed, limits.max_spin, limits.max_accel, limits.max_decel)


def line(x: float, y: float, psi: float, length: float, limits: SegmentLimits) -> PathSegment:
    """A straight line from (x, y) along heading ``psi``."""
    return _segment(SegType.LINE, x, y, psi, length, 0.0, limits)


def line_between(x0: float, y0: float, x1: float, y1: float,
                 limits: SegmentLimits) -> PathSegment:
    return line(x0, y0, math.atan2(y1 - y0, x1 - x0), math.hypot(x1 - x0, y1 - y0), limits)


def arc(x: float, y: float, psi: float, curvature: float, length: float,
        limits: SegmentLimits) -> PathSegment:
    """An arc starting at pose (x, y, psi); curvature > 0 turns left. ``ref`` = centre."""
    if curvature == 0 or not math.isfinite(curvature):
        raise ValueError(f"an arc needs a finite non-zero curvature, got {curvature}")
    radius = 1.0 / curvature  # signed: the centre is on the left for a left turn
    return _segment(SegType.ARC, x - radius * math.sin(psi), y + radius * math.cos(psi), psi,
                    length, curvature, limits)


def reverse_line(x: float, y: float, psi: float, length: float,
                 limits: SegmentLimits) -> PathSegment:
    """Backwards from (x, y), the body at heading ``psi`` all along (it moves towards
    ``psi + pi``)."""
    return _segment(SegType.REVERSE_LINE, x, y, psi, length, 0.0, limits)


def is_straight(seg: PathSegment) -> bool:
    """A line, forwards or backwards."""
    return seg.seg_type in (SegType.LINE, SegType.REVERSE_LINE)


#: what the wheels do on a segment (:func:`motion_kind`)
FORWARDS, BACKWARDS, SPINNING = 0, 1, 2
_KINDS = {SegType.REVERSE_LINE: BACKWARDS, SegType.SPIN_IN_PLACE: SPINNING}


def motion_kind(seg: PathSegment) -> int:
    """``FORWARDS``, ``BACKWARDS`` or ``SPINNING``: what the wheels do on ``seg``. Between
    two kinds the robot comes to rest."""
    return _KINDS.get(seg.seg_type, FORWARDS)


def travel_heading(seg: PathSegment, psi: float) -> float:
    """The heading the robot moves along where its body is at heading ``psi`` on ``seg``."""
    return psi + math.pi if seg.seg_type == SegType.REVERSE_LINE else psi


def spin(x: float, y: float, psi: float, turn_rad: float, limits: SegmentLimits) -> PathSegment:
    """A turn in place of ``turn_rad`` (signed, > 0 counter-clockwise) from heading ``psi``."""
    return _segment(SegType.SPIN_IN_PLACE, x, y, psi, abs(turn_rad),
                    1.0 if turn_rad >= 0 else -1.0, limits)


# --------------------------------------------------------------------------- geometry


def _clamp(seg: PathSegment, s):
    return np.clip(np.asarray(s, dtype=float), 0.0, seg.length)


def _pose_scalar(seg: PathSegment, s: float) -> tuple[float, float, float]:
    s = min(max(s, 0.0), seg.length)
    psi0 = seg.init_tan_angle
    if is_straight(seg):
        along = travel_heading(seg, seg.init_tan_angle)
        return seg.ref_x + s * math.cos(along), seg.ref_y + s * math.sin(along), psi0
    if seg.seg_type == SegType.ARC:
        k = seg.curvature
        psi = psi0 + k * s
        return seg.ref_x + math.sin(psi) / k, seg.ref_y - math.cos(psi) / k, wrap_angle(psi)
    if seg.seg_type == SegType.SPIN_IN_PLACE:
        return seg.ref_x, seg.ref_y, wrap_angle(psi0 + math.copysign(s, seg.curvature))
    raise InvalidSegmentError(-1, f"unknown segment type {seg.seg_type!r}")


def pose_at(seg: PathSegment, s):
    """(x, y, psi) at distance ``s`` (radians turned on a spin); vectorised over ``s``."""
    if isinstance(s, float | int):
        return _pose_scalar(seg, float(s))
    s = _clamp(seg, s)
    psi0 = seg.init_tan_angle
    if is_straight(seg):
        along = travel_heading(seg, seg.init_tan_angle)
        c, si = math.cos(along), math.sin(along)
        return seg.ref_x + s * c, seg.ref_y + s * si, np.full_like(s, wrap_angle(psi0))
    if seg.seg_type == SegType.ARC:
        k = seg.curvature
        psi = psi0 + k * s
        return (seg.ref_x + np.sin(psi) / k, seg.ref_y - np.cos(psi) / k, wrap_angle(psi))
    if seg.seg_type == SegType.SPIN_IN_PLACE:
        psi = psi0 + math.copysign(1.0, seg.curvature) * s
        return np.full_like(s, seg.ref_x), np.full_like(s, seg.ref_y), wrap_angle(psi)
    raise InvalidSegmentError(-1, f"unknown segment type {seg.seg_type!r}")


def start_pose(seg: PathSegment) -> tuple[float, float, float]:
    return _pose_scalar(seg, 0.0)


def end_pose(seg: PathSegment) -> tuple[float, float, float]:
    return _pose_scalar(seg, seg.length)


def curvature_at(seg: PathSegment, s=0.0):
    """Path curvature (1/m); on a spin, the direction sign (+1 CCW, -1 CW)."""
    if np.ndim(s) == 0:
        return seg.curvature
    return np.full(np.shape(s), seg.curvature)


def travel_m(seg: PathSegment) -> float:
    """Metres driven along the segment (a spin drives none)."""
    return 0.0 if seg.seg_type == SegType.SPIN_IN_PLACE else seg.length


def sample(seg: PathSegment, spacing_m: float, radius_m: float = 1.0) -> np.ndarray:
    """(N, 3) poses from start to end, at most ``spacing_m`` apart.

    On a spin the step is in radians such that a point ``radius_m`` from the pivot (the
    footprint's farthest corner) moves at most ``spacing_m``.
    """
    if not spacing_m > 0:
        raise ValueError(f"spacing must be > 0, got {spacing_m}")
    extent = seg.length * (radius_m if seg.seg_type == SegType.SPIN_IN_PLACE else 1.0)
    n = max(1, math.ceil(extent / spacing_m - 1e-12))
    return np.column_stack(pose_at(seg, np.linspace(0.0, seg.length, n + 1)))


def sample_path(segments: Sequence[PathSegment], spacing_m: float,
                radius_m: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Poses along the whole path and the segment index of each (shared ends kept once)."""
    parts, index = [], []
    for i, seg in enumerate(segments):
        pts = sample(seg, spacing_m, radius_m)
        if i:
            pts = pts[1:]
        parts.append(pts)
        index.append(np.full(len(pts), i))
    if not parts:
        return np.zeros((0, 3)), np.zeros(0, dtype=int)
    return np.concatenate(parts), np.concatenate(index)


def path_length_m(segments: Iterable[PathSegment]) -> float:
    """Metres driven along the path (spins count zero)."""
    return float(sum(travel_m(seg) for seg in segments))


# --------------------------------------------------------------------------- validation


_TYPES = frozenset(SegType)


def _check_segment(i: int, seg: PathSegment) -> None:
    if seg.seg_type not in _TYPES:
        raise InvalidSegmentError(i, f"unknown segment type {seg.seg_type!r}")
    if not math.isfinite(seg.ref_x + seg.ref_y + seg.init_tan_angle + seg.length
                         + seg.curvature):
        raise InvalidSegmentError(i, "geometry is not finite")
    if seg.length < 0:
        raise InvalidSegmentError(i, f"length {seg.length} < 0")
    if not is_straight(seg) and seg.curvature == 0:
        raise InvalidSegmentError(i, f"{SegType(seg.seg_type).name} needs a non-zero curvature")
    limits = (seg.max_speed, seg.max_spin, seg.max_accel, seg.max_decel)
    if not (math.isfinite(sum(limits)) and min(limits) > 0):
        for name in ("max_speed", "max_spin", "max_accel", "max_decel"):
            value = getattr(seg, name)
            if not (math.isfinite(value) and value > 0):
                raise InvalidSegmentError(i, f"{name} must be finite and > 0, got {value}")
    try:  # finite fields can still overflow: radius 1/5e-324, heading 1e300 + k * s
        ends = _pose_scalar(seg, 0.0) + _pose_scalar(seg, seg.length)
    except ValueError:  # sin/cos of an infinite heading
        ends = (math.inf,)
    if not all(math.isfinite(v) for v in ends):
        raise InvalidSegmentError(i, "start or end pose is not finite (curvature or length "
                                  "out of range)")


def validate(segments: Iterable[PathSegment]) -> tuple[PathSegment, ...]:
    """The segments as a tuple, after checking each and their continuity (1 mm, 1 mrad)."""
    path = tuple(segments)
    end = None
    for i, seg in enumerate(path):
        _check_segment(i, seg)
        if end is not None:
            x1, y1, psi1 = _pose_scalar(seg, 0.0)
            gap_m = math.hypot(x1 - end[0], y1 - end[1])
            gap_rad = abs(wrap_angle(psi1 - end[2]))
            if gap_m > GAP_TOLERANCE_M or gap_rad > GAP_TOLERANCE_RAD:
                raise DiscontinuousPathError(i, gap_m, gap_rad)
        end = _pose_scalar(seg, seg.length)
    return path


def concatenate(*parts: Iterable[PathSegment]) -> tuple[PathSegment, ...]:
    """One validated path from several pieces."""
    return validate(seg for part in parts for seg in part)


def to_path_list(segments: Iterable[PathSegment], stamp: float, path_id: int,
                 goal_id: int = 0, from_robot: bool = False) -> PathList:
    return PathList(float(stamp), int(path_id), validate(segments), int(goal_id),
                    bool(from_robot))


def accept(message: PathList) -> tuple[tuple[PathSegment, ...] | None, str, str]:
    """What a follower (crawler, profiler, steering) makes of a new path list:
    ``(segments, "", "")``, or ``(None, reason, explanation)`` with reason ``empty_path``
    or ``path`` (discontinuous or invalid), so every node counts rejections alike."""
    if not message.segments:
        return None, "empty_path", "empty path list ignored: holding the current state"
    try:
        return validate(message.segments), "", ""
    except UserError as problem:
        return None, "path", str(problem)


def from_path_list(message: PathList) -> tuple[PathSegment, ...]:
    return validate(message.segments)


# --------------------------------------------------------------------------- locating


def _candidates(seg: PathSegment, x: float, y: float, psi: float) -> np.ndarray:
    """Distances along ``seg`` where the nearest point may lie (ends and the projection)."""
    if is_straight(seg):
        along = travel_heading(seg, seg.init_tan_angle)
        c, si = math.cos(along), math.sin(along)
        proj = (x - seg.ref_x) * c + (y - seg.ref_y) * si
    elif seg.seg_type == SegType.ARC:
        k = seg.curvature
        phi0 = seg.init_tan_angle - math.copysign(math.pi / 2, k)  # angle of start on circle
        phi = math.atan2(y - seg.ref_y, x - seg.ref_x)
        proj = float(wrap_angle((phi - phi0) * math.copysign(1.0, k)) % (2 * math.pi)) / abs(k)
    else:
        proj = float(wrap_angle((psi - seg.init_tan_angle) * math.copysign(1.0, seg.curvature))
                     % (2 * math.pi))
    return np.array([0.0, seg.length, min(max(proj, 0.0), seg.length)])


def nearest_location(segments: Sequence[PathSegment], x: float, y: float,
                     psi: float) -> tuple[int, float]:
    """(segment index, s) of the path point nearest the pose (x, y, psi).

    Position decides; heading (weighted by :data:`HEADING_WEIGHT_M_PER_RAD`) breaks ties,
    e.g. how far a spin has turned at its pivot. Ties go to the earlier segment.
    """
    if not segments:
        raise ValueError("nearest_location on an empty path")
    best = (math.inf, 0, 0.0)
    for i, seg in enumerate(segments):
        s = _candidates(seg, x, y, psi)
        px, py, ppsi = pose_at(seg, s)
        cost = np.hypot(px - x, py - y) + HEADING_WEIGHT_M_PER_RAD * np.abs(
            wrap_angle(ppsi - psi))
        j = int(np.argmin(cost))
        if cost[j] < best[0] - 1e-12:
            best = (float(cost[j]), i, float(s[j]))
    return best[1], best[2]


# --------------------------------------------------------------------------- splitting


def _shortened(seg: PathSegment, length: float) -> PathSegment:
    return PathSegment(seg.seg_type, seg.ref_x, seg.ref_y, seg.init_tan_angle, float(length),
                       seg.curvature, seg.max_speed, seg.max_spin, seg.max_accel,
                       seg.max_decel)


def truncate(segments: Sequence[PathSegment], index: int, s: float) -> tuple[PathSegment, ...]:
    """The path up to distance ``s`` along segment ``index`` (what has been or will be done)."""
    seg = segments[index]
    s = min(max(float(s), 0.0), seg.length)
    head = tuple(segments[:index])
    return head + ((_shortened(seg, s),) if s > 0 else ())


def remainder(segments: Sequence[PathSegment], index: int, s: float) -> tuple[PathSegment, ...]:
    """The path from distance ``s`` along segment ``index`` to its end."""
    seg = segments[index]
    s = min(max(float(s), 0.0), seg.length)
    rest = tuple(segments[index + 1:])
    if seg.length - s <= 0:
        return rest
    x, y, psi = _pose_scalar(seg, s)
    if is_straight(seg):
        first = PathSegment(seg.seg_type, x, y, seg.init_tan_angle, seg.length - s, 0.0,
                            seg.max_speed, seg.max_spin, seg.max_accel, seg.max_decel)
    else:  # arcs keep their centre, spins their pivot; only the start heading moves
        first = PathSegment(seg.seg_type, seg.ref_x, seg.ref_y, psi, seg.length - s,
                            seg.curvature, seg.max_speed, seg.max_spin, seg.max_accel,
                            seg.max_decel)
    return (first,) + rest
