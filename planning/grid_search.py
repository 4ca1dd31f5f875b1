"""Any-angle grid search: 8-connected A* (no corner cutting), then line-of-sight pulling.

Why this engine: A* on the octile grid is optimal for the MovingAI semantics, and pulling
the string through exact line-of-sight checks can only shorten it (triangle inequality), so
the any-angle result is never longer than the 8-connected optimum — a guarantee Theta* does
not give. The kernels are numba-compiled (per-cell Python loops are far too slow on
512×512 maps); ``benchmarks/bench_planning.py`` compares them with pyastar2d (C++).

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


@nb.njit(cache=True, inline="always")
def _less(f, g, a, b):
    """Heap order: lower f first, then higher g (deeper nodes: fewer expansions on ties)."""
    return f[a] < f[b] or (f[a] == f[b] and g[a] > g[b])


@nb.njit(cache=True)
def _sift_up(heap, pos, f, g, i):
    node = heap[i]
    while i > 0:
        parent = (i - 1) >> 1
        other = heap[parent]
        if _less(f, g, node, other):
            heap[i] = other
            pos[other] = i
            i = parent
        else:
            break
    heap[i] = node
    pos[node] = i


@nb.njit(cache=True)
def _sift_down(heap, pos, f, g, i, size):
    node = heap[i]
    while True:
        child = 2 * i + 1
        if child >= size:
            break
        if child + 1 < size and _less(f, g, heap[child + 1], heap[child]):
            child += 1
        other = heap[child]
        if _less(f, g, other, node):
            heap[i] = other
            pos[other] = i
            i = child
        else:
            break
    heap[i] = node
    pos[node] = i


@nb.njit(cache=True)
def _astar(w, start, goal, g, f, parent, pos, stamp, query, heap):
    """Indexed-heap A*; returns (reached goal, best cell, expansions).

    Workspace arrays are valid for a cell only where ``stamp == query`` (no per-query
    clearing). ``pos`` >= 0 is the heap slot of an open cell, -1 a closed one. When the
    goal is unreachable, the best cell is the reached one nearest the goal (Euclidean).
    """
    rows, cols = w.shape
    wf = w.ravel()
    gr, gc = goal // cols, goal % cols
    stamp[start] = query
    g[start] = 0.0
    dr0, dc0 = abs(start // cols - gr), abs(start % cols - gc)
    f[start] = max(dr0, dc0) + (SQRT2 - 1.0) * min(dr0, dc0)
    parent[start] = -1
    heap[0] = start
    pos[start] = 0
    size = 1
    best = start
    best_d2 = dr0 * dr0 + dc0 * dc0
    expanded = 0
    while size > 0:
        cur = heap[0]
        size -= 1
        if size > 0:
            heap[0] = heap[size]
            pos[heap[0]] = 0
            _sift_down(heap, pos, f, g, 0, size)
        pos[cur] = -1
        expanded += 1
        if cur == goal:
            return True, cur, expanded
        r, c = cur // cols, cur % cols
        d2 = (r - gr) * (r - gr) + (c - gc) * (c - gc)
        if d2 < best_d2:
            best, best_d2 = cur, d2
        gcur = g[cur]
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
                step = SQRT2 * wn
            else:
                step = wn
            cand = gcur + step
            if stamp[nxt] == query:
                if pos[nxt] < 0 or cand >= g[nxt]:
                    continue  # closed (consistent heuristic) or no better
                g[nxt] = cand
                dr, dc = abs(nr - gr), abs(nc - gc)
                f[nxt] = cand + max(dr, dc) + (SQRT2 - 1.0) * min(dr, dc)
                parent[nxt] = cur
                _sift_up(heap, pos, f, g, pos[nxt])
            else:
                stamp[nxt] = query
                g[nxt] = cand
                dr, dc = abs(nr - gr), abs(nc - gc)
                f[nxt] = cand + max(dr, dc) + (SQRT2 - 1.0) * min(dr, dc)
                parent[nxt] = cur
                heap[size] = nxt
                pos[nxt] = size
                size += 1
                _sift_up(heap, pos, f, g, size - 1)
    return False, best, expanded


@nb.njit(cache=True)
def _trace(parent, end):
    n = 0
    cur = end
    while cur >= 0:
        n += 1
        cur = parent[cur]
    out = np.empty(n, dtype=np.int64)
    cur = end
    for i in range(n - 1, -1, -1):
        out[i] = cur
        cur = parent[cur]
    return out


@nb.njit(cache=True)
def _cell_w(w, r, c):
    if r < 0 or r >= w.shape[0] or c < 0 or c >= w.shape[1]:
        return np.inf
    return w[r, c]


@nb.njit(cache=True)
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


@nb.njit(cache=True)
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


@nb.njit(cache=True)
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


@dataclass(frozen=True)
class SearchResult:
    """A search's outcome; ``waypoints`` (M, 2) are (x, y) in cell units."""

    reached: bool
    cells: np.ndarray  # flat cell indices of the 8-connected path, start first
    cost: float  # its step cost (octile length on a uniform grid)
    expanded: int
    waypoints: np.ndarray

    @property
    def length_cells(self) -> float:
        return float(np.sum(np.hypot(*np.diff(self.waypoints, axis=0).T)))


