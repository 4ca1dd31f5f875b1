"""Offline time-optimal speed profiles over a segment list (issue 5, DESIGN.md §5).

Every limit the issue names is constant along a segment: the segment's speed, spin,
acceleration and deceleration, the lateral-acceleration limit (v <= sqrt(a_lat/|kappa|)),
and the wheel-speed limit (|v ± kappa·v·track/2| <= wheel max). With a constant speed cap
and constant acceleration limits per segment, the time-optimal profile of a point moving
along the path is exactly the forward–backward pass: v² is piecewise linear in path length,
so the whole pass is closed form per segment (no grid) and costs microseconds per segment.
The robot rests at every spin and at the end, so the path splits into *motions*: runs of
consecutive lines and arcs (metres) and single spins (radians), each rest to rest.

:func:`toppra_time_s` solves the same problem with toppra (the general constraint solver,
with the lateral-acceleration limit as a true second-order constraint) and
:func:`grid_time_s` integrates the forward–backward pass on a fine grid; tests and the
benchmark cross-check :func:`plan` against both. :func:`ramp_plan` is the seed's simple
ramp (segment speed only, no curvature or wheel limits) that ``optctl profile`` compares to.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import toppra
import toppra.algorithm
import toppra.constraint

from optctl.core.messages import PathSegment, SegType
from optctl.core.robot import Limits
from planning.segments import motion_kind

#: names of the limit that caps a segment's speed, as reported by ``optctl profile``
SPEED, SPIN, LATERAL, WHEEL = "speed", "spin", "lateral_accel", "wheel_speed"


def speed_cap(seg: PathSegment, limits: Limits, curvature_limits: bool = True
              ) -> tuple[float, str]:
    """Highest constant speed on ``seg`` (m/s, rad/s on a spin) and the limit that sets it."""
    half_track = 0.5 * limits.track_width_m
    if seg.seg_type == SegType.SPIN_IN_PLACE:
        caps = [(min(seg.max_spin, limits.max_spin_radps), SPIN)]
        if curvature_limits:
            caps.append((limits.max_wheel_speed_mps / half_track, WHEEL))
        return min(caps)
    kappa = abs(seg.curvature) if seg.seg_type == SegType.ARC else 0.0
    caps = [(min(seg.max_speed, limits.max_speed_mps), SPEED)]
    if curvature_limits and kappa > 0:
        caps.append((min(seg.max_spin, limits.max_spin_radps) / kappa, SPIN))
        caps.append((math.sqrt(limits.max_lateral_accel_mps2 / kappa), LATERAL))
    if curvature_limits:
        caps.append((limits.max_wheel_speed_mps / (1.0 + kappa * half_track), WHEEL))
    return min(caps)


@dataclass(frozen=True, slots=True)
class Motion:
    """One rest-to-rest stretch: a run of lines/arcs, or one spin.

    ``knots`` are the local positions of segment boundaries (0 .. length; metres, radians on
    a spin); per segment ``cap``, ``accel``, ``decel`` and the capping limit's name; the
    profile's speed at each knot is ``knot_speed``.
    """

    is_spin: bool
    first_segment: int
    knots: np.ndarray
    cap: np.ndarray
    accel: np.ndarray
    decel: np.ndarray
    cap_reason: tuple[str, ...]
    knot_speed: np.ndarray
    _knot_list: list = field(init=False, repr=False, compare=False)
    _speed_list: list = field(init=False, repr=False, compare=False)
    _cap_list: list = field(init=False, repr=False, compare=False)
    _rest_speed: np.ndarray | None = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        object.__setattr__(self, "_rest_speed", None)  # computed when first asked for
        # plain-float copies for the online profiler's scalar look-ups
        object.__setattr__(self, "_knot_list", self.knots.tolist())
        object.__setattr__(self, "_speed_list", self.knot_speed.tolist())
        object.__setattr__(self, "_cap_list", list(zip(self.cap.tolist(), self.accel.tolist(),
                                                       self.decel.tolist(), strict=True)))

    @property
    def length(self) -> float:
        return float(self.knots[-1])

    @property
    def segment_count(self) -> int:
        return len(self.cap)

    def _rest_knot_speed(self) -> np.ndarray:
        """The knot speeds of the same motion planned to rest at its end: the backward pass
        from rest is, to the bit, the minimum of this one and pure braking into the end
        (min commutes with the rounded squares, sums and square roots, all monotone)."""
        if self._rest_speed is None:
            length = np.diff(self.knots)
            brake = [0.0] * len(self.knots)
            for i in range(len(length) - 1, -1, -1):
                brake[i] = math.sqrt(brake[i + 1] * brake[i + 1]
                                     + 2 * self.decel[i] * length[i])
            object.__setattr__(self, "_rest_speed",
                               np.minimum(self.knot_speed, np.array(brake)))
        return self._rest_speed

    def speed_at(self, s, to_rest: bool = False) -> np.ndarray:
        """Profile speed at local positions ``s`` (vectorised, clamped to the motion).

        ``to_rest``: the speed of the profile planned to rest at the motion's end (as
        ``plan(..., rest_at_end=True)`` gives it, to the bit) even if this one was not.
        """
        s = np.clip(np.asarray(s, dtype=float), 0.0, self.length)
        i = np.clip(np.searchsorted(self.knots, s, side="right") - 1, 0, self.segment_count - 1)
        x = s - self.knots[i]
        rest = self.knots[i + 1] - s
        knot_speed = self._rest_knot_speed() if to_rest else self.knot_speed
        v2 = np.minimum(self.cap[i] ** 2, np.minimum(
            knot_speed[i] ** 2 + 2 * self.accel[i] * x,
            knot_speed[i + 1] ** 2 + 2 * self.decel[i] * rest))
        return np.sqrt(np.maximum(v2, 0.0))

    def segment_at(self, s: float) -> int:
        """Index (within the motion) of the segment holding local position ``s``."""
        return min(max(bisect.bisect_right(self._knot_list, s) - 1, 0), self.segment_count - 1)

    def limits_at(self, s: float) -> tuple[float, float, float]:
        """(speed cap, acceleration, deceleration) of the segment at local position ``s``."""
        return self._cap_list[self.segment_at(s)]

    def speed_at_point(self, s: float) -> float:
        """:meth:`speed_at` for one position, without numpy's per-call overhead."""
        s = min(max(s, 0.0), self.length)
        i = self.segment_at(s)
        knots, v = self._knot_list, self._speed_list
        x, rest = s - knots[i], knots[i + 1] - s
        cap, a, d = self._cap_list[i]
        v2 = min(cap * cap, v[i] * v[i] + 2 * a * x, v[i + 1] * v[i + 1] + 2 * d * rest)
        return math.sqrt(max(v2, 0.0))

    def min_speed_ahead(self, s: float, window: float) -> float:
        """Lowest profile speed over [s, s + window].

        Within a segment the profile is the minimum of a cap, a rising and a falling ramp;
        on a backward-only profile (``plan(..., start_speed=None)``) it never rises inside a
        segment, so the minimum sits at the window's end or at a knot inside it.
        """
        end = min(s + window, self.length)
        best = self.speed_at_point(end)
        lo = bisect.bisect_right(self._knot_list, s)
        hi = bisect.bisect_left(self._knot_list, end)
        if hi > lo:
            best = min(best, min(self._speed_list[lo:hi]))
        return best

    def time_s(self) -> float:
        return sum(_piece_time(*args) for args in self._pieces())

    def _pieces(self):
        for i in range(self.segment_count):
            yield (self.knots[i + 1] - self.knots[i], self.knot_speed[i],
                   self.knot_speed[i + 1], self.cap[i], self.accel[i], self.decel[i])

    def phases(self) -> list[tuple[float, float, str]]:
        """(start, end, what limits the speed) in local positions, merged where equal."""
        out: list[tuple[float, float, str]] = []
        for i, (length, v0, v1, cap, a, d) in enumerate(self._pieces()):
            x_up, x_down = _ramp_lengths(length, v0, v1, cap, a, d)
            base = float(self.knots[i])
            for lo, hi, name in ((0.0, x_up, "accel"), (x_up, length - x_down,
                                 self.cap_reason[i]), (length - x_down, length, "decel")):
                if hi - lo > 1e-9:
                    if out and out[-1][2] == name and abs(out[-1][1] - (base + lo)) < 1e-9:
                        out[-1] = (out[-1][0], base + hi, name)
                    else:
                        out.append((base + lo, base + hi, name))
        return out


