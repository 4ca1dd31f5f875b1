"""The robot's real footprint against a C-space map, without counting the inflation twice.

A C-space map is lethal wherever an obstacle is within the inscribed radius r of a cell, so
testing the footprint polygon's own points against lethal cells would keep the robot r
further from everything than it needs (a 0.6 m wide robot could not pass a 1.2 m door).
The checker undoes the inflation instead: an obstacle cell is a lethal cell whose whole
disk of radius r (less half a cell, for the maps' rounding) is lethal — the true occupancy
to within a cell, with gaps too narrow for the robot's width left filled (conservative).
A spin on the spot where a motion starts also takes a lethal cell no sensor has seen
(``CSpaceGrid.UNSEEN``) as an obstacle: it sweeps the body's corners through the ring around
it that no sensor looks at, and beside a wall face the corner no sensor looked at may be
solid.
The polygon's points are tested against those, evaluated lazily under the samples only, so
a check costs in proportion to the path, not the map.

:class:`FootprintPolicy` is the one place that decides whether the body fits: the lethal
threshold, what unknown cells cost, the padding and the escape rule (a robot already inside
its padding may leave, not get closer) are decided here for every consumer of the maps.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import cv2
import numba as nb
import numpy as np

from optctl.core.config import param
from optctl.core.geometry import travelled_m
from optctl.core.messages import CSpaceGrid, PathSegment, SegType
from planning import segments as sg
from planning.grid_search import disk_offsets, footprint_hits

#: a guard rollout travelling less than this (what a pose estimate at rest reads as
#: speed, braked) is a spin in place
SPIN_IN_PLACE_M = 0.01


def padded(polygon: Sequence[tuple[float, float]], pad_m: float) -> np.ndarray:
    """A convex polygon with every edge moved ``pad_m`` outward (corners stay sharp)."""
    points = np.asarray(polygon, dtype=float)
    if pad_m <= 0:
        return points
    area2 = np.sum(points[:, 0] * np.roll(points[:, 1], -1)
                   - np.roll(points[:, 0], -1) * points[:, 1])
    edges = np.roll(points, -1, axis=0) - points
    normals = np.column_stack((edges[:, 1], -edges[:, 0])) * (1.0 if area2 > 0 else -1.0)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    out = np.empty_like(points)
    for i in range(len(points)):  # vertex i joins edge i-1 and edge i
        n0, n1 = normals[i - 1], normals[i]
        out[i] = points[i] + pad_m * (n0 + n1) / (1.0 + float(n0 @ n1))
    return out


@dataclass(frozen=True)
class FootprintPolicyParams:
    """How the C-space maps are read by every footprint check (config section
    ``footprint``); the padding itself is the robot's ``footprint_padding_m``."""

    lethal_cost: int = param(99, lo=1, hi=100,
                             doc="C-space cost from which a cell is lethal: the robot's "
                                 "centre may not enter it, its body may not touch the "
                                 "obstacles behind it (the mappers write 100 within the "
                                 "inscribed radius of an obstacle, 99 where no sensor has "
                                 "seen such a cell: a spin where the robot stands takes "
                                 "that as an obstacle)")
    unknown_cost: int = param(0, lo=0, hi=100,
                              doc="what an unknown cell costs: 0 free, lethal_cost or more "
                                  "an obstacle, between a cost the planner avoids")
    escape_m: float = param(1.0, lo=0.0, hi=100.0,
                            doc="a robot whose padded footprint already touches may drive "
                                "this far with the most padding that fits where it is (its "
                                "bare body touching: if it gets clear within this and stays "
                                "clear); beyond, the full padding applies again")
    padding_steps: int = param(1, lo=1, hi=100,
                               doc="padding levels of the escape rule in path checks, from "
                                   "robot.footprint_padding_m down to the bare body (1: "
                                   "the padded body, else the bare one)")
    point_margin_m: float = param(0.05, lo=0.0, hi=1.0,
                                  doc="clearance the bare body keeps from raw sensor points "
                                      "(the collision guard's scan and sonar returns): the "
                                      "motion between a reading and the command it judges, "
                                      "and range noise; the padding does not apply, the "
                                      "points are measured from the robot, not placed on a "
                                      "map by the estimate")