class GridSearch:
    """A* + string pulling on one grid shape; keeps its workspace between queries."""

    def __init__(self, shape: tuple[int, int]):
        self.shape = (int(shape[0]), int(shape[1]))
        n = self.shape[0] * self.shape[1]
        self._g = np.empty(n)
        self._f = np.empty(n)
        self._parent = np.empty(n, dtype=np.int64)
        self._pos = np.empty(n, dtype=np.int64)
        self._stamp = np.zeros(n, dtype=np.int64)
        self._heap = np.empty(n, dtype=np.int64)
        self._query = 0

    def search(self, w: np.ndarray, start_xy: tuple[float, float],
               goal_xy: tuple[float, float]) -> SearchResult:
        """Path from ``start_xy`` to ``goal_xy`` (cell units) over ``w``.

        The start cell must be free. If the goal is unreachable (or blocked), the result
        ends at the reachable cell nearest the goal with ``reached`` False.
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
        self._query += 1
        w = np.ascontiguousarray(w)
        reached, end, expanded = _astar(w, sr * cols + sc, gr * cols + gc, self._g, self._f,
                                        self._parent, self._pos, self._stamp, self._query,
                                        self._heap)
        cells = _trace(self._parent, end)
        if reached:
            x1, y1 = float(goal_xy[0]), float(goal_xy[1])
        else:
            x1, y1 = end % cols + 0.5, end // cols + 0.5
        waypoints = _pull(w, cells, float(start_xy[0]), float(start_xy[1]), x1, y1)
        return SearchResult(bool(reached), cells, float(self._g[end]), int(expanded),
                            waypoints)


def weights_from_blocked(blocked: np.ndarray) -> np.ndarray:
    """Uniform weights (MovingAI point robot): 1 free, inf blocked."""
    w = np.ones(blocked.shape, dtype=np.float32)
    w[blocked] = np.inf
    return w


def polyline_collisions(blocked: np.ndarray, points: np.ndarray, step: float = 4e-3) -> int:
    """Independent check by dense sampling: edges of the polyline that cross a blocked cell
    or cut a blocked corner (a diagonal cell change beside a blocked cell). Cell units.

    ``step`` must stay below ``CORNER_EPS_CELLS`` so every cell the planner's walk treats
    as crossed gets a sample.
    """
    rows, cols = blocked.shape
    bad = 0
    for (x0, y0), (x1, y1) in zip(points[:-1], points[1:], strict=True):
        n = max(2, int(math.ceil(math.hypot(x1 - x0, y1 - y0) / step)) + 1)
        t = np.linspace(0.0, 1.0, n)
        c = np.floor(x0 + t * (x1 - x0)).astype(np.int64)
        r = np.floor(y0 + t * (y1 - y0)).astype(np.int64)
        if c.min() < 0 or r.min() < 0 or c.max() >= cols or r.max() >= rows:
            bad += 1
            continue
        hit = blocked[r, c].any()
        diag = (np.diff(c) != 0) & (np.diff(r) != 0)
        if diag.any():
            i = np.nonzero(diag)[0]
            hit |= blocked[r[i], c[i + 1]].any() or blocked[r[i + 1], c[i]].any()
        bad += bool(hit)
    return bad