def _ramp_lengths(length, v0, v1, cap, a, d) -> tuple[float, float]:
    """Lengths of the accelerating and braking parts of one segment's piece."""
    if length <= 0:
        return 0.0, 0.0
    # where the rising ramp from v0 meets the falling ramp into v1
    x_peak = (v1 * v1 - v0 * v0 + 2 * d * length) / (2 * (a + d))
    x_peak = min(max(x_peak, 0.0), length)
    peak2 = v0 * v0 + 2 * a * x_peak
    if peak2 <= cap * cap:
        return x_peak, length - x_peak
    return (max(cap * cap - v0 * v0, 0.0) / (2 * a),
            max(cap * cap - v1 * v1, 0.0) / (2 * d))


def _piece_time(length, v0, v1, cap, a, d) -> float:
    """Closed-form time over one segment: up-ramp, cruise at the cap, down-ramp."""
    if length <= 0:
        return 0.0
    x_up, x_down = _ramp_lengths(length, v0, v1, cap, a, d)
    top2 = v0 * v0 + 2 * a * x_up
    top = math.sqrt(max(top2, 0.0))
    t = (top - v0) / a + (top - v1) / d
    cruise = length - x_up - x_down
    if cruise > 1e-12:
        t += cruise / top
    return t


def _motion(segments: Sequence[PathSegment], first: int, last: int, limits: Limits,
            start_speed: float | None, curvature_limits: bool, rest_at_end: bool = True
            ) -> Motion:
    segs = segments[first:last + 1]
    is_spin = segs[0].seg_type == SegType.SPIN_IN_PLACE
    n = len(segs)
    knots = np.zeros(n + 1)
    cap = np.empty(n)
    accel = np.empty(n)
    decel = np.empty(n)
    reasons = []
    for i, seg in enumerate(segs):
        knots[i + 1] = knots[i] + max(seg.length, 0.0)
        cap[i], reason = speed_cap(seg, limits, curvature_limits)
        reasons.append(reason)
        if is_spin:
            accel[i] = decel[i] = limits.max_spin_accel_radps2
        else:
            accel[i] = min(seg.max_accel, limits.max_accel_mps2)
            decel[i] = min(seg.max_decel, limits.max_decel_mps2)
    # speed at a knot is capped by both neighbours, then by the passes
    knot = np.empty(n + 1)
    knot[0] = cap[0] if start_speed is None else min(start_speed, cap[0])
    knot[1:n] = np.minimum(cap[:-1], cap[1:])
    knot[n] = 0.0 if rest_at_end else cap[n - 1]
    length = np.diff(knots)
    v = knot.tolist()
    if start_speed is not None:  # forward: what acceleration allows
        for i in range(n):
            v[i + 1] = min(v[i + 1], math.sqrt(v[i] * v[i] + 2 * accel[i] * length[i]))
    for i in range(n - 1, -1, -1):  # backward: what braking allows
        v[i] = min(v[i], math.sqrt(v[i + 1] * v[i + 1] + 2 * decel[i] * length[i]))
    return Motion(is_spin, first, knots, cap, accel, decel, tuple(reasons), np.array(v))