class _Body:
    """One polygon's sample points per map resolution, as the kernel takes them."""

    def __init__(self, polygon: np.ndarray, inscribed_radius_m: float):
        self.polygon = polygon
        self.inscribed_radius_m = inscribed_radius_m
        self._per_resolution: dict[float, tuple[np.ndarray, ...]] = {}

    def samples(self, res: float) -> tuple[np.ndarray, ...]:
        """Perimeter at a cell (the obstacles are whole cells), its front (edges facing
        +x), the polygon at half a cell, and the disk of offsets that undoes the inflation."""
        if res not in self._per_resolution:
            poly = self.polygon
            ccw = np.sum(poly[:, 0] * np.roll(poly[:, 1], -1)
                         - np.roll(poly[:, 0], -1) * poly[:, 1]) > 0
            edges, front = [], []
            for a, b in zip(poly, np.roll(poly, -1, axis=0), strict=True):
                n = max(1, int(np.ceil(np.linalg.norm(b - a) / res)))
                pts = a + (np.arange(n + 1)[:, None] / n) * (b - a)  # both corners
                edges.append(pts[:-1])
                outward_x = (b[1] - a[1]) if ccw else (a[1] - b[1])
                if outward_x > 1e-12:
                    front.append(pts)
            self._per_resolution[res] = (
                np.concatenate(edges), np.concatenate(front) if front else np.zeros((0, 2)),
                footprint_samples(poly, res / 2),
                disk_offsets(self.inscribed_radius_m / res - 0.5))
        return self._per_resolution[res]


