"""C-space from occupancy: lethal within the inscribed radius, a cost fall-off beyond it.

The cost of a cell depends only on its distance ``d`` to the nearest occupied cell:
100 (lethal) for ``d <= inscribed``, ``99 * exp(-scaling * (d - inscribed))`` (at least 1)
out to ``inscribed + inflation`` so the planner keeps clearance (Nav2's inflation layer),
0 beyond. Distances come from OpenCV's exact Euclidean distance transform
(``DIST_MASK_PRECISE``, several times faster than ``scipy.ndimage.distance_transform_edt``
on a 1000x1000 grid). A cell with no cost keeps its occupancy's "unknown" (-1) or 0; a
lethal cell the sensor does not know is ``UNSEEN`` (99): it may be part of the obstacle.

``IncrementalCSpace`` keeps the C-space of a :class:`~perception.grid.LogOddsGrid` and, from
the grid's tile flags, recomputes only the cells within reach ``R`` (``reach_cells``) of the
cells whose occupancy changed (found in the flagged tiles against the occupancy of the last
refresh), from the occupancy within ``2R``. Those few thousand cells go through a numba
kernel rather than OpenCV (whose per-call cost dominates at that size): the exact squared
distance to the nearest occupied cell within ``R`` (a column pass, then per row the lower
envelope of the nearby columns' parabolas, as Felzenszwalb & Huttenlocher), mapped to a
cost by a table built with OpenCV's own rounding from ``float32(sqrt(d²))``, the value its
transform gives, so both paths agree to the bit. Only the tiles whose C-space cells really
changed are reported, for publication.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
from numba import njit
from scipy import ndimage

from optctl.core.messages import CSpaceGrid
from perception.grid import TILE, TILE_SHIFT, LogOddsGrid
from perception.raycast import OCCUPANCY_CHANGED

LETHAL = CSpaceGrid.LETHAL
UNSEEN = CSpaceGrid.UNSEEN
#: the fall-off stays below the values that mean "within the inscribed radius"
FALLOFF_MAX = UNSEEN - 1
#: finest lookup resolution: distance quantised to 1/8 cell (coarser for very wide reach,
#: so the index fits the 256-entry table of ``cv2.LUT``)
LUT_PER_CELL = 8


class CostModel:
    """Distance (cells) -> cost, as a lookup table."""

    def __init__(self, resolution_m: float, inscribed_m: float, inflation_m: float,
                 scaling_per_m: float):
        self.resolution_m = resolution_m
        self.reach_m = inscribed_m + inflation_m
        self.reach_cells = int(math.ceil(self.reach_m / resolution_m)) + 1
        self.per_cell = max(1.0, min(LUT_PER_CELL, 254 // (self.reach_cells + 1)))
        d_m = np.arange(256) / self.per_cell * resolution_m
        falloff = np.clip(np.ceil(99.0 * np.exp(-scaling_per_m * (d_m - inscribed_m))),
                          1.0, FALLOFF_MAX)
        lut = np.where(d_m <= inscribed_m, LETHAL, np.where(d_m <= self.reach_m, falloff, 0))
        lut[-1] = 0  # saturated: beyond reach (or beyond the table when reach is huge)
        self.lut = lut.astype(np.uint8)
        # cost by squared distance in cells, for every distance the local kernel can find
        r = self.reach_cells
        dist = np.sqrt(np.arange(2 * r * r + 1, dtype=np.float32))[None, :]
        self.cost_of_d2 = cv2.LUT(cv2.convertScaleAbs(dist, alpha=self.per_cell), self.lut)[0]

    def costs(self, occupied: np.ndarray) -> np.ndarray:
        """uint8 costs (0..100) of every cell of a boolean occupancy array."""
        if not occupied.any():
            return np.zeros(occupied.shape, dtype=np.uint8)
        free = np.ascontiguousarray((~occupied).view(np.uint8))
        dist = cv2.distanceTransform(free, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
        index = cv2.convertScaleAbs(dist, alpha=self.per_cell)  # rounds, saturates at 255
        return cv2.LUT(index, self.lut)

    def costs_scipy(self, occupied: np.ndarray) -> np.ndarray:
        """The same with scipy's exact EDT: the reference the benchmark and tests compare."""
        if not occupied.any():
            return np.zeros(occupied.shape, dtype=np.uint8)
        dist = ndimage.distance_transform_edt(~occupied)
        index = np.minimum(np.rint(dist * self.per_cell), 255).astype(np.int32)
        return self.lut[index]