@dataclass(frozen=True, slots=True)
class Plan:
    """The profile of a whole path: its motions in order."""

    motions: tuple[Motion, ...]

    def time_s(self) -> float:
        return float(sum(m.time_s() for m in self.motions))

    def motion_of(self, seg_index: int) -> tuple[int, float]:
        """(motion index, local offset of the segment's start) of segment ``seg_index``."""
        for k, m in enumerate(self.motions):
            j = seg_index - m.first_segment
            if 0 <= j < m.segment_count:
                return k, float(m.knots[j])
        raise IndexError(f"segment {seg_index} is not on this path")


def motion_bounds(segments: Sequence[PathSegment]) -> list[tuple[int, int]]:
    """(first, last) segment indices of each motion: runs of lines/arcs driven one way
    (forwards, or backwards on reverse lines), single spins."""
    out = []
    start = None
    for i, seg in enumerate(segments):
        if start is not None and motion_kind(seg) != motion_kind(segments[start]):
            out.append((start, i - 1))
            start = None
        if seg.seg_type == SegType.SPIN_IN_PLACE:
            out.append((i, i))
        elif start is None:
            start = i
    if start is not None:
        out.append((start, len(segments) - 1))
    return out


def plan(segments: Sequence[PathSegment], limits: Limits, start_speed: float | None = 0.0,
         curvature_limits: bool = True, rest_at_end: bool = True) -> Plan:
    """The time-optimal profile; rest at spins and the end.

    ``start_speed`` is the speed at the start of the first motion; None drops the forward
    pass (a backward-only limit curve, what the online profiler follows).
    ``curvature_limits`` False leaves out spin, lateral and wheel limits (the simple ramp).
    ``rest_at_end`` False leaves out each motion's final braking ramp (the online profiler,
    whose ruckig target already stops there, jerk-limited).
    """
    motions = []
    for k, (first, last) in enumerate(motion_bounds(segments)):
        v0 = (start_speed if k == 0 else 0.0)
        motions.append(_motion(segments, first, last, limits, v0, curvature_limits,
                               rest_at_end))
    return Plan(tuple(motions))


