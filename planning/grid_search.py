"""Any-angle grid search: 8-connected A* (no corner cutting), then line-of-sight pulling.

Why this engine: A* on the octile grid is optimal for the MovingAI semantics, and pulling
the string through exact line-of-sight checks can only shorten it (triangle inequality), so
the any-angle result is never longer than the 8-connected optimum — a guarantee Theta* does
not give. On uniform grids Jump Point Search finds the same optimum with far fewer heap
operations; on the planner's weighted C-space grids it is (weighted) A*, on big maps first
on a 2×2 max-pooled grid. The kernels are numba-compiled (per-cell Python loops are far too
slow on 512×512 maps); ``benchmarks/bench_planning.py`` compares them with pyastar2d (C++).
Footprint checks of paths against C-space maps (:func:`footprint_hits`) live here too.

Grids here are step-cost multipliers ``w`` (float32, shape (rows, cols)): ``inf`` is
blocked, otherwise >= 1 (1 = free; the planner adds the C-space cost fall-off). A step into
cell b costs its length times ``w[b]``. Continuous positions are in cell units, x = col,
y = row, cell (r, c) covering [c, c+1) × [r, r+1), its centre at (c + 0.5, r + 0.5).

Collision semantics of a straight line: it must not touch a blocked cell's closed square
(so passing exactly through a corner shared with a blocked cell is a collision, as a
diagonal grid move past a blocked cell is). Lines passing within ``CORNER_EPS_CELLS`` of a
corner are treated as passing through it, which keeps the check exact for an independent
sampler with a finer step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba as nb
import numpy as np

CORNER_EPS_CELLS = 1e-2
SQRT2 = math.sqrt(2.0)

_DR = np.array([-1, 1, 0, 0, -1, -1, 1, 1], dtype=np.int64)
_DC = np.array([0, 0, -1, 1, -1, 1, -1, 1], dtype=np.int64)


@nb.njit(cache=True, nogil=True)
def heap_push(hf, hg, hn, size, f, g, n):
    """Insert into a binary heap ordered by lower f, then higher g (deeper on ties)."""
    i = size
    while i > 0:
        p = (i - 1) >> 1
        if f < hf[p] or (f == hf[p] and g > hg[p]):
            hf[i] = hf[p]
            hg[i] = hg[p]
            hn[i] = hn[p]
            i = p
        else:
            break
    hf[i] = f
    hg[i] = g
    hn[i] = n


@nb.njit(cache=True, nogil=True)
def heap_pop(hf, hg, hn, size):
    """Drop the root; ``size`` is the size after removal."""
    f, g, n = hf[size], hg[size], hn[size]
    i = 0
    while True:
        c = 2 * i + 1
        if c >= size:
            break
        if c + 1 < size and (hf[c + 1] < hf[c] or (hf[c + 1] == hf[c] and hg[c + 1] > hg[c])):
            c += 1
        if hf[c] < f or (hf[c] == f and hg[c] > g):
            hf[i] = hf[c]
            hg[i] = hg[c]
            hn[i] = hn[c]
            i = c
        else:
            break
    hf[i] = f
    hg[i] = g
    hn[i] = n


@nb.njit(cache=True, nogil=True)
def heap_grow(hf, hg, hn, size):
    cap = 2 * len(hf)
    nf = np.empty(cap)
    ng = np.empty(cap)
    nn = np.empty(cap, dtype=np.int64)
    nf[:size] = hf[:size]
    ng[:size] = hg[:size]
    nn[:size] = hn[:size]
    return nf, ng, nn


@nb.njit(cache=True, nogil=True)
def _octile(r0, c0, r1, c1):
    dr, dc = abs(r0 - r1), abs(c0 - c1)
    return max(dr, dc) + (SQRT2 - 1.0) * min(dr, dc)


@nb.njit(cache=True, nogil=True)
def _astar(w, start, goal, g, parent, stamp, query, h_weight):
    """A* with a lazy binary heap; returns (reached goal, end cell, expansions).

    Workspace arrays hold data for a cell only where ``stamp`` is ``query`` (open) or
    ``-query`` (closed), so nothing is cleared between queries. When the goal is
    unreachable, the end cell is the reached one nearest the goal (Euclidean). A heuristic
    weight > 1 is weighted A*: at most that factor longer, far fewer expansions.
    """
    rows, cols = w.shape
    wf = w.ravel()
    hf = np.empty(4096)
    hg = np.empty(4096)
    hn = np.empty(4096, dtype=np.int64)
    closed = -query
    gr, gc = goal // cols, goal % cols
    stamp[start] = query
    g[start] = 0.0
    parent[start] = -1
    heap_push(hf, hg, hn, 0, 0.0, 0.0, start)
    size = 1
    best, best_d2 = start, 1 << 62
    expanded = 0
    while size > 0:
        cur, gk = hn[0], hg[0]
        size -= 1
        if size > 0:
            heap_pop(hf, hg, hn, size)
        if stamp[cur] == closed or gk > g[cur]:
            continue  # a stale heap entry
        stamp[cur] = closed
        expanded += 1
        if cur == goal:
            return True, cur, expanded
        r = cur // cols
        c = cur - r * cols
        d2 = (r - gr) * (r - gr) + (c - gc) * (c - gc)
        if d2 < best_d2:
            best, best_d2 = cur, d2
        for k in range(8):
            nr, nc = r + _DR[k], c + _DC[k]
            if nr < 0 or nr >= rows or nc < 0 or nc >= cols:
                continue
            nxt = nr * cols + nc
            wn = wf[nxt]
            if not wn < np.inf:
                continue
            if k >= 4:  # diagonal: both orthogonal neighbours must be free (no corner cut)
                if not (wf[r * cols + nc] < np.inf and wf[nr * cols + c] < np.inf):
                    continue
                cand = gk + SQRT2 * wn
            else:
                cand = gk + wn
            s = stamp[nxt]
            if s == closed or (s == query and cand >= g[nxt]):
                continue
            stamp[nxt] = query
            g[nxt] = cand
            parent[nxt] = cur
            if size == len(hf):
                hf, hg, hn = heap_grow(hf, hg, hn, size)
            heap_push(hf, hg, hn, size, cand + h_weight * _octile(nr, nc, gr, gc), cand, nxt)
            size += 1
    return False, best, expanded


@nb.njit(cache=True, nogil=True)
def _free(wf, rows, cols, r, c):
    """Free cell of a padded grid (its border is blocked, so no bounds checks)."""
    return wf[r * cols + c] < np.inf


@nb.njit(cache=True, nogil=True)
def _jump_straight(wf, rows, cols, r, c, dr, dc, goal):
    """Jump Point Search along a row or column (no corner cutting): the next jump point."""
    while True:
        if not _free(wf, rows, cols, r, c):
            return -1
        cur = r * cols + c
        if cur == goal:
            return cur
        if dc != 0:
            if ((_free(wf, rows, cols, r - 1, c) and not _free(wf, rows, cols, r - 1, c - dc))
                    or (_free(wf, rows, cols, r + 1, c)
                        and not _free(wf, rows, cols, r + 1, c - dc))):
                return cur
        elif ((_free(wf, rows, cols, r, c - 1) and not _free(wf, rows, cols, r - dr, c - 1))
              or (_free(wf, rows, cols, r, c + 1) and not _free(wf, rows, cols, r - dr, c + 1))):
            return cur
        r += dr
        c += dc


@nb.njit(cache=True, nogil=True)
def _jump(wf, rows, cols, r, c, dr, dc, goal):
    if dr == 0 or dc == 0:
        return _jump_straight(wf, rows, cols, r, c, dr, dc, goal)
    while True:  # diagonal: a jump point where a straight jump finds one
        if not _free(wf, rows, cols, r, c):
            return -1
        cur = r * cols + c
        if cur == goal:
            return cur
        if (_jump_straight(wf, rows, cols, r, c + dc, 0, dc, goal) >= 0
                or _jump_straight(wf, rows, cols, r + dr, c, dr, 0, goal) >= 0):
            return cur
        if not (_free(wf, rows, cols, r, c + dc) and _free(wf, rows, cols, r + dr, c)):
            return -1
        r += dr
        c += dc


@nb.njit(cache=True, nogil=True)
def _sign(v):
    return (v > 0) - (v < 0)


@nb.njit(cache=True, nogil=True)
def _jps(w, start, goal, g, parent, stamp, query):
    """Jump Point Search (Harabor & Grastien 2011) for uniform grids, no corner cutting.

    Same result contract as :func:`_astar` (``parent`` links jump points); optimal on
    the octile grid, with far fewer heap operations on open maps. ``w`` must have a
    one-cell blocked border (see :func:`_padded`): the jumps then need no bounds checks.
    """
    rows, cols = w.shape
    wf = w.ravel()
    hf = np.empty(1024)
    hg = np.empty(1024)
    hn = np.empty(1024, dtype=np.int64)
    dirs = np.empty((8, 2), dtype=np.int64)
    closed = -query
    gr, gc = goal // cols, goal % cols
    stamp[start] = query
    g[start] = 0.0
    parent[start] = -1
    heap_push(hf, hg, hn, 0, 0.0, 0.0, start)
    size = 1
    best, best_d2 = start, 1 << 62
    expanded = 0
    while size > 0:
        cur, gk = hn[0], hg[0]
        size -= 1
        if size > 0:
            heap_pop(hf, hg, hn, size)
        if stamp[cur] == closed or gk > g[cur]:
            continue
        stamp[cur] = closed
        expanded += 1
        if cur == goal:
            return True, cur, expanded
        r = cur // cols
        c = cur - r * cols
        d2 = (r - gr) * (r - gr) + (c - gc) * (c - gc)
        if d2 < best_d2:
            best, best_d2 = cur, d2
        nd = 0
        p = parent[cur]
        if p < 0:
            for k in range(8):
                dirs[nd, 0], dirs[nd, 1] = _DR[k], _DC[k]
                nd += 1
        else:
            dr = _sign(r - p // cols)
            dc = _sign(c - p % cols)
            if dr != 0 and dc != 0:
                dirs[0, 0], dirs[0, 1] = dr, 0
                dirs[1, 0], dirs[1, 1] = 0, dc
                dirs[2, 0], dirs[2, 1] = dr, dc
                nd = 3
            elif dc != 0:
                dirs[0, 0], dirs[0, 1] = 0, dc
                nd = 1
                for side in (-1, 1):
                    if (_free(wf, rows, cols, r + side, c)
                            and not _free(wf, rows, cols, r + side, c - dc)):
                        dirs[nd, 0], dirs[nd, 1] = side, 0
                        dirs[nd + 1, 0], dirs[nd + 1, 1] = side, dc
                        nd += 2
            else:
                dirs[0, 0], dirs[0, 1] = dr, 0
                nd = 1
                for side in (-1, 1):
                    if (_free(wf, rows, cols, r, c + side)
                            and not _free(wf, rows, cols, r - dr, c + side)):
                        dirs[nd, 0], dirs[nd, 1] = 0, side
                        dirs[nd + 1, 0], dirs[nd + 1, 1] = dr, side
                        nd += 2
        for k in range(nd):
            dr, dc = dirs[k, 0], dirs[k, 1]
            if dr != 0 and dc != 0 and not (_free(wf, rows, cols, r, c + dc)
                                            and _free(wf, rows, cols, r + dr, c)):
                continue
            jp = _jump(wf, rows, cols, r + dr, c + dc, dr, dc, goal)
            if jp < 0:
                continue
            jr = jp // cols
            jc = jp - jr * cols
            cand = gk + _octile(r, c, jr, jc)
            s = stamp[jp]
            if s == closed or (s == query and cand >= g[jp]):
                continue
            stamp[jp] = query
            g[jp] = cand
            parent[jp] = cur
            if size == len(hf):
                hf, hg, hn = heap_grow(hf, hg, hn, size)
            heap_push(hf, hg, hn, size, cand + _octile(jr, jc, gr, gc), cand, jp)
            size += 1
    return False, best, expanded


def _padded(w: np.ndarray) -> np.ndarray:
    """``w`` inside a one-cell blocked border."""
    out = np.full((w.shape[0] + 2, w.shape[1] + 2), np.inf, dtype=np.float32)
    out[1:-1, 1:-1] = w
    return out


@nb.njit(cache=True, nogil=True)
def _trace(parent, end, cols):
    """The cell path to ``end``, with straight and diagonal runs between links filled in."""
    n = 1
    cur = end
    while parent[cur] >= 0:
        p = parent[cur]
        n += max(abs(cur // cols - p // cols), abs(cur % cols - p % cols))
        cur = p
    out = np.empty(n, dtype=np.int64)
    i = n - 1
    cur = end
    out[i] = cur
    while parent[cur] >= 0:
        p = parent[cur]
        r, c = cur // cols, cur % cols
        dr, dc = _sign(p // cols - r), _sign(p % cols - c)
        while cur != p:
            r += dr
            c += dc
            cur = r * cols + c
            i -= 1
            out[i] = cur
    return out


@nb.njit(cache=True, nogil=True)
def _cell_w(w, r, c):
    if r < 0 or r >= w.shape[0] or c < 0 or c >= w.shape[1]:
        return np.inf
    return w[r, c]


@nb.njit(cache=True, nogil=True)
def line_cost(w, x0, y0, x1, y1):
    """Highest ``w`` on the cells a line touches (``inf``: it touches a blocked cell).

    Cells are walked exactly (Amanatides–Woo); where the line passes within
    ``CORNER_EPS_CELLS`` of a corner, both cells beside the corner count as touched.
    """
    c, r = int(math.floor(x0)), int(math.floor(y0))
    ce, re = int(math.floor(x1)), int(math.floor(y1))
    worst = _cell_w(w, r, c)
    dx, dy = x1 - x0, y1 - y0
    length = math.hypot(dx, dy)
    if length == 0.0 or not worst < np.inf:
        return worst
    sx = 1 if dx > 0 else -1
    sy = 1 if dy > 0 else -1
    tdx = abs(1.0 / dx) if dx != 0.0 else np.inf
    tdy = abs(1.0 / dy) if dy != 0.0 else np.inf
    tmx = ((c + 1 - x0) / dx if dx > 0 else (x0 - c) / -dx) if dx != 0.0 else np.inf
    tmy = ((r + 1 - y0) / dy if dy > 0 else (y0 - r) / -dy) if dy != 0.0 else np.inf
    eps_t = CORNER_EPS_CELLS / length
    limit = abs(ce - c) + abs(re - r) + 2
    for _ in range(limit):
        if r == re and c == ce:
            break
        if min(tmx, tmy) > 1.0:
            break
        if abs(tmx - tmy) < eps_t:
            wa = _cell_w(w, r, c + sx)
            wb = _cell_w(w, r + sy, c)
            worst = max(worst, max(wa, wb))
            if not worst < np.inf:
                return worst
            c += sx
            r += sy
            tmx += tdx
            tmy += tdy
        elif tmx < tmy:
            c += sx
            tmx += tdx
        else:
            r += sy
            tmy += tdy
        worst = max(worst, _cell_w(w, r, c))
        if not worst < np.inf:
            return worst
    return worst


@nb.njit(cache=True, nogil=True)
def _turn_points(cells, cols):
    """Indices of the cells where the step direction changes (plus both ends)."""
    n = len(cells)
    keep = np.zeros(n, dtype=np.bool_)
    keep[0] = True
    keep[n - 1] = True
    for i in range(1, n - 1):
        a, b, c = cells[i - 1], cells[i], cells[i + 1]
        if (b - a) != (c - b):
            keep[i] = True
    return np.nonzero(keep)[0]


@nb.njit(cache=True, nogil=True)
def _pull(w, cells, x0, y0, x1, y1):
    """String pulling over the cell path; returns (M, 2) waypoints (x, y) in cell units.

    A shortcut is taken only if the line's highest ``w`` is no more than the highest ``w``
    on the stretch of the cell path it replaces, so it never trades clearance for length.
    """
    rows, cols = w.shape
    wf = w.ravel()
    idx = _turn_points(cells, cols)
    m = len(idx) + 2  # the exact start and goal points around the cell centres
    px = np.empty(m)
    py = np.empty(m)
    seg_max = np.empty(m)  # highest w on the cell path from point j-1 to point j
    px[0], py[0] = x0, y0
    seg_max[0] = wf[cells[0]]
    for j in range(len(idx)):
        cell = cells[idx[j]]
        px[j + 1] = cell % cols + 0.5
        py[j + 1] = cell // cols + 0.5
        hi = wf[cell]
        if j > 0:
            for k in range(idx[j - 1], idx[j]):
                hi = max(hi, wf[cells[k]])
        seg_max[j + 1] = hi
    px[m - 1], py[m - 1] = x1, y1
    seg_max[m - 1] = wf[cells[len(cells) - 1]]
    outx = np.empty(m)
    outy = np.empty(m)
    outx[0], outy[0] = px[0], py[0]
    count = 1
    anchor = 0
    allowed = 0.0
    for i in range(1, m - 1):
        allowed = max(allowed, max(seg_max[i], seg_max[i + 1]))
        if line_cost(w, px[anchor], py[anchor], px[i + 1], py[i + 1]) > allowed:
            outx[count], outy[count] = px[i], py[i]
            count += 1
            anchor = i
            allowed = seg_max[i + 1]
    outx[count], outy[count] = px[m - 1], py[m - 1]
    count += 1
    out = np.empty((count, 2))
    out[:, 0] = outx[:count]
    out[:, 1] = outy[:count]
    return out


@nb.njit(cache=True, nogil=True)
def _edge_costs(w, pts):
    """The highest ``w`` on each edge of a polyline (cell units), ``[k]`` the edge into
    waypoint ``k`` (``[0]`` is 0)."""
    edge_max = np.zeros(len(pts))
    for i in range(len(pts) - 1):
        edge_max[i + 1] = line_cost(w, pts[i, 0], pts[i, 1], pts[i + 1, 0], pts[i + 1, 1])
    return edge_max


@nb.njit(cache=True, nogil=True)
def _pull_polyline(w, pts):
    """Greedy line-of-sight reduction of a collision-free polyline (cell units), with the
    same rule as :func:`_pull`: a shortcut may not touch higher ``w`` than what it replaces."""
    n = len(pts)
    edge_max = _edge_costs(w, pts)
    out = np.empty((n, 2))
    out[0] = pts[0]
    count = 1
    anchor = 0
    allowed = 0.0
    for i in range(1, n - 1):
        allowed = max(allowed, max(edge_max[i], edge_max[i + 1]))
        if line_cost(w, pts[anchor, 0], pts[anchor, 1], pts[i + 1, 0], pts[i + 1, 1]) > allowed:
            out[count] = pts[i]
            count += 1
            anchor = i
            allowed = edge_max[i + 1]
    out[count] = pts[n - 1]
    return out[:count + 1].copy()


@nb.njit(cache=True, nogil=True)
def straighten(w, pts, tolerance_cells):
    """A pulled string (cell units) pulled again, from each waypoint kept to the furthest
    one a free chord reaches that either touches no higher ``w`` than the stretch it
    replaces or passes within ``tolerance_cells`` of every waypoint it drops.

    :func:`_pull` shortcuts only to the next turn, so where a weighted search's way
    wanders off a corridor's middle and back (each turn a spin or a slow arc for the
    robot) it stays; and a cost field's ridge at an angle to the grid is a staircase whose
    one-cell jogs touch cells a hair costlier beside it, which the tolerance forgives."""
    n = len(pts)
    edge_max = _edge_costs(w, pts)
    kept = np.zeros(n, dtype=np.int64)  # the indices of the waypoints kept, in order
    count, anchor = 1, 0
    while anchor < n - 1:
        ax, ay = pts[anchor, 0], pts[anchor, 1]
        reach = anchor + 1
        for j in range(n - 1, anchor + 1, -1):
            chord = line_cost(w, ax, ay, pts[j, 0], pts[j, 1])
            if not chord < np.inf:
                continue
            replaced = 0.0
            for k in range(anchor + 1, j + 1):
                replaced = max(replaced, edge_max[k])
            ok = chord <= replaced
            if not ok:
                dx, dy = pts[j, 0] - ax, pts[j, 1] - ay
                slack = tolerance_cells * math.hypot(dx, dy)
                ok = True
                for k in range(anchor + 1, j):
                    if abs((pts[k, 0] - ax) * dy - (pts[k, 1] - ay) * dx) > slack:
                        ok = False
                        break
            if ok:
                reach = j
                break
        kept[count] = reach
        count += 1
        anchor = reach
    return pts[kept[:count]]


@nb.njit(cache=True, nogil=True)
def _coarsen(w):
    """2×2 max-pooling (a block is as costly as its worst cell; partial edge blocks are
    blocked), so a path on the coarse grid is collision-free on the fine one."""
    rows, cols = w.shape
    out = np.full(((rows + 1) // 2, (cols + 1) // 2), np.inf, dtype=np.float32)
    for r in range(rows // 2):
        for c in range(cols // 2):
            out[r, c] = max(max(w[2 * r, 2 * c], w[2 * r + 1, 2 * c]),
                            max(w[2 * r, 2 * c + 1], w[2 * r + 1, 2 * c + 1]))
    return out


@dataclass(frozen=True)
class SearchResult:
    """A search's outcome; ``waypoints`` (M, 2) are (x, y) in cell units."""

    reached: bool
    cells: np.ndarray  # flat cell indices of the 8-connected path, start first (on a
    # coarse search: the lower-left cell of each 2×2 block)
    cost: float  # its step cost (octile length on a uniform grid)
    expanded: int
    waypoints: np.ndarray

    @property
    def length_cells(self) -> float:
        return float(np.sum(np.hypot(*np.diff(self.waypoints, axis=0).T)))