def compose(costs: np.ndarray, known: np.ndarray) -> np.ndarray:
    """int8 C-space: the cost where there is one, else 0 if known, -1 if unknown; a lethal
    cell the sensor does not know is ``UNSEEN``: it may be part of the obstacle."""
    out = costs.astype(np.int8)
    out[(costs == 0) & ~known] = -1
    out[(costs == LETHAL) & ~known] = UNSEEN
    return out


def inflate(occupied: np.ndarray, known: np.ndarray, model: CostModel) -> np.ndarray:
    """Full C-space (int8, -1 unknown, 0..100) of an occupancy grid."""
    return compose(model.costs(occupied), known)


class IncrementalCSpace:
    """The C-space of one log-odds grid, refreshed tile by tile from its flags."""

    #: occupancy changes whose reach covers more than this share of the grid: one
    #: transform of the whole grid
    FULL_SHARE = 0.5

    def __init__(self, grid: LogOddsGrid, model: CostModel):
        self.grid = grid
        self.model = model
        self.apron_tiles = int(math.ceil(model.reach_cells / TILE))
        self._apron = np.ones((2 * self.apron_tiles + 1,) * 2, dtype=np.uint8)
        self.full_refresh()
        # load the kernels now (numba's cache), not in the first refresh on the move
        none = np.zeros(grid.flags.shape, dtype=bool)
        m = grid.model
        recost_runs(grid.logodds, np.float32(m.occupied_above), none, self._occupied,
                    TILE_SHIFT, model.reach_cells, model.cost_of_d2, self.costs)
        compose_tiles(self.costs, grid.logodds, none, TILE_SHIFT, np.float32(m.occupied_above),
                      np.float32(m.free_below), self.cells)

    def full_refresh(self) -> None:
        g = self.grid
        occupied = self._occupied = g.occupied()  # as of the last refresh
        self.costs = self.model.costs(occupied)
        self.cells = compose(self.costs, g.known())
        self._origin = (g.origin_x, g.origin_y, g.shape)
        g.flags[:] = 0

    def refresh(self) -> np.ndarray:
        """Bring the C-space up to date; returns the boolean mask of tiles whose C-space
        cells changed (all tiles after the grid grew)."""
        g = self.grid
        if self._origin != (g.origin_x, g.origin_y, g.shape):
            self.full_refresh()
            return np.ones(g.flags.shape, dtype=bool)
        flags = g.flags
        state_tiles = flags != 0
        if not state_tiles.any():
            return state_tiles
        occ_tiles = (flags & OCCUPANCY_CHANGED) != 0
        tiles = state_tiles
        m = g.model
        if occ_tiles.any():
            # costs can change only within the apron of an occupancy change
            tiles = tiles | (cv2.dilate(occ_tiles.view(np.uint8), self._apron) != 0)
            reach = self.model.reach_cells
            if np.count_nonzero(occ_tiles) * (TILE + 2 * reach) ** 2 > \
                    self.FULL_SHARE * g.logodds.size:
                self._occupied = g.occupied()
                self.costs = self.model.costs(self._occupied)
            else:
                recost_runs(g.logodds, np.float32(m.occupied_above), occ_tiles, self._occupied,
                            TILE_SHIFT, reach, self.model.cost_of_d2, self.costs)
        changed = compose_tiles(self.costs, g.logodds, tiles, TILE_SHIFT,
                                np.float32(m.occupied_above), np.float32(m.free_below),
                                self.cells)
        flags[:] = 0
        return changed


@njit(cache=True, nogil=True)
def recost_runs(logodds, occupied_above, occ_tiles, occupied, shift, reach, cost_of_d2, costs):
    """Recompute ``costs`` within ``reach`` cells of the cells whose occupancy differs from
    ``occupied`` (the occupancy the costs were made from; brought up to date here): per
    run of set ``occ_tiles`` in a tile row, around the box of such cells. A cell is
    occupied above ``occupied_above``, a float32 like the grid."""
    h, w = logodds.shape
    size = 1 << shift
    for tr in range(occ_tiles.shape[0]):
        tc = 0
        while tc < occ_tiles.shape[1]:
            if not occ_tiles[tr, tc]:
                tc += 1
                continue
            r0, r1, c0, c1 = h, 0, w, 0
            while tc < occ_tiles.shape[1] and occ_tiles[tr, tc]:
                for row in range(tr * size, min(h, (tr + 1) * size)):
                    for col in range(tc * size, min(w, (tc + 1) * size)):
                        now = logodds[row, col] > occupied_above
                        if now != occupied[row, col]:
                            occupied[row, col] = now
                            r0, r1 = min(r0, row), max(r1, row + 1)
                            c0, c1 = min(c0, col), max(c1, col + 1)
                tc += 1
            if r0 < r1:
                _recost_box(logodds, occupied_above, max(0, r0 - reach), min(h, r1 + reach),
                            max(0, c0 - reach), min(w, c1 + reach), reach, cost_of_d2, costs)


