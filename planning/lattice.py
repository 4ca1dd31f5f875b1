"""Footprint-aware search over (cell, heading): the planner's way through tight places.

The centre search (``grid_search``) plans for a disk the size of the inscribed radius and
the fitted path is checked with the real footprint afterwards. Where the robot is much
longer than it is wide that is not enough: before a door or between slalom boxes the
robot has to turn where there is room and then drive through straight, and no centre path
pulled tight past a corner does that. Here the robot is a rectangle (any convex
footprint) at 16 headings, the directions of the 16-neighbourhood. A state is a cell and a
heading; it may drive one lattice step along its heading where the footprint fits, or
spin to a neighbouring heading where the footprint's sweep fits. The collision masks are
the obstacles (the footprint policy's: the C-space's inflation undone) dilated
by the footprint at each heading, and by its sweep between neighbouring headings, grown
by half a cell's diagonal so a cell-centre lattice stays conservative. Costs are metres,
with a spin counted as the distance the robot could have driven in the time it takes.

The result is a jagged lattice path; :func:`shortcut` pulls it straight with the exact
footprint check of :class:`~planning.footprint.FootprintPolicy`, so what leaves here
passes the same test as every other path.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numba as nb
import numpy as np

from optctl.core.messages import CSpaceGrid
from planning.footprint import FootprintPolicy, padded
from planning.grid_search import heap_grow, heap_pop, heap_push

#: lattice directions (dx, dy) in cells, counter-clockwise from +x
DIRECTIONS = np.array([(1, 0), (2, 1), (1, 1), (1, 2), (0, 1), (-1, 2), (-1, 1), (-2, 1),
                       (-1, 0), (-2, -1), (-1, -1), (-1, -2), (0, -1), (1, -2), (1, -1),
                       (2, -1)], dtype=np.int64)
HEADINGS = np.arctan2(DIRECTIONS[:, 1], DIRECTIONS[:, 0])
#: footprints drawn per spin step to cover its sweep
SPIN_SUBSTEPS = 8


def _kernel(polygons: list[np.ndarray], res: float) -> tuple[np.ndarray, tuple[int, int]]:
    """uint8 structuring element of cells whose centre lies in any polygon (cell units
    about the robot's cell), and the anchor (the robot's cell) for ``cv2.dilate``."""
    reach = max(float(np.max(np.abs(p))) for p in polygons) / res
    k = int(math.ceil(reach)) + 1
    image = np.zeros((2 * k + 1, 2 * k + 1), dtype=np.uint8)
    shift = 4
    for poly in polygons:
        pts = poly / res + k  # pixel (i, j) has its centre at integer (j, i) here
        cv2.fillPoly(image, [np.round(pts * (1 << shift)).astype(np.int32)], 1,
                     lineType=cv2.LINE_8, shift=shift)
    return image, (k, k)


def _rotated(polygon: np.ndarray, psi: float) -> np.ndarray:
    c, s = math.cos(psi), math.sin(psi)
    return polygon @ np.array([[c, s], [-s, c]])


@dataclass(frozen=True)
class LatticeMasks:
    """Where the footprint fits: ``pose_free[k]`` at heading k, ``spin_free[k]`` for a
    spin between headings k and k+1 (uint8, 1 = fits), on a grid of ``resolution_m``."""

    pose_free: np.ndarray  # (16, rows, cols)
    spin_free: np.ndarray  # (16, rows, cols)
    resolution_m: float
    origin_x: float
    origin_y: float


def lattice_masks(obstacles: np.ndarray, resolution_m: float, origin_x: float,
                  origin_y: float, footprint: np.ndarray) -> LatticeMasks:
    """Collision masks of ``footprint`` (polygon in base_link, metres) on an obstacle mask."""
    grow = 0.5 * math.sqrt(2.0) * resolution_m
    body = padded(np.asarray(footprint, dtype=float), grow)
    src = np.ascontiguousarray(obstacles.astype(np.uint8))
    n = len(HEADINGS)
    pose_free = np.empty((n,) + src.shape, dtype=np.uint8)
    spin_free = np.empty_like(pose_free)
    for k in range(n):
        a, b = HEADINGS[k], HEADINGS[(k + 1) % n]
        turn = math.remainder(b - a, 2 * math.pi)
        for out, angles in ((pose_free, [a]),
                            (spin_free, a + turn * np.linspace(0, 1, SPIN_SUBSTEPS + 1))):
            kernel, anchor = _kernel([_rotated(body, t) for t in angles], resolution_m)
            hit = cv2.dilate(src, kernel, anchor=anchor, borderType=cv2.BORDER_CONSTANT,
                             borderValue=0)
            # dilate reads src at x + offset - anchor; the footprint reaches x + offset
            out[k] = hit == 0
    return LatticeMasks(pose_free, spin_free, resolution_m, origin_x, origin_y)


@nb.njit(cache=True, nogil=True)
def _search(pose_free, spin_free, w, step_cost, dirs, spin_cost, starts, goal_r, goal_c,
            h_weight, max_expansions):
    """A* over (heading, row, col) states; the state path (goal first) or an empty one.

    A step along heading k into cell b costs ``step_cost[k] * w[b]`` (cells), a spin from
    k to k+1 (or back) ``spin_cost[k]``; states reached first from ``starts`` (k, r, c).
    """
    n_head, rows, cols = pose_free.shape
    size_all = n_head * rows * cols
    g = np.full(size_all, np.inf)
    parent = np.full(size_all, -1, dtype=np.int64)
    hf = np.empty(1024)
    hg = np.empty(1024)
    hn = np.empty(1024, dtype=np.int64)
    size = 0
    for i in range(len(starts)):
        k, r, c = starts[i, 0], starts[i, 1], starts[i, 2]
        s = (k * rows + r) * cols + c
        g[s] = 0.0
        h = h_weight * math.hypot(r - goal_r, c - goal_c)
        if size == len(hf):
            hf, hg, hn = heap_grow(hf, hg, hn, size)
        heap_push(hf, hg, hn, size, h, 0.0, s)
        size += 1
    expansions = 0
    found = -1
    while size > 0 and expansions < max_expansions:
        s = hn[0]
        gs = hg[0]
        size -= 1
        heap_pop(hf, hg, hn, size)
        if gs > g[s]:
            continue
        expansions += 1
        k = s // (rows * cols)
        r = (s // cols) % rows
        c = s % cols
        if r == goal_r and c == goal_c:
            found = s
            break
        for move in range(3):
            if move == 0:  # one lattice step ahead
                nk, nr, nc = k, r + dirs[k, 1], c + dirs[k, 0]
                if nr < 0 or nc < 0 or nr >= rows or nc >= cols or pose_free[k, nr, nc] == 0:
                    continue
                cost = step_cost[k] * w[nr, nc]
            elif move == 1:  # spin counter-clockwise
                if spin_free[k, r, c] == 0:
                    continue
                nk, nr, nc = (k + 1) % n_head, r, c
                cost = spin_cost[k]
            else:  # spin clockwise
                nk = (k - 1) % n_head
                if spin_free[nk, r, c] == 0:
                    continue
                nr, nc = r, c
                cost = spin_cost[nk]
            ns = (nk * rows + nr) * cols + nc
            ng = gs + cost
            if ng < g[ns]:
                g[ns] = ng
                parent[ns] = s
                if size == len(hf):
                    hf, hg, hn = heap_grow(hf, hg, hn, size)
                heap_push(hf, hg, hn, size, ng + h_weight * math.hypot(nr - goal_r, nc - goal_c),
                      ng, ns)
                size += 1
    if found < 0:
        return np.empty(0, dtype=np.int64)
    length = 1
    s = found
    while parent[s] >= 0:
        s = parent[s]
        length += 1
    out = np.empty(length, dtype=np.int64)
    s = found
    for i in range(length):
        out[i] = s
        s = parent[s]
    return out


def _pooled(a: np.ndarray, factor: int) -> np.ndarray:
    """Max over ``factor`` x ``factor`` blocks (the edge blocks padded with the edge)."""
    if factor == 1:
        return a
    rows, cols = a.shape
    a = np.pad(a, ((0, -rows % factor), (0, -cols % factor)), mode="edge")
    return np.maximum.reduce([a[i::factor, j::factor] for i in range(factor)
                              for j in range(factor)])


class LatticeSearch:
    """Heading-lattice search on one C-space map at a time (masks cached per map).

    ``footprint`` is the polygon as checked (padded for pose error); the search runs on a
    grid of about ``resolution_m`` (the map's cells pooled), which keeps a 40 m map's
    16 headings near ten million states at most. ``spin_penalty_m`` is added to every
    spin step for the stop and restart a spin costs.
    """

    def __init__(self, policy: FootprintPolicy, max_speed_mps: float, max_spin_radps: float,
                 resolution_m: float = 0.1, spin_penalty_m: float = 0.3,
                 heuristic_weight: float = 1.5, max_expansions: int = 4_000_000):
        self.policy = policy
        self.footprint = policy.footprint
        self.max_speed_mps = float(max_speed_mps)
        self.max_spin_radps = float(max_spin_radps)
        self.resolution_m = float(resolution_m)
        self.spin_penalty_m = float(spin_penalty_m)
        self.heuristic_weight = float(heuristic_weight)
        self.max_expansions = int(max_expansions)
        self._cache: tuple[CSpaceGrid, LatticeMasks, np.ndarray, np.ndarray] | None = None
        self._levels: dict[int, LatticeMasks] = {}  # masks of the padding ladder, this map

    def masks(self, grid: CSpaceGrid, w: np.ndarray) -> tuple[LatticeMasks, np.ndarray]:
        """The lattice's masks and step weights for ``grid`` (``w``: the planner's step
        multipliers, inf where the centre may not go)."""
        if self._cache is None or self._cache[0] is not grid:
            factor = max(1, int(round(self.resolution_m / grid.resolution_m)))
            obstacles = _pooled(self.policy.obstacles(grid), factor)
            res = grid.resolution_m * factor
            masks = lattice_masks(obstacles, res, grid.origin_x, grid.origin_y,
                                  self.footprint)
            finite = np.where(np.isfinite(w), w, np.float32(np.nan))
            worst = float(np.nanmax(finite)) if np.isfinite(finite).any() else 1.0
            weights = _pooled(np.nan_to_num(finite, nan=worst), factor).astype(np.float64)
            self._cache = (grid, masks, np.ascontiguousarray(weights), obstacles)
            self._levels = {0: masks}
        return self._cache[1], self._cache[2]

    def _level_masks(self, level: int) -> LatticeMasks:
        """The masks of the policy's padding ``level`` on the current map."""
        if level not in self._levels:
            masks = self._levels[0]
            self._levels[level] = lattice_masks(self._cache[3], masks.resolution_m,
                                                masks.origin_x, masks.origin_y,
                                                self.policy.ladder[level])
        return self._levels[level]

    def _escape(self, masks: LatticeMasks, starts: np.ndarray, row: int, col: int
                ) -> LatticeMasks:
        """The policy's escape rule on the lattice: where the padded footprint does not fit
        at the start, the masks of the most padding that does (the bare body's if none)
        apply within ``escape_m`` of it."""
        levels = range(1, len(self.policy.ladder))
        level = next((k for k in levels if self._level_masks(k).pose_free[
            starts[:, 0], row, col].any()), levels[-1])
        near_masks = self._level_masks(level)
        n = int(math.ceil(self.policy.escape_m / masks.resolution_m))
        _, rows, cols = masks.pose_free.shape
        r0, r1, c0, c1 = max(0, row - n), min(rows, row + n + 1), max(0, col - n), min(
            cols, col + n + 1)
        rr, cc = np.mgrid[r0:r1, c0:c1]
        near = (np.hypot(rr - row, cc - col) <= n).astype(np.uint8)
        out = []
        for padded_free, near_free in ((masks.pose_free, near_masks.pose_free),
                                       (masks.spin_free, near_masks.spin_free)):
            merged = padded_free.copy()
            merged[:, r0:r1, c0:c1] |= near_free[:, r0:r1, c0:c1] & near
            out.append(merged)
        return LatticeMasks(out[0], out[1], masks.resolution_m, masks.origin_x,
                            masks.origin_y)

    def search(self, grid: CSpaceGrid, w: np.ndarray, start: tuple[float, float, float],
               goal_xy: tuple[float, float]) -> np.ndarray | None:
        """World poses (N, 3) of the lattice path's states from ``start`` to the goal's
        cell (first and last replaced by the true start and goal), or None."""
        masks, weights = self.masks(grid, w)
        res = masks.resolution_m
        n_head, rows, cols = masks.pose_free.shape

        def cell(x, y):
            return int((y - masks.origin_y) // res), int((x - masks.origin_x) // res)

        sr, sc = cell(start[0], start[1])
        gr, gc = cell(*goal_xy)
        if not (0 <= sr < rows and 0 <= sc < cols and 0 <= gr < rows and 0 <= gc < cols):
            return None
        if not masks.pose_free[:, gr, gc].any():
            return None
        # the two lattice headings either side of the start's (the robot is there already)
        offset = np.remainder(HEADINGS - start[2] + math.pi, 2 * math.pi) - math.pi
        ahead = np.argmin(np.where(offset >= 0, offset, np.inf))
        behind = np.argmax(np.where(offset <= 0, offset, -np.inf))
        starts = np.array([(k, sr, sc) for k in {int(ahead), int(behind)}], dtype=np.int64)
        if len(self.policy.ladder) > 1 and not masks.pose_free[starts[:, 0], sr, sc].any():
            masks = self._escape(masks, starts, sr, sc)
        step_cost = np.hypot(DIRECTIONS[:, 0], DIRECTIONS[:, 1]).astype(np.float64)
        turns = np.abs(np.remainder(np.roll(HEADINGS, -1) - HEADINGS + math.pi, 2 * math.pi)
                       - math.pi)
        spin_cost = (turns / self.max_spin_radps * self.max_speed_mps
                     + self.spin_penalty_m) / res
        states = _search(masks.pose_free, masks.spin_free, weights, step_cost, DIRECTIONS,
                         spin_cost, starts, gr, gc, self.heuristic_weight,
                         self.max_expansions)
        if len(states) == 0:
            return None
        states = states[::-1]
        k = states // (rows * cols)
        r = (states // cols) % rows
        c = states % cols
        poses = np.column_stack([(c + 0.5) * res + masks.origin_x,
                                 (r + 0.5) * res + masks.origin_y, HEADINGS[k]])
        poses[0, :2] = start[:2]
        poses[-1, :2] = goal_xy
        return poses


def corners(poses: np.ndarray) -> np.ndarray:
    """(M, 2) points of a lattice path: its start, every place it spins, its end."""
    turn = np.flatnonzero(np.diff(poses[:, 2]) != 0)
    keep = np.unique(np.concatenate([[0], turn, [len(poses) - 1]]))
    return poses[keep, :2]


def shortcut(points: np.ndarray, start_psi: float,
             fits: Callable[[tuple[float, float, float], tuple[float, float], bool], bool]
             ) -> np.ndarray | None:
    """Greedy any-angle pull of a path's ``points``: from each kept point, the furthest
    later one that ``fits((x, y, psi), (x1, y1), from_start)`` (spin there, then drive
    straight) accepts. None if even the next point does not fit."""
    out = [points[0]]
    i, psi = 0, float(start_psi)
    last = len(points) - 1
    while i < last:
        for j in range(last, i, -1):
            if fits((float(points[i][0]), float(points[i][1]), psi),
                    (float(points[j][0]), float(points[j][1])), i == 0):
                break
        else:
            return None
        d = points[j] - points[i]
        if np.hypot(*d) > 1e-9:
            psi = math.atan2(d[1], d[0])
        out.append(points[j])
        i = j
    return np.array(out)