class FootprintPolicy:
    """The one place that decides whether the body fits: footprint checks of poses and
    paths against the fused C-space map, for the planner, the lattice, the speed profiler
    and the collision guard alike.

    It holds the lethal threshold and the cost of unknown cells (:class:`FootprintPolicyParams`),
    the padded footprint (``robot.footprint_padding_m``: what the pose estimate may be off
    by) with its ladder of ever less padding down to the bare body, and the escape rule
    (:meth:`hits`): a robot already inside its padding may leave, but not get closer.
    """

    @classmethod
    def for_rollouts(cls, profile, params: FootprintPolicyParams = FootprintPolicyParams(),
                     padding_steps: int = 4) -> FootprintPolicy:
        """The policy for judging a command's short rollout (the collision guard): inside
        its padding the robot keeps, along the whole rollout, the most of it that fits
        where it is, in ``padding_steps`` levels."""
        return cls(profile, replace(params, padding_steps=padding_steps, escape_m=math.inf),
                   touching_may_leave=True)

    def __init__(self, profile, params: FootprintPolicyParams = FootprintPolicyParams(), *,
                 touching_may_leave: bool = False):
        self.params = params
        #: a robot whose bare body touches may take a way out (the guard, judging a held
        #: command); path checks leave it where it is, for the guard and a replan
        self.touching_may_leave = touching_may_leave
        self.lethal_cost = int(params.lethal_cost)
        self.unknown_cost = int(params.unknown_cost)
        self.unknown_is_free = self.unknown_cost < self.lethal_cost
        self.escape_m = float(params.escape_m)
        self.inscribed_radius_m = float(profile.inscribed_radius_m)
        pad = profile.footprint_padding_m
        steps = params.padding_steps if pad > 0 else 0
        #: the footprint padded by all, then ever less, down to the bare body
        self.ladder = tuple(padded(profile.footprint, pad * k / steps) if steps else
                            np.asarray(profile.footprint, dtype=float)
                            for k in range(steps, -1, -1))
        self._bodies = [_Body(p, self.inscribed_radius_m) for p in self.ladder]
        self.footprint = self.ladder[0]  # as checked
        self.bare = self.ladder[-1]
        #: the body raw sensor points may not enter (:meth:`point_hits`)
        self.point_body = padded(self.bare, params.point_margin_m)
        self.point_reach_m = float(np.max(np.hypot(*self.point_body.T)))
        self.circumscribed_radius_m = float(np.max(np.hypot(*self.footprint.T)))
        self._grid: tuple[CSpaceGrid, np.ndarray, np.ndarray] | None = None
        self._obstacles: tuple[CSpaceGrid, np.ndarray] | None = None

    # -- the maps as the policy reads them ------------------------------------------------
    def lethal(self, grid: CSpaceGrid) -> np.ndarray:
        """uint8 mask of the cells the robot's centre may not enter; cached per map."""
        if self._grid is None or self._grid[0] is not grid:
            cells = grid.cells.astype(np.int16)
            mask = (cells >= self.lethal_cost).view(np.uint8)
            if not self.unknown_is_free:
                mask |= cells < 0
            mask[cells == CSpaceGrid.UNSEEN] = 2  # an obstacle to a spin (footprint_hits)
            self._grid = (grid, np.ascontiguousarray(mask),
                          np.zeros(mask.shape, dtype=np.int8))
        return self._grid[1]

    def obstacles(self, grid: CSpaceGrid) -> np.ndarray:
        """Boolean obstacles behind the map, the whole grid at once (the lethal cells whose
        whole inflation disk is lethal, off the map counting as lethal): what :meth:`hits`
        evaluates lazily under the footprint; cached per map."""
        if self._obstacles is None or self._obstacles[0] is not grid:
            disk = self._bodies[0].samples(grid.resolution_m)[3]
            k = int(np.max(np.abs(disk))) if len(disk) else 0
            kernel = np.zeros((2 * k + 1, 2 * k + 1), dtype=np.uint8)
            kernel[disk[:, 0] + k, disk[:, 1] + k] = 1
            self._obstacles = (grid, cv2.erode(self.lethal(grid), kernel,
                                               borderType=cv2.BORDER_CONSTANT,
                                               borderValue=1) > 0)
        return self._obstacles[1]

    def cost_weights(self, grid: CSpaceGrid, cost_weight: float) -> np.ndarray:
        """Step-cost multipliers of the map's cells (float32, inf where the centre may not
        go): 1 + cost_weight·cost/100 below the lethal cost, unknown at ``unknown_cost``."""
        lut = np.full(256, np.inf, dtype=np.float32)
        costs = np.arange(self.lethal_cost)
        lut[costs] = 1.0 + cost_weight * costs / 100.0
        lut[255] = lut[self.unknown_cost] if self.unknown_is_free else np.inf  # -1 as uint8
        return lut[grid.cells.view(np.uint8)]

    # -- checks ---------------------------------------------------------------------------
    def body_hits(self, grid: CSpaceGrid, poses: np.ndarray, level: int = 0,
                  first_only: bool = False, forward: np.ndarray | None = None,
                  from_robot: bool = False) -> np.ndarray:
        """Per pose (N, 3) of a continuous motion: does the footprint of ``level`` (0 the
        padded one, -1 the bare body) meet an obstacle? No escape rule.

        The whole polygon is tested at the first pose, the perimeter at the others (an
        obstacle can only enter a moving footprint through its edge), so consecutive poses
        must be close (half a cell); ``forward[i]`` True says pose i follows from pose i-1
        by driving straight ahead, which needs only the front edges. With ``first_only``
        the scan stops at the first hit. ``from_robot``: the first pose is where the robot
        stands, and a spin there does not sweep the body into cells no sensor has seen.
        """
        poses = np.ascontiguousarray(np.atleast_2d(poses), dtype=np.float64)
        if len(poses) == 0:
            return np.zeros(0, dtype=bool)
        forward = (np.zeros(len(poses), dtype=bool) if forward is None
                   else np.ascontiguousarray(forward, bool))
        perimeter, front, polygon, disk = self._bodies[level].samples(grid.resolution_m)
        lethal = self.lethal(grid)  # one lethal mask and memo per map, whichever body
        return footprint_hits(lethal, self._grid[2], grid.origin_x, grid.origin_y,
                              grid.resolution_m, poses, forward, perimeter, front, polygon,
                              disk, first_only, from_robot)

    def fitting_level(self, grid: CSpaceGrid, poses) -> int | None:
        """The most padding of the ladder whose whole footprint fits at ``poses`` (one
        pose, or (N, 3) all of them; 0: the full padding), or None when even the bare body
        touches."""
        poses = np.ascontiguousarray(np.atleast_2d(np.asarray(poses, dtype=float))[:, :3])
        for level in range(len(self._bodies)):
            if not self.body_hits(grid, poses, level, first_only=True).any():
                return level
        return None

    def hits(self, grid: CSpaceGrid, poses: np.ndarray, first_only: bool = False,
             forward: np.ndarray | None = None, from_robot: bool = False) -> np.ndarray:
        """Per pose (N, 3) of a continuous motion: does the padded footprint meet an
        obstacle? (See :meth:`body_hits` for the poses and ``forward``.)

        ``from_robot`` says the motion starts where the robot is, and brings in the escape
        rule where the padded footprint already touches there, or in the spin on the spot
        the motion begins with (a path's first spin, or a guard rollout that never leaves
        the spot): the padding cannot be kept, but the robot may not get closer. For
        the first ``escape_m`` of the motion the footprint with the most padding that fits
        at the start must fit; if even the bare body touches, the motion is blocked where it
        is, unless the policy lets a touching robot leave (``touching_may_leave``, the
        guard's): then it may go if it gets the bare body clear within ``escape_m`` and
        keeps it clear. Beyond
        ``escape_m`` the full padding applies again.
        """
        poses = np.ascontiguousarray(np.atleast_2d(poses), dtype=np.float64)
        forward = (np.zeros(len(poses), dtype=bool) if forward is None
                   else np.ascontiguousarray(forward, bool))
        out = self.body_hits(grid, poses, 0, first_only, forward, from_robot)
        if not (from_robot and len(self._bodies) > 1 and out.any()):
            return out  # nothing touches (the common case): no escape to work out
        travelled = travelled_m(poses)
        # where the robot is: its pose and the spin it may begin with there (a padded body
        # that fits only at the one heading it stands at must still turn). For a path (a
        # bounded escape) that is the spin the path begins with; an unbounded escape (the
        # guard's rollouts) takes only a rollout that never leaves the spot (a spin from
        # rest, as the path's): a turn within a motion that travels must not shrink the
        # padding for the whole rollout
        if math.isfinite(self.escape_m):
            pivot = int(np.searchsorted(travelled, 1e-9, side="right"))
        else:
            pivot = len(poses) if travelled[-1] <= SPIN_IN_PLACE_M else 1
        if not out[:pivot].any():
            return out
        n = int(np.searchsorted(travelled, self.escape_m, side="right"))
        level = self.fitting_level(grid, poses[:pivot])
        out = np.zeros(len(poses), dtype=bool)
        if level is not None:
            out[:n] = self.body_hits(grid, poses[:n], level, first_only, forward[:n], True)
        elif not self.touching_may_leave:
            out[:n] = True  # the bare body touches: blocked where it is
        else:  # touching: out of contact within escape_m, then clear to its end
            touches = self.body_hits(grid, poses[:n], -1, from_robot=True)
            clear = int(np.argmin(touches))
            if touches[clear:].any() or self.body_hits(grid, poses[n - 1:n], -1)[0]:
                out[:n] = True  # no way out: blocked where it is
        return self._beyond(grid, poses, forward, n, out, first_only)

    def _beyond(self, grid, poses, forward, n, out, first_only) -> np.ndarray:
        """``out`` with poses ``n:`` (past the escape) tested with the full padding."""
        if n < len(poses) and not (first_only and out[:n].any()):
            rest = forward[n:].copy()
            rest[0] = False  # the whole polygon where the padding applies again
            out[n:] = self.body_hits(grid, poses[n:], 0, first_only, rest)
        return out

    def point_hits(self, points: np.ndarray, poses: np.ndarray, first_only: bool = False,
                   from_robot: bool = False) -> np.ndarray:
        """Per pose (N, 3): is a raw sensor point (M, 2, map frame) inside the bare body
        grown by ``point_margin_m`` (:attr:`point_body`)? Consecutive poses within a few
        centimetres, as for :meth:`body_hits`.

        ``from_robot``: a robot that close to a point already (pushed, or the point came
        to it) is blocked where it is, unless the policy lets a touching robot leave: then
        it may go if it gets clear and keeps clear."""
        poses = np.ascontiguousarray(np.atleast_2d(poses), dtype=np.float64)
        points = np.ascontiguousarray(points, dtype=np.float64)
        out = np.zeros(len(poses), dtype=bool)
        if len(points) and len(poses):
            _point_hits(poses, points, self.point_body, self.point_reach_m, first_only, out)
        if not (from_robot and len(out) and out[0]):
            return out
        if first_only:  # the scan stopped at pose 0: the way out needs every pose
            _point_hits(poses, points, self.point_body, self.point_reach_m, False, out)
        clear = int(np.argmin(out))
        if self.touching_may_leave and not out[clear:].any():
            return np.zeros(len(poses), dtype=bool)
        out[:] = True  # no way out: blocked where it is
        return out

    def blocked_at(self, grid: CSpaceGrid, segments: Sequence[PathSegment],
                   first_only: bool = False, from_robot: bool = False
                   ) -> tuple[np.ndarray, np.ndarray]:
        """Hit mask and poses of a path sampled at half a cell (spins at the corners);
        ``from_robot``: the path starts where the robot is (see :meth:`hits`)."""
        poses, index = sg.sample_path(segments, grid.resolution_m / 2,
                                      radius_m=max(self.circumscribed_radius_m, 1e-3))
        lines = np.array([seg.seg_type == SegType.LINE for seg in segments], dtype=bool)
        # the motion from pose k-1 to pose k is along segment index[k] (shared ends are
        # kept once), so it is straight ahead wherever that segment is a line
        forward = np.zeros(len(poses), dtype=bool)
        forward[1:] = lines[index[1:]]
        return self.hits(grid, poses, first_only, forward, from_robot), poses

    def first_blocked_m(self, grid: CSpaceGrid, segments: Sequence[PathSegment]) -> float:
        """Metres along a path from the robot (spins counted at their pivot) to the first
        collision."""
        if not segments:
            return math.inf
        bad, poses = self.blocked_at(grid, segments, first_only=True, from_robot=True)
        if not bad.any():
            return math.inf
        i = int(np.argmax(bad))
        return float(np.sum(np.hypot(*np.diff(poses[:i + 1, :2], axis=0).T)))