@njit(cache=True, nogil=True)
def _recost_box(logodds, occupied_above, r0, r1, c0, c1, reach, cost_of_d2, costs):
    """Exact costs of the cells [r0, r1) x [c0, c1) from the occupancy within ``reach``."""
    h, w = logodds.shape
    wr0, wr1 = max(0, r0 - reach), min(h, r1 + reach)
    wc0, wc1 = max(0, c0 - reach), min(w, c1 + reach)
    far = reach + 1
    # rows to the nearest occupied cell in the same column (capped at ``far``), found by a
    # pass down and a pass up, row by row (the grid's memory order)
    width = wc1 - wc0
    column = np.full((r1 - r0, width), far, dtype=np.int64)
    last = np.full(width, -far, dtype=np.int64)
    for row in range(wr0, wr1):
        for q in range(width):
            if logodds[row, wc0 + q] > occupied_above:
                last[q] = row
        if r0 <= row < r1:
            for q in range(width):
                column[row - r0, q] = min(far, row - last[q])
    last[:] = wr1 - 1 + far
    for row in range(wr1 - 1, wr0 - 1, -1):
        for q in range(width):
            if logodds[row, wc0 + q] > occupied_above:
                last[q] = row
        if r0 <= row < r1:
            for q in range(width):
                column[row - r0, q] = min(column[row - r0, q], last[q] - row)
    # per row, the lower envelope of the parabolas (x - q)² + column[q]² of the columns q
    # with an occupied cell within reach (Felzenszwalb & Huttenlocher), swept once
    tops = np.empty(width, dtype=np.int64)
    starts = np.empty(width, dtype=np.float64)
    for row in range(r0, r1):
        line = column[row - r0]
        n = 0
        for q in range(width):
            if line[q] > reach:
                continue
            fq = line[q] * line[q] + q * q
            start = -np.inf
            while n > 0:
                p = tops[n - 1]
                start = (fq - line[p] * line[p] - p * p) / (2.0 * (q - p))
                if start > starts[n - 1]:
                    break
                n -= 1
                start = -np.inf
            tops[n] = q
            starts[n] = start
            n += 1
        k = 0
        for col in range(c0, c1):
            if n == 0:
                costs[row, col] = 0
                continue
            x = col - wc0
            while k + 1 < n and starts[k + 1] <= x:
                k += 1
            p = tops[k]
            d2 = (x - p) * (x - p) + line[p] * line[p]
            costs[row, col] = cost_of_d2[d2] if d2 < cost_of_d2.shape[0] else 0


@njit(cache=True, nogil=True)
def compose_tiles(costs, logodds, tiles, shift, occupied_above, free_below, cells):
    """Write the int8 C-space of the set ``tiles`` (as :func:`compose`; the thresholds are
    float32, as numpy compares a float32 grid with a Python float); returns the mask of
    tiles where a cell changed."""
    h, w = costs.shape
    size = 1 << shift
    changed = np.zeros(tiles.shape, dtype=np.bool_)
    for tr in range(tiles.shape[0]):
        for tc in range(tiles.shape[1]):
            if not tiles[tr, tc]:
                continue
            for row in range(tr * size, min(h, (tr + 1) * size)):
                for col in range(tc * size, min(w, (tc + 1) * size)):
                    cost = costs[row, col]
                    lo = logodds[row, col]
                    known = lo > occupied_above or lo < free_below
                    if cost == LETHAL and not known:
                        value = np.int8(UNSEEN)
                    elif cost != 0 or known:
                        value = np.int8(cost)
                    else:
                        value = np.int8(-1)
                    if cells[row, col] != value:
                        cells[row, col] = value
                        changed[tr, tc] = True
    return changed