def ramp_plan(segments: Sequence[PathSegment], limits: Limits) -> Plan:
    """The seed's simple ramp: accelerate at the limit up to the segment speed, brake by
    the braking-distance rule, blind to curvature and wheel limits."""
    return plan(segments, limits, 0.0, curvature_limits=False)


def limit_violations(segments: Sequence[PathSegment], profile: Plan, limits: Limits
                     ) -> dict[str, float]:
    """How far ``profile`` exceeds the lateral-acceleration, spin and wheel limits.

    Ratios of the worst value to its limit (<= 1 means within), at each segment's fastest
    point (the profile's speed is highest at a knot or at its cap).
    """
    worst = {"lateral_accel_ratio": 0.0, "spin_ratio": 0.0, "wheel_speed_ratio": 0.0}
    half_track = 0.5 * limits.track_width_m
    for m in profile.motions:
        for j, (length, v0, v1, cap, a, d) in enumerate(m._pieces()):
            seg = segments[m.first_segment + j]
            x_up, _ = _ramp_lengths(length, v0, v1, cap, a, d)
            top = math.sqrt(max(v0 * v0 + 2 * a * x_up, 0.0))
            if m.is_spin:
                spin, wheel, lateral = top, top * half_track, 0.0
                spin_limit = min(seg.max_spin, limits.max_spin_radps)
            else:
                kappa = abs(seg.curvature) if seg.seg_type == SegType.ARC else 0.0
                spin, wheel, lateral = kappa * top, top * (1 + kappa * half_track), \
                    kappa * top * top
                spin_limit = min(seg.max_spin, limits.max_spin_radps)
            worst["lateral_accel_ratio"] = max(worst["lateral_accel_ratio"],
                                               lateral / limits.max_lateral_accel_mps2)
            worst["spin_ratio"] = max(worst["spin_ratio"], spin / spin_limit)
            worst["wheel_speed_ratio"] = max(worst["wheel_speed_ratio"],
                                             wheel / limits.max_wheel_speed_mps)
    return worst


# --------------------------------------------------------------------------- references


def grid_time_s(segments: Sequence[PathSegment], limits: Limits, step: float = 1e-3) -> float:
    """Traversal time by a forward–backward integration on a ``step`` grid (the reference).

    Each grid point is capped by the segments it touches; v² rises or falls by at most
    2·a·step per cell; a cell's time is 2·step/(v_k + v_k+1), exact at constant acceleration.
    Both passes are running minima (v²_k = min_j c_j + A_k - A_j with A the cumulative
    2·a·step), so numpy does them without a Python loop.
    """
    total = 0.0
    for first, last in motion_bounds(segments):
        m = _motion(segments, first, last, limits, 0.0, True)
        if m.length <= 0:
            continue
        n_cells = max(1, int(math.ceil(m.length / step)))
        s = np.linspace(0.0, m.length, n_cells + 1)
        h = m.length / n_cells
        last_seg = m.segment_count - 1
        left = np.clip(np.searchsorted(m.knots, s, side="left") - 1, 0, last_seg)
        right = np.clip(np.searchsorted(m.knots, s, side="right") - 1, 0, last_seg)
        cap2 = np.minimum(m.cap[left], m.cap[right]) ** 2
        cap2[0] = cap2[-1] = 0.0  # rest at both ends
        mid = np.clip(np.searchsorted(m.knots, 0.5 * (s[:-1] + s[1:]), side="right") - 1, 0,
                      last_seg)
        up = np.concatenate([[0.0], np.cumsum(2 * m.accel[mid] * h)])
        down = np.concatenate([[0.0], np.cumsum(2 * m.decel[mid] * h)])
        forward = up + np.minimum.accumulate(cap2 - up)
        backward = np.minimum.accumulate((cap2 + down)[::-1])[::-1] - down
        v = np.sqrt(np.maximum(np.minimum(forward, backward), 0.0))
        total += float(np.sum(2 * h / np.maximum(v[:-1] + v[1:], 1e-300)))
    return float(total)


def toppra_time_s(segments: Sequence[PathSegment], limits: Limits,
                  points_per_segment: int = 40) -> float:
    """Traversal time computed by toppra, run by run, spins included.

    The path coordinate is the distance along the motion; speed, spin and wheel caps are a
    path-varying velocity constraint; tangential acceleration and the lateral acceleration
    kappa·sdot² are one second-order constraint F(s)·w <= g(s).
    """
    total = 0.0
    for first, last in motion_bounds(segments):
        m = _motion(segments, first, last, limits, 0.0, True)
        if m.length <= 0:
            continue
        total += _toppra_motion(m, segments, limits, points_per_segment, toppra)
    return float(total)


