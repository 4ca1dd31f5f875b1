"""A log-odds occupancy grid in world coordinates that grows when the robot leaves it.

Cells hold clamped log-odds (0 = unknown) as float32, row = +y, col = +x, and
``origin_x``/``origin_y`` is the world corner of cell (0, 0), as in ``CSpaceGrid``. A cell
is *occupied* above ``occupied_above``, *free* below ``free_below`` and unknown between.
The grid is split into square tiles of ``TILE`` cells; the kernels flag the tiles in which
a cell changed state, which is all the incremental C-space and the tile publisher need.
Growth pads whole tiles, so tile boundaries stay fixed in the world.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from optctl.core.config import param
from perception import raycast


@dataclass(frozen=True)
class GridParams:
    """Shared by the mappers: the world-frame C-space grid."""

    resolution_m: float = param(0.05, lo=0.005, hi=5.0)
    initial_size_m: float = param(40.0, lo=1.0, hi=10000.0)
    inflation_m: float = param(0.3, lo=0.0, hi=10.0, doc="cost fall-off beyond the "
                                                            "inscribed radius")
    full_map_rate_hz: float = param(2.0, lo=0.0, hi=100.0, open_lo=True)
    updates_rate_hz: float = param(20.0, lo=0.0, hi=1000.0, open_lo=True,
                                   doc="changed tiles published in between full maps")
    cost_scaling_per_m: float = param(10.0, lo=0.0, hi=1000.0,
                                      doc="exp fall-off of cost beyond the inscribed radius")
    growth_margin_m: float = param(10.0, lo=0.0, hi=1000.0,
                                   doc="extra room added when the grid grows")
    max_size_m: float = param(300.0, lo=1.0, hi=100000.0,
                              doc="the grid grows to hold the goals (so a goal beyond what "
                                  "the robot has seen is planned to through unknown space) "
                                  "up to this many metres a side: a goal further out is off "
                                  "the map (memory: ~9 bytes per cell per mapper)")
    occupied_above: float = param(0.5, lo=0.0, hi=50.0, doc="log-odds of an occupied cell")
    free_below: float = param(-0.2, lo=-50.0, hi=0.0, doc="log-odds of a free cell")
    decay_interval_s: float = param(0.25, lo=0.0, hi=100.0, open_lo=True,
                                    doc="forgetting is applied in steps this long")
    pose_max_age_s: float = param(0.1, lo=0.0, hi=10.0,
                                  doc="a reading whose nearest pose is further off is "
                                      "rejected")
    pose_wait_s: float = param(0.05, lo=0.0, hi=10.0,
                               doc="how long a reading waits for a pose after its stamp")


TILE_SHIFT = 5
TILE = 1 << TILE_SHIFT  # 32 cells: 1.6 m at 0.05 m


@dataclass(frozen=True)
class LogOddsModel:
    """The update constants; the mappers fill it from their params section."""

    hit: float = 0.85
    miss: float = -0.4
    lo: float = -2.0
    hi: float = 3.5
    occupied_above: float = 0.5
    free_below: float = -0.2
    #: cells before a return left alone: a beam that meets a wall at a grazing angle runs
    #: through the wall's own surface cells for its last ~1/tan(angle) cells and would
    #: clear what other beams hit (measured on the CARMEN logs: see map_cmd)
    hit_margin_cells: int = 0


class LogOddsGrid:
    """Clamped log-odds cells with per-tile change flags."""

    def __init__(self, resolution_m: float, center_x: float, center_y: float, size_m: float,
                 model: LogOddsModel | None = None):
        if not resolution_m > 0:
            raise ValueError(f"resolution must be > 0, got {resolution_m}")
        self.resolution_m = float(resolution_m)
        self.model = model or LogOddsModel()
        tiles = max(1, math.ceil(size_m / (resolution_m * TILE)))
        self.logodds = np.zeros((tiles * TILE, tiles * TILE), dtype=np.float32)
        self.mark = np.zeros(self.logodds.shape, dtype=np.int32)
        self.flags = np.zeros((tiles, tiles), dtype=np.uint8)
        #: rows [0]..[1], cols [2]..[3] (half-open) holding every cell ever updated, so
        #: forgetting skips the rest of the grid (all zero)
        self.extent = np.zeros(4, dtype=np.int64)
        self._stamp = 0
        self.grown = 0  # how many times the grid grew
        self.recenter(center_x, center_y)

    def recenter(self, center_x: float, center_y: float) -> bool:
        """Put the grid's middle at (``center_x``, ``center_y``), on the tile lattice; only
        while no cell was ever updated (True if done)."""
        if self.extent[0] < self.extent[1]:
            return False
        res, tile_m = self.resolution_m, self.resolution_m * TILE
        rows, cols = self.logodds.shape
        self.origin_x = math.floor((center_x - cols * res / 2) / tile_m) * tile_m
        self.origin_y = math.floor((center_y - rows * res / 2) / tile_m) * tile_m
        return True

    # -- geometry ---------------------------------------------------------------------------
    @property
    def shape(self) -> tuple[int, int]:
        return self.logodds.shape

    def to_cells(self, x, y):
        """World metres to fractional cell coordinates (col, row)."""
        inv = 1.0 / self.resolution_m
        return (np.asarray(x) - self.origin_x) * inv, (np.asarray(y) - self.origin_y) * inv

    def ensure_contains(self, x_min: float, y_min: float, x_max: float, y_max: float,
                        margin_m: float = 5.0, max_size_m: float = math.inf) -> bool:
        """Grow (by whole tiles, plus ``margin_m``) so the box lies inside; True if it grew.
        Not beyond ``max_size_m`` a side: then (False) the grid is left as it is."""
        res, h, w = self.resolution_m, *self.logodds.shape
        tile_m = res * TILE
        left = max(0, math.ceil((self.origin_x - x_min + margin_m) / tile_m)) \
            if x_min < self.origin_x else 0
        bottom = max(0, math.ceil((self.origin_y - y_min + margin_m) / tile_m)) \
            if y_min < self.origin_y else 0
        right = max(0, math.ceil((x_max - (self.origin_x + w * res) + margin_m) / tile_m)) \
            if x_max >= self.origin_x + w * res else 0
        top = max(0, math.ceil((y_max - (self.origin_y + h * res) + margin_m) / tile_m)) \
            if y_max >= self.origin_y + h * res else 0
        if not (left or bottom or right or top):
            return False
        if max(h + (bottom + top) * TILE, w + (left + right) * TILE) * res > max_size_m:
            return False
        pad = ((bottom * TILE, top * TILE), (left * TILE, right * TILE))
        self.logodds = np.pad(self.logodds, pad)
        self.mark = np.pad(self.mark, pad)
        self.flags = np.pad(self.flags, ((bottom, top), (left, right)))
        if self.extent[0] < self.extent[1]:
            self.extent += (bottom * TILE, bottom * TILE, left * TILE, left * TILE)
        self.origin_x -= left * tile_m
        self.origin_y -= bottom * tile_m
        self.grown += 1
        return True

    # -- updates ----------------------------------------------------------------------------
    def _next_stamp(self) -> int:
        self._stamp += 1
        if self._stamp >= 2**31 - 1:
            self.mark[:] = 0
            self._stamp = 1
        return self._stamp

    def integrate(self, sensor_x: float, sensor_y: float, end_x: np.ndarray,
                  end_y: np.ndarray, hit: np.ndarray, margins: np.ndarray | None = None
                  ) -> int:
        """One scan from the sensor at world (x, y) to beam ends; ``hit`` marks returns,
        ``margins`` each ray's hit margin in cells (default: the model's for all).

        The caller grows the grid first (``ensure_contains``); rays are cut at its edge.
        Returns the number of cell updates.
        """
        m = self.model
        sx, sy = self.to_cells(sensor_x, sensor_y)
        ex, ey = self.to_cells(end_x, end_y)
        return raycast.integrate_beams(
            self.logodds, self.mark, self.flags, self.extent, TILE_SHIFT, self._next_stamp(),
            float(sx), float(sy), np.ascontiguousarray(ex, dtype=np.float64),
            np.ascontiguousarray(ey, dtype=np.float64), np.ascontiguousarray(hit, dtype=bool),
            m.hit, m.miss, m.lo, m.hi, m.occupied_above, m.free_below,
            np.full(len(ex), m.hit_margin_cells, dtype=np.int64) if margins is None
            else np.ascontiguousarray(margins, dtype=np.int64))

    def apply(self, rows: np.ndarray, cols: np.ndarray, deltas: np.ndarray) -> int:
        """Add log-odds ``deltas`` to cells, each at most once per call, first entry wins."""
        m = self.model
        return raycast.apply_cells(
            self.logodds, self.mark, self.flags, self.extent, TILE_SHIFT, self._next_stamp(),
            np.ascontiguousarray(rows, dtype=np.int64), np.ascontiguousarray(cols, np.int64),
            np.ascontiguousarray(deltas, dtype=np.float32), m.lo, m.hi, m.occupied_above,
            m.free_below)

    def decay(self, amount: float) -> int:
        """Forget: every cell moves ``amount`` log-odds toward unknown."""
        if amount <= 0:
            return 0
        m = self.model
        return raycast.decay_cells(self.logodds, self.flags, self.extent, TILE_SHIFT,
                                   np.float32(amount), m.occupied_above, m.free_below)

    # -- views ------------------------------------------------------------------------------
    def occupied(self) -> np.ndarray:
        return self.logodds > self.model.occupied_above

    def free(self) -> np.ndarray:
        return self.logodds < self.model.free_below

    def known(self) -> np.ndarray:
        return self.occupied() | self.free()


def tile_runs(tiles: np.ndarray):
    """(tile_row, first_col, last_col + 1) of each horizontal run of set tiles, row by row."""
    if not tiles.any():
        return zip()
    padded = np.zeros((tiles.shape[0], tiles.shape[1] + 2), dtype=np.int8)
    padded[:, 1:-1] = tiles
    edges = np.diff(padded, axis=1)
    rows, starts = np.nonzero(edges == 1)
    _, ends = np.nonzero(edges == -1)
    return zip(rows.tolist(), starts.tolist(), ends.tolist(), strict=True)
