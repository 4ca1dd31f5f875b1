"""Waypoint polyline -> lines joined by tangent arcs, spins in place where no arc fits.

An arc of radius R replaces the corner of turn angle theta by cutting R·tan(theta/2) off
each adjacent line; it is used only when that fits in the lines (half of an inner line, so
two corners never overlap) and the caller's clearance check accepts it, otherwise the robot
stops and spins on the corner. R is the widest the lines leave room for, up to a cap (the
radius beyond which the lateral acceleration no longer limits the speed), halved until
the clearance check accepts it, never below the minimum turn radius. A final spin meets
the goal heading. Each segment is built from the previous segment's end pose, so the chain
is continuous by construction.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numba as nb
import numpy as np

from optctl.core.messages import PathSegment
from planning import segments as sg

#: turns sharper than this are always spins (the arc would be almost a U-turn on the spot)
MAX_ARC_TURN_RAD = math.radians(150.0)
_EPS = 1e-9


@nb.njit(cache=True, nogil=True)
def _clean(pts, min_step_m):
    n = len(pts)
    keep = np.zeros(n, dtype=np.bool_)
    idx = np.empty(n, dtype=np.int64)
    m = 0
    for i in range(n):  # repeated points
        if m == 0 or math.hypot(pts[i, 0] - pts[idx[m - 1], 0],
                                pts[i, 1] - pts[idx[m - 1], 1]) > min_step_m:
            idx[m] = i
            m += 1
    last = 0
    keep[idx[0]] = True
    for j in range(1, m - 1):  # points on a straight line between their neighbours
        a, b, c = pts[idx[last]], pts[idx[j]], pts[idx[j + 1]]
        cross = (b[0] - a[0]) * (c[1] - b[1]) - (b[1] - a[1]) * (c[0] - b[0])
        dot = (b[0] - a[0]) * (c[0] - b[0]) + (b[1] - a[1]) * (c[1] - b[1])
        if abs(cross) > 1e-9 * max(1.0, abs(dot)) or dot < 0:
            keep[idx[j]] = True
            last = j
    keep[idx[m - 1]] = True
    return pts[keep]


def clean_polyline(points: np.ndarray, min_step_m: float = 1e-6) -> np.ndarray:
    """Drop repeated points and points on a straight line between their neighbours."""
    pts = np.ascontiguousarray(points, dtype=np.float64)
    return _clean(pts, float(min_step_m)) if len(pts) else pts


def arc_limits(limits: sg.SegmentLimits, radius_m: float, max_lateral_accel: float,
               max_wheel_speed: float, track_width_m: float) -> sg.SegmentLimits:
    """Speed on an arc capped by lateral acceleration and the outer wheel's speed."""
    v = min(limits.max_speed, math.sqrt(max_lateral_accel * radius_m),
            max_wheel_speed / (1.0 + track_width_m / (2.0 * radius_m)))
    return sg.SegmentLimits(v, min(limits.max_spin, v / radius_m), limits.max_accel,
                            limits.max_decel)


def _radii(widest_m: float, r_min: float) -> list[float]:
    """Arc radii to try at a corner, widest first (halving), down to ``r_min``; none when
    even ``r_min`` does not fit the corner's lines."""
    if widest_m < r_min - _EPS:
        return []
    out = [widest_m]
    while out[-1] / 2 > r_min:
        out.append(out[-1] / 2)
    return out + ([r_min] if out[-1] > r_min + _EPS else [])


def fit_segments(points: np.ndarray, start_psi: float, goal_psi: float | None,
                 limits: sg.SegmentLimits, min_turn_radius_m: float,
                 arc_ok: Callable[[PathSegment], bool] = lambda seg: True,
                 arc_limits_for: Callable[[float], sg.SegmentLimits] | None = None,
                 max_turn_radius_m: float | None = None,
                 ) -> tuple[PathSegment, ...]:
    """Segments along ``points`` (M, 2) world metres, starting with heading ``start_psi``.

    ``arc_ok`` is the clearance check of a candidate arc (footprint against the maps);
    ``arc_limits_for(radius)`` gives an arc's limits (default: ``limits``). With
    ``min_turn_radius_m`` = 0 every corner is a spin. With ``max_turn_radius_m`` a corner
    takes the widest arc up to it that its lines leave room for and ``arc_ok`` accepts
    (halving down to the minimum): a wider arc is driven faster (v² = a_lat·R).
    """
    pts = clean_polyline(points)
    x, y = float(pts[0][0]), float(pts[0][1])
    psi = float(start_psi)
    out: list[PathSegment] = []

    def turn_to(heading: float) -> None:
        nonlocal psi
        turn = sg.wrap_angle(heading - psi)
        if abs(turn) > 0.5 * sg.GAP_TOLERANCE_RAD:
            out.append(sg.spin(x, y, psi, turn, limits))
        psi = sg.wrap_angle(heading)

    n_legs = len(pts) - 1
    if n_legs >= 1:
        legs = np.diff(pts, axis=0)
        heads = np.arctan2(legs[:, 1], legs[:, 0]).tolist()
        lengths = np.hypot(legs[:, 0], legs[:, 1]).tolist()
        pts = pts.tolist()
        # cut[i]: distance trimmed from both legs around vertex i + 1 by an arc (0: spin)
        cut = [0.0] * n_legs
        arcs: list[PathSegment | None] = [None] * n_legs
        r_min = float(min_turn_radius_m)
        r_max = max(r_min, float(max_turn_radius_m or 0.0))
        for i in range(n_legs - 1):
            theta = sg.wrap_angle(heads[i + 1] - heads[i])
            if r_min <= 0 or abs(theta) < _EPS or abs(theta) > MAX_ARC_TURN_RAD:
                continue
            half_tan = math.tan(abs(theta) / 2)
            room_in = lengths[i] if i == 0 else lengths[i] / 2
            room_out = lengths[i + 1] if i + 1 == n_legs - 1 else lengths[i + 1] / 2
            vx, vy = pts[i + 1]
            for R in _radii(min(r_max, min(room_in, room_out) / half_tan), r_min):
                d = R * half_tan
                ax = vx - d * math.cos(heads[i])
                ay = vy - d * math.sin(heads[i])
                lim = arc_limits_for(R) if arc_limits_for else limits
                candidate = sg.arc(ax, ay, heads[i], math.copysign(1.0 / R, theta),
                                   R * abs(theta), lim)
                if arc_ok(candidate):
                    cut[i], arcs[i] = d, candidate
                    break
        for i in range(n_legs):
            turn_to(heads[i])
            # the line ends where the next arc starts (or at the vertex)
            ex = pts[i + 1][0] - cut[i] * math.cos(heads[i])
            ey = pts[i + 1][1] - cut[i] * math.sin(heads[i])
            length = (ex - x) * math.cos(psi) + (ey - y) * math.sin(psi)
            if length > _EPS:
                out.append(sg.line(x, y, psi, length, limits))
                x, y = x + length * math.cos(psi), y + length * math.sin(psi)  # its end
            if arcs[i] is not None:
                a = arcs[i]
                out.append(sg.arc(x, y, psi, a.curvature, a.length, sg.SegmentLimits(
                    a.max_speed, a.max_spin, a.max_accel, a.max_decel)))
                x, y, psi = sg.end_pose(out[-1])
    if goal_psi is not None:
        turn_to(float(goal_psi))
    if not out:  # already there: a zero turn keeps the path non-empty for the crawler
        out.append(sg.spin(x, y, psi, 0.0, limits))
    return sg.validate(out)