def _toppra_motion(m: Motion, segments, limits: Limits, points: int, toppra) -> float:
    knots = m.knots
    kappa = np.array([0.0 if m.is_spin else abs(segments[m.first_segment + j].curvature)
                      for j in range(m.segment_count)])
    # velocity caps without the lateral one, which toppra handles as second order
    vcap = np.array([_cap_without_lateral(segments[m.first_segment + j], limits)
                     for j in range(m.segment_count)])
    eps = 1e-9 * max(1.0, m.length)

    def index(s):
        return int(np.clip(np.searchsorted(knots, s, side="right") - 1, 0,
                           m.segment_count - 1))

    def vlim(s):
        i = index(s)
        v = vcap[i]
        if i > 0 and abs(s - knots[i]) < eps:
            v = min(v, vcap[i - 1])
        return np.array([[-v, v], [-v, v]])

    def inv_dyn(q, qd, qdd):
        return np.array([qdd[0], kappa[index(q[0])] * qd[0] ** 2])

    def cnst_f(q):
        return np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0]])

    def cnst_g(q):
        i = index(q[0])
        return np.array([m.accel[i], m.decel[i], limits.max_lateral_accel_mps2])

    # toppra wants the constraint's dof to be the path's: both coordinates are s
    path = toppra.SplineInterpolator([0.0, m.length], [[0.0, 0.0], [m.length, m.length]])
    grid = np.unique(np.concatenate([np.linspace(knots[j], knots[j + 1], points + 1)
                                     for j in range(m.segment_count)]))
    constraints = [toppra.constraint.JointVelocityConstraintVarying(vlim),
                   toppra.constraint.SecondOrderConstraint(
                       inv_dyn, cnst_f, cnst_g, dof=2,
                       discretization_scheme=toppra.constraint.DiscretizationType.Collocation)]
    algo = toppra.algorithm.TOPPRA(constraints, path, gridpoints=grid,
                                   parametrizer="ParametrizeConstAccel")
    sdd, sd, _, _ = algo.compute_parameterization(0.0, 0.0, return_data=True)
    if sd is None:
        raise RuntimeError("toppra found no feasible parameterization")
    sd = np.maximum(sd, 0.0)
    ds = np.diff(grid)
    speeds = sd[:-1] + sd[1:]
    return float(np.sum(2 * ds / np.maximum(speeds, 1e-12)))


def _cap_without_lateral(seg: PathSegment, limits: Limits) -> float:
    half_track = 0.5 * limits.track_width_m
    if seg.seg_type == SegType.SPIN_IN_PLACE:
        return min(seg.max_spin, limits.max_spin_radps, limits.max_wheel_speed_mps / half_track)
    kappa = abs(seg.curvature) if seg.seg_type == SegType.ARC else 0.0
    caps = [seg.max_speed, limits.max_speed_mps,
            limits.max_wheel_speed_mps / (1.0 + kappa * half_track)]
    if kappa > 0:
        caps.append(min(seg.max_spin, limits.max_spin_radps) / kappa)
    return min(caps)


def extrapolated_speed(speed: float, accel: float, t: np.ndarray, done: bool) -> np.ndarray:
    """The speed at times ``t`` (from 0) held at acceleration ``accel``: never below zero,
    once stopped it stays stopped, zero throughout when the path is done. What steering and
    the speed profiler both assume of the next horizon before any cap."""
    v = np.maximum(speed + accel * t, 0.0)
    if accel < 0:
        stop = np.flatnonzero(v == 0.0)
        if stop.size:
            v[stop[0]:] = 0.0
    if done:
        v[:] = 0.0
    return v


def braking_distance(speed: float, accel: float, decel: float, jerk: float) -> float:
    """Distance a jerk-limited stop needs from (speed, accel): an upper bound.

    The acceleration first ramps down to zero (speed still grows by accel²/2j), then a
    trapezoidal deceleration stops the robot in v²/2d + v·d/2j (the jerk ramps' share).
    """
    speed = max(speed, 0.0)
    t_ramp = max(accel, 0.0) / jerk
    ramp = speed * t_ramp + 0.5 * max(accel, 0.0) * t_ramp ** 2
    peak = speed + max(accel, 0.0) ** 2 / (2 * jerk)
    return ramp + peak * peak / (2 * decel) + peak * decel / (2 * jerk)
