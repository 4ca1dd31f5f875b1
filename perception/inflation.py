"""C-space from occupancy: lethal within the inscribed radius, a cost fall-off beyond it.

The cost of a cell depends only on its distance ``d`` to the nearest occupied cell:
100 (lethal) for ``d <= inscribed``, ``99 * exp(-scaling * (d - inscribed))`` (at least 1)
out to ``inscribed + inflation`` so the planner keeps clearance (Nav2's inflation layer),
0 beyond. Distances come from OpenCV's exact Euclidean distance transform
(``DIST_MASK_PRECISE``, several times faster than ``scipy.ndimage.distance_transform_edt``
on a 1000x1000 grid). A cell with no cost keeps its occupancy's "unknown" (-1) or 0.

``IncrementalCSpace`` keeps the C-space of a :class:`~perception.grid.LogOddsGrid` and, from
the grid's tile flags, recomputes only tiles within reach of an occupancy change: a change
can alter costs only within ``R = inscribed + inflation`` of it, and those need the
occupancy within ``2R``, so each run of affected tiles is transformed with an ``R`` apron.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
from scipy import ndimage

from perception.grid import TILE, LogOddsGrid
from perception.raycast import OCCUPANCY_CHANGED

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
        falloff = np.maximum(1.0, np.ceil(99.0 * np.exp(-scaling_per_m * (d_m - inscribed_m))))
        lut = np.where(d_m <= inscribed_m, 100, np.where(d_m <= self.reach_m, falloff, 0))
        lut[-1] = 0  # saturated: beyond reach (or beyond the table when reach is huge)
        self.lut = lut.astype(np.uint8)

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
    """int8 C-space: the cost where there is one, else 0 if known, -1 if unknown."""
    out = costs.astype(np.int8)
    out[(costs == 0) & ~known] = -1
    return out


def inflate(occupied: np.ndarray, known: np.ndarray, model: CostModel) -> np.ndarray:
    """Full C-space (int8, -1 unknown, 0..100) of an occupancy grid."""
    return compose(model.costs(occupied), known)


class IncrementalCSpace:
    """The C-space of one log-odds grid, refreshed tile by tile from its flags."""

    def __init__(self, grid: LogOddsGrid, model: CostModel):
        self.grid = grid
        self.model = model
        self.apron_tiles = int(math.ceil(model.reach_cells / TILE))
        self.full_refresh()

    def full_refresh(self) -> None:
        g = self.grid
        occupied = g.occupied()
        self.costs = self.model.costs(occupied)
        self.cells = compose(self.costs, g.known())
        self._origin = (g.origin_x, g.origin_y, g.shape)
        g.flags[:] = 0

    def refresh(self) -> np.ndarray:
        """Bring the C-space up to date; returns the boolean mask of tiles whose C-space
        cells may have changed (all tiles after the grid grew)."""
        g = self.grid
        if self._origin != (g.origin_x, g.origin_y, g.shape):
            self.full_refresh()
            return np.ones(g.flags.shape, dtype=bool)
        flags = g.flags
        state_tiles = flags != 0
        if not state_tiles.any():
            return state_tiles
        occ_tiles = (flags & OCCUPANCY_CHANGED) != 0
        cost_tiles = np.zeros_like(occ_tiles)
        if occ_tiles.any():
            a = self.apron_tiles
            cost_tiles = ndimage.binary_dilation(occ_tiles, np.ones((2 * a + 1, 2 * a + 1),
                                                                    dtype=bool))
            if cost_tiles.mean() > 0.5:
                self.costs = self.model.costs(g.occupied())
            else:
                self._recost(cost_tiles)
        dirty = state_tiles | cost_tiles
        self._recompose(dirty)
        flags[:] = 0
        return dirty

    def _runs(self, tiles: np.ndarray):
        """(tile_row, first_col, last_col + 1) for each horizontal run of set tiles."""
        padded = np.zeros((tiles.shape[0], tiles.shape[1] + 2), dtype=np.int8)
        padded[:, 1:-1] = tiles
        edges = np.diff(padded, axis=1)
        rows, starts = np.nonzero(edges == 1)
        _, ends = np.nonzero(edges == -1)
        return zip(rows.tolist(), starts.tolist(), ends.tolist(), strict=True)

    def _recost(self, tiles: np.ndarray) -> None:
        logodds, thr = self.grid.logodds, self.grid.model.occupied_above
        h, w = logodds.shape
        pad = self.model.reach_cells
        for tr, t0, t1 in self._runs(tiles):
            r0, r1, c0, c1 = tr * TILE, (tr + 1) * TILE, t0 * TILE, t1 * TILE
            wr0, wr1 = max(0, r0 - pad), min(h, r1 + pad)
            wc0, wc1 = max(0, c0 - pad), min(w, c1 + pad)
            window = self.model.costs(logodds[wr0:wr1, wc0:wc1] > thr)
            self.costs[r0:r1, c0:c1] = window[r0 - wr0:r1 - wr0, c0 - wc0:c1 - wc0]

    def _recompose(self, tiles: np.ndarray) -> None:
        g = self.grid
        m = g.model
        for tr, t0, t1 in self._runs(tiles):
            r0, r1, c0, c1 = tr * TILE, (tr + 1) * TILE, t0 * TILE, t1 * TILE
            lo = g.logodds[r0:r1, c0:c1]
            known = (lo > m.occupied_above) | (lo < m.free_below)
            self.cells[r0:r1, c0:c1] = compose(self.costs[r0:r1, c0:c1], known)