class GridSearch:
    """A* or JPS, then string pulling, on one grid shape; keeps its workspace."""

    def __init__(self, shape: tuple[int, int]):
        self.shape = (int(shape[0]), int(shape[1]))
        n = self.shape[0] * self.shape[1]
        self._g = np.empty(n)
        self._parent = np.empty(n, dtype=np.int64)
        self._stamp = np.zeros(n, dtype=np.int64)
        self._query = 0
        self._coarse: GridSearch | None = None
        self._pad: tuple[np.ndarray, np.ndarray] | None = None
        self._pad_work: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self._pad_query = 0

    def search(self, w: np.ndarray, start_xy: tuple[float, float],
               goal_xy: tuple[float, float], uniform: bool = False,
               heuristic_weight: float = 1.0, coarse: bool = False) -> SearchResult:
        """Path from ``start_xy`` to ``goal_xy`` (cell units) over ``w``.

        ``uniform`` says every free cell has weight 1, so Jump Point Search applies (same
        optimal length, far fewer expansions). The start cell must be free. If the goal is
        unreachable (or blocked), the result ends at the reachable cell nearest the goal
        (found by A*) with ``reached`` False. ``heuristic_weight`` > 1 trades optimality
        (bounded by that factor) for speed on weighted grids. ``coarse`` first searches a
        2×2 max-pooled grid (a quarter of the cells; for big maps) and pulls the string on
        the full one, falling back to the full grid when the coarse one has no way through.
        """
        if w.shape != self.shape or w.dtype != np.float32:
            raise ValueError(f"weights must be float32 of shape {self.shape}")
        rows, cols = self.shape
        sc, sr = int(math.floor(start_xy[0])), int(math.floor(start_xy[1]))
        gc, gr = int(math.floor(goal_xy[0])), int(math.floor(goal_xy[1]))
        if not (0 <= sr < rows and 0 <= sc < cols and 0 <= gr < rows and 0 <= gc < cols):
            raise ValueError("start or goal outside the grid")
        if not w[sr, sc] < np.inf:
            raise ValueError("start cell is blocked")
        w = np.ascontiguousarray(w)
        if coarse:
            result = self._coarse_search(w, start_xy, goal_xy, heuristic_weight)
            if result is not None:
                return result
        start, goal = sr * cols + sc, gr * cols + gc
        reached = False
        if uniform and w[gr, gc] < np.inf:
            reached, cells, cost, expanded = self._jps(w, sr, sc, gr, gc)
        if not reached:
            self._query += 1
            reached, end, expanded = _astar(w, start, goal, self._g, self._parent,
                                            self._stamp, self._query,
                                            float(heuristic_weight))
            cells = _trace(self._parent, end, cols)
            cost = float(self._g[end])
        end = cells[-1]
        if reached:
            x1, y1 = float(goal_xy[0]), float(goal_xy[1])
        else:
            x1, y1 = end % cols + 0.5, end // cols + 0.5
        waypoints = _pull(w, cells, float(start_xy[0]), float(start_xy[1]), x1, y1)
        return SearchResult(bool(reached), cells, cost, int(expanded), waypoints)

    def _jps(self, w, sr, sc, gr, gc):
        """JPS on the padded grid (kept while the same read-only array is passed)."""
        if self._pad is None or self._pad[0] is not w or w.flags.writeable:
            wp = _padded(w)
            n = wp.size
            if self._pad is None or self._pad[1].size != n:
                self._pad_work = (np.empty(n), np.empty(n, dtype=np.int64),
                                  np.zeros(n, dtype=np.int64))
                self._pad_query = 0
            self._pad = (w, wp)
        wp = self._pad[1]
        g, parent, stamp = self._pad_work
        self._pad_query += 1
        pcols = wp.shape[1]
        reached, end, expanded = _jps(wp, (sr + 1) * pcols + sc + 1, (gr + 1) * pcols + gc + 1,
                                      g, parent, stamp, self._pad_query)
        if not reached:
            return False, None, 0.0, expanded
        padded = _trace(parent, end, pcols)
        cells = (padded // pcols - 1) * self.shape[1] + (padded % pcols - 1)
        return True, cells, float(g[end]), expanded


    def _coarse_search(self, w, start_xy, goal_xy, heuristic_weight) -> SearchResult | None:
        wc = _coarsen(w)
        sx, sy, gx, gy = (float(v) / 2 for v in (*start_xy, *goal_xy))
        if not (wc[int(sy), int(sx)] < np.inf and wc[int(gy), int(gx)] < np.inf):
            return None  # start or goal beside an obstacle: only the full grid will do
        if self._coarse is None or self._coarse.shape != wc.shape:
            self._coarse = GridSearch(wc.shape)
        result = self._coarse.search(wc, (sx, sy), (gx, gy), heuristic_weight=heuristic_weight)
        if not result.reached:
            return None
        ccols = wc.shape[1]
        cells = (result.cells // ccols) * 2 * self.shape[1] + (result.cells % ccols) * 2
        return SearchResult(True, cells, 2.0 * result.cost, result.expanded,
                            _pull_polyline(w, result.waypoints * 2.0))


def weights_from_blocked(blocked: np.ndarray) -> np.ndarray:
    """Uniform weights (MovingAI point robot): 1 free, inf blocked."""
    w = np.ones(blocked.shape, dtype=np.float32)
    w[blocked] = np.inf
    w.setflags(write=False)  # read-only: a search keeps derived grids while it is passed
    return w


def polyline_collisions(blocked: np.ndarray, points: np.ndarray, step: float = 4e-3) -> int:
    """Independent check by dense sampling: edges of the polyline that cross a blocked cell
    or cut a blocked corner (a diagonal cell change beside a blocked cell). Cell units.

    ``step`` must stay below ``CORNER_EPS_CELLS`` so every cell the planner's walk treats
    as crossed gets a sample.
    """
    points = np.asarray(points, dtype=float)
    if len(points) < 2:
        return 0
    rows, cols = blocked.shape
    p0, d = points[:-1], np.diff(points, axis=0)
    n = np.maximum(2, np.ceil(np.hypot(d[:, 0], d[:, 1]) / step).astype(np.int64) + 1)
    edge = np.repeat(np.arange(len(n)), n)
    first = np.repeat(np.cumsum(n) - n, n)
    t = (np.arange(len(edge)) - first) / np.repeat(n - 1, n)
    c = np.floor(p0[edge, 0] + t * d[edge, 0]).astype(np.int64)
    r = np.floor(p0[edge, 1] + t * d[edge, 1]).astype(np.int64)
    outside = (c < 0) | (r < 0) | (c >= cols) | (r >= rows)
    bad = np.zeros(len(n), dtype=bool)
    bad[edge[outside]] = True
    c, r = np.clip(c, 0, cols - 1), np.clip(r, 0, rows - 1)
    bad[edge[blocked[r, c]]] = True
    i = np.flatnonzero((np.diff(c) != 0) & (np.diff(r) != 0) & (edge[1:] == edge[:-1]))
    corner = blocked[r[i], c[i + 1]] | blocked[r[i + 1], c[i]]
    bad[edge[i[corner]]] = True
    return int(bad.sum())


@nb.njit(cache=True, nogil=True)
def _is_obstacle(lethal, memo, r, c, disk, unseen_solid):
    """Is lethal cell (r, c) an obstacle behind the inflation, i.e. is every cell of the
    disk around it lethal? (Off the grid counts as lethal, so border walls stay walls.)
    With ``unseen_solid`` a lethal cell no sensor has seen (2 in ``lethal``) is one."""
    if unseen_solid and lethal[r, c] == 2:
        return True
    state = memo[r, c]
    if state != 0:
        return state == 1
    rows, cols = lethal.shape
    hit = lethal[r, c] != 0
    if hit:
        for k in range(len(disk)):  # nearest offsets first: a free cell shows up early
            rr, cc = r + disk[k, 0], c + disk[k, 1]
            if 0 <= rr < rows and 0 <= cc < cols and lethal[rr, cc] == 0:
                hit = False
                break
    memo[r, c] = 1 if hit else 2
    return hit


@nb.njit(cache=True, nogil=True)
def footprint_hits(lethal, memo, origin_x, origin_y, resolution, poses, forward, perimeter,
                   front, polygon, disk, first_only, from_robot):
    """Per pose: does the footprint meet an obstacle behind a C-space map? With
    ``first_only`` the scan stops at the first pose that does.

    ``lethal`` is the (rows, cols) uint8 mask of lethal C-space cells (2 where no sensor
    has seen the cell); ``memo`` an int8 array of its shape, zero at first, that keeps cells
    already classified (reuse it for the same map); ``disk`` the cell offsets within the
    inflation radius, nearest first. The obstacles are the lethal cells whose whole disk is
    lethal (the inflation undone), evaluated only under the samples, so the cost follows the
    path, not the map size. With ``from_robot`` (the first pose is where the robot stands)
    a pose turned on that spot (less than a tenth of a cell from it) also takes the unseen
    lethal cells as obstacles: such a spin sweeps the body's corners through the ring
    around it that no sensor looks at, where only what a sensor has seen counts as free
    (further along, the sensors will have looked by the time the robot is there).

    ``polygon`` (the whole footprint) is checked at the first pose, ``perimeter`` at the
    others: a footprint moving continuously can only meet an obstacle through its edge.
    Where ``forward[i]`` says pose i was reached by driving straight ahead from pose i-1,
    only the ``front`` of the perimeter (edges facing +x, with their corners) is checked:
    a translation can only bring an obstacle in across the edges that face the motion.
    """
    rows, cols = lethal.shape
    inv = 1.0 / resolution
    still = (0.1 * resolution) ** 2
    out = np.zeros(len(poses), dtype=np.bool_)
    for i in range(len(poses)):
        x, y, psi = poses[i, 0], poses[i, 1], poses[i, 2]
        cs, sn = math.cos(psi), math.sin(psi)
        spinning = from_robot and i > 0 and psi != poses[i - 1, 2] and (
            (x - poses[0, 0]) ** 2 + (y - poses[0, 1]) ** 2 < still)
        if i == 0:
            pts = polygon
        elif forward[i]:
            pts = front
        else:
            pts = perimeter
        for j in range(len(pts)):
            px = x + cs * pts[j, 0] - sn * pts[j, 1]
            py = y + sn * pts[j, 0] + cs * pts[j, 1]
            c = int(math.floor((px - origin_x) * inv))
            r = int(math.floor((py - origin_y) * inv))
            if 0 <= r < rows and 0 <= c < cols and _is_obstacle(lethal, memo, r, c, disk,
                                                                 spinning):
                out[i] = True
                break
        if first_only and out[i]:
            break
    return out


def disk_offsets(radius_cells: float) -> np.ndarray:
    """(K, 2) (drow, dcol) offsets closer than ``radius_cells``, nearest first."""
    k = int(math.ceil(radius_cells))
    dr, dc = np.mgrid[-k:k + 1, -k:k + 1]
    d = np.hypot(dr, dc).ravel()
    keep = d < radius_cells
    order = np.argsort(d[keep], kind="stable")
    return np.column_stack([dr.ravel()[keep][order], dc.ravel()[keep][order]]).astype(np.int64)