def footprint_samples(footprint: Sequence[tuple[float, float]], spacing_m: float) -> np.ndarray:
    """Points covering the polygon (perimeter and interior) at most ``spacing_m`` apart."""
    polygon = np.asarray(footprint, dtype=float)
    points = []
    for a, b in zip(polygon, np.roll(polygon, -1, axis=0), strict=True):
        n = max(1, int(np.ceil(np.linalg.norm(b - a) / spacing_m)))
        t = np.arange(n)[:, None] / n
        points.append(a + t * (b - a))
    lo, hi = polygon.min(axis=0), polygon.max(axis=0)
    gx = np.arange(lo[0], hi[0] + 1e-9, spacing_m)
    gy = np.arange(lo[1], hi[1] + 1e-9, spacing_m)
    grid = np.stack(np.meshgrid(gx, gy), axis=-1).reshape(-1, 2)
    points.append(grid[_inside(polygon, grid)])
    return np.concatenate(points)


@nb.njit(cache=True, nogil=True)
def _point_hits(poses, points, polygon, reach, first_only, out):
    """``out[i]``: a point inside ``polygon`` (body frame, even-odd rule) placed at pose i;
    points further than ``reach`` from the pose are skipped."""
    corners = polygon.shape[0]
    for i in range(poses.shape[0]):
        x, y, psi = poses[i, 0], poses[i, 1], poses[i, 2]
        c, s = math.cos(psi), math.sin(psi)
        for j in range(points.shape[0]):
            dx, dy = points[j, 0] - x, points[j, 1] - y
            if dx * dx + dy * dy > reach * reach:
                continue
            bx, by = c * dx + s * dy, -s * dx + c * dy
            inside = False
            for k in range(corners):
                ax, ay = polygon[k, 0], polygon[k, 1]
                qx, qy = polygon[(k + 1) % corners, 0], polygon[(k + 1) % corners, 1]
                if (ay > by) != (qy > by) and bx < ax + (by - ay) * (qx - ax) / (qy - ay):
                    inside = not inside
            if inside:
                out[i] = True
                break
        if out[i] and first_only:
            return


def _inside(polygon: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Even-odd rule, vectorised over points."""
    x, y = points[:, 0:1], points[:, 1:2]
    ax, ay = polygon[:, 0], polygon[:, 1]
    bx, by = np.roll(ax, -1), np.roll(ay, -1)
    crosses = (ay > y) != (by > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        x_at = ax + (y - ay) * (bx - ax) / (by - ay)
    return np.count_nonzero(crosses & (x < x_at), axis=1) % 2 == 1
