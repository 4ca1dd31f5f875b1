"""Combining C-space maps: the maximum cost over every source, on the first grid's cells,
with unknown handled by one parameter (the machinery behind :mod:`perception.cspace_input`).
A source's ``UNSEEN`` (lethal, but not seen: maybe part of the obstacle) gives way to
another source that puts no obstacle within the robot's inscribed radius of the cell (a
cost below ``UNSEEN``: seen free, or in its fall-off): it is then lethal like any cell near
an obstacle. (A sonar's wide cone leaves such guesses on the near face of an obstacle the
LIDAR has seen clearly; kept, they would read as solid to a spin on the spot.)
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence

import numpy as np
from numba import njit

from optctl.core.messages import CSpaceGrid

LETHAL, UNSEEN = CSpaceGrid.LETHAL, CSpaceGrid.UNSEEN


def fuse(grids: Iterable[CSpaceGrid | None], unknown_cost: int = -1) -> CSpaceGrid | None:
    """Maximum cost over ``grids``, resampled onto the first grid's cells.

    A cell unknown in every source stays -1 when ``unknown_cost`` is -1; otherwise unknown
    counts as ``unknown_cost`` (0 = optimistic, 100 = unknown is an obstacle). A cell known
    in any source takes the maximum of the known costs (and of ``unknown_cost`` where others
    are unknown and it is not -1).
    """
    present = [g for g in grids if g is not None]
    if not present:
        return None
    base = present[0]
    fused = _fuse_window(present, unknown_cost, 0, base.height, 0, base.width)
    return CSpaceGrid(max(g.stamp for g in present), base.resolution_m, base.origin_x,
                      base.origin_y, fused, source="fused")


def _fuse_window(present: Sequence[CSpaceGrid], unknown_cost: int, r0: int, r1: int,
                 c0: int, c1: int) -> np.ndarray:
    """The fused cells ``[r0:r1, c0:c1]`` of the first grid (int8: every value, -1..100,
    fits, so no widening is needed)."""
    base = present[0]
    cells = base.cells[r0:r1, c0:c1]
    fused = _unknown_as(cells, unknown_cost)
    clear = _clear(cells)
    for grid in present[1:]:
        cells = _resample(grid, base, r0, r1, c0, c1)
        fused = np.maximum(fused, _unknown_as(cells, unknown_cost))
        clear |= _clear(cells)
    # a cell one source sees no obstacle near is no longer another's guess of one: lethal
    # as near an obstacle, not possibly part of it
    return np.where((fused == UNSEEN) & clear, np.int8(LETHAL), fused)


def _clear(cells: np.ndarray) -> np.ndarray:
    """Cells a source says no obstacle is within the inscribed radius of."""
    return (cells >= 0) & (cells < UNSEEN)


class MapFusion:
    """``fuse`` for a node that asks every cycle: recomputed only where an input changed.

    Messages are immutable, so the identity of the input grids says whether anything
    changed; the inputs are held so their identities cannot be reused. When an input was
    replaced by a grid of the same geometry (a mapper's next map, or tiles patched in), only
    the box of cells that differ is fused again; when that changes no fused cell, the
    previous fused grid (its stamp included) is returned, so what its consumers cache per
    map (lethal masks, footprint memos) stays valid.
    """

    #: a changed box over this share of the map is fused whole
    FULL_SHARE = 0.5

    def __init__(self, unknown_cost: int = -1):
        self.unknown_cost = unknown_cost
        self._inputs: tuple = ()
        self._fused: CSpaceGrid | None = None
        self.full = 0  # how often the maps were fused whole, and patched
        self.patched = 0
        cells = np.zeros((1, 8), dtype=np.int8)  # load the kernel (numba's cache)
        _diff_kernel(cells, cells, cells.view(np.int64), cells.view(np.int64))

    def __call__(self, grids: Iterable[CSpaceGrid | None]) -> CSpaceGrid | None:
        grids = tuple(grids)
        old = self._inputs
        if len(grids) == len(old) and all(a is b for a, b in zip(grids, old, strict=True)):
            return self._fused
        self._inputs = grids
        boxes = self._changed_boxes(old, grids)
        if boxes is None:
            self.full += 1
            self._fused = fuse(grids, self.unknown_cost)
        elif boxes:
            self.patched += 1
            self._fused = self._patch([g for g in grids if g is not None], boxes)
        return self._fused

    def _changed_boxes(self, old: tuple, new: tuple) -> list[tuple[int, int, int, int]] | None:
        """Boxes (r0, r1, c0, c1) of the fused grid that may differ; None: fuse it whole."""
        fused = self._fused
        if fused is None or len(old) != len(new):
            return None
        present = [g for g in new if g is not None]
        base = present[0]
        boxes = []
        for a, b in zip(old, new, strict=True):
            if a is b:
                continue
            if a is None or b is None or not _same_geometry(a, b):
                return None
            box = _diff_box(a.cells, b.cells)
            if box is None:
                continue
            if b is not base:
                box = _box_onto(b, base, box)
                if box is None:
                    continue
            boxes.append(box)
        area = sum((r1 - r0) * (c1 - c0) for r0, r1, c0, c1 in boxes)
        if area > self.FULL_SHARE * base.cells.size:
            return None
        return boxes

    def _patch(self, present: list[CSpaceGrid], boxes) -> CSpaceGrid:
        prev = self._fused
        windows = [(box, _fuse_window(present, self.unknown_cost, *box)) for box in boxes]
        changed = [(box, w) for box, w in windows
                   if not np.array_equal(prev.cells[box[0]:box[1], box[2]:box[3]], w)]
        if not changed:
            return prev
        fused = CSpaceGrid(max(g.stamp for g in present), prev.resolution_m, prev.origin_x,
                           prev.origin_y, prev.cells, source="fused")
        # the message holds its own copy and nobody else has it yet: patch that copy
        # (one grid copy per update instead of two)
        cells = fused.cells
        cells.setflags(write=True)
        for (r0, r1, c0, c1), window in changed:
            cells[r0:r1, c0:c1] = window
        cells.setflags(write=False)
        return fused


def _same_geometry(a: CSpaceGrid, b: CSpaceGrid) -> bool:
    return (a.resolution_m == b.resolution_m and a.origin_x == b.origin_x
            and a.origin_y == b.origin_y and a.cells.shape == b.cells.shape)


def _diff_box(a: np.ndarray, b: np.ndarray) -> tuple[int, int, int, int] | None:
    """Bounding box (r0, r1, c0, c1) of the cells where ``a`` and ``b`` differ, or None.
    Cells are compared 8 at a time where the width allows (maps are tile-wide)."""
    a, b = np.ascontiguousarray(a), np.ascontiguousarray(b)
    wide = a.shape[1] % 8 == 0
    box = _diff_kernel(a, b, a.view(np.int64) if wide else a, b.view(np.int64) if wide else b)
    return None if box[0] < 0 else box


@njit(cache=True, nogil=True)
def _diff_kernel(a, b, wide_a, wide_b):
    """:func:`_diff_box` on the cells ``a``, ``b`` and the same memory ``wide_*`` in words
    of ``a.shape[1] // wide_a.shape[1]`` cells: rows are read from the top and from the
    bottom only up to the first difference, then the rows between for the columns."""
    h = a.shape[0]
    r0 = 0
    while r0 < h and not _differ(wide_a, wide_b, r0):
        r0 += 1
    if r0 == h:
        return -1, -1, -1, -1
    r1 = h
    while not _differ(wide_a, wide_b, r1 - 1):
        r1 -= 1
    first, last = wide_a.shape[1], -1  # words
    for row in range(r0, r1):
        for j in range(wide_a.shape[1]):
            if wide_a[row, j] != wide_b[row, j]:
                first, last = min(first, j), max(last, j)
    cells = a.shape[1] // wide_a.shape[1]
    c0, c1 = a.shape[1], 0
    for row in range(r0, r1):
        for col in range(first * cells, (first + 1) * cells):
            if a[row, col] != b[row, col]:
                c0 = min(c0, col)
        for col in range(last * cells, (last + 1) * cells):
            if a[row, col] != b[row, col]:
                c1 = max(c1, col + 1)
    return r0, r1, c0, c1


@njit(cache=True, inline="always")
def _differ(a, b, row):
    bits = 0
    for col in range(a.shape[1]):  # no early exit: the loop vectorises
        bits |= a[row, col] ^ b[row, col]
    return bits != 0


def _box_onto(grid: CSpaceGrid, onto: CSpaceGrid, box) -> tuple[int, int, int, int] | None:
    """The cells of ``onto`` whose centres may fall in ``box`` of ``grid`` (a cell of
    margin each side), clipped to ``onto``; None when that is empty."""
    r0, r1, c0, c1 = box
    res = onto.resolution_m
    x0 = (grid.origin_x + c0 * grid.resolution_m - onto.origin_x) / res
    x1 = (grid.origin_x + c1 * grid.resolution_m - onto.origin_x) / res
    y0 = (grid.origin_y + r0 * grid.resolution_m - onto.origin_y) / res
    y1 = (grid.origin_y + r1 * grid.resolution_m - onto.origin_y) / res
    oc0, oc1 = max(0, math.floor(x0) - 1), min(onto.width, math.ceil(x1) + 1)
    or0, or1 = max(0, math.floor(y0) - 1), min(onto.height, math.ceil(y1) + 1)
    if oc0 >= oc1 or or0 >= or1:
        return None
    return or0, or1, oc0, oc1


def _unknown_as(cells: np.ndarray, unknown_cost: int) -> np.ndarray:
    if unknown_cost == -1:
        return cells
    return np.where(cells < 0, np.int8(unknown_cost), cells)


def _resample(grid: CSpaceGrid, onto: CSpaceGrid, r0: int = 0, r1: int | None = None,
              c0: int = 0, c1: int | None = None) -> np.ndarray:
    """``grid``'s cost at the centres of ``onto``'s cells ``[r0:r1, c0:c1]`` (-1 off
    ``grid``)."""
    r1 = onto.height if r1 is None else r1
    c1 = onto.width if c1 is None else c1
    if (grid.resolution_m == onto.resolution_m and grid.origin_x == onto.origin_x
            and grid.origin_y == onto.origin_y and grid.cells.shape == onto.cells.shape):
        return grid.cells[r0:r1, c0:c1]
    if grid.resolution_m == onto.resolution_m:
        shift = _cell_shift(grid, onto)
        if shift is not None:
            return _shifted(grid, *shift, r0, r1, c0, c1)
    xs, _ = onto.cell_center(np.arange(c0, c1), 0)
    _, ys = onto.cell_center(0, np.arange(r0, r1))
    src_cols, _ = grid.world_to_cell(xs, 0.0)
    _, src_rows = grid.world_to_cell(0.0, ys)
    out = np.full((r1 - r0, c1 - c0), -1, dtype=np.int8)
    col_ok = (src_cols >= 0) & (src_cols < grid.width)
    row_ok = (src_rows >= 0) & (src_rows < grid.height)
    out[np.ix_(row_ok, col_ok)] = grid.cells[np.ix_(src_rows[row_ok], src_cols[col_ok])]
    return out


def _cell_shift(grid: CSpaceGrid, onto: CSpaceGrid) -> tuple[int, int] | None:
    """(cols, rows) from ``onto``'s origin to ``grid``'s when it is a whole number of cells
    (the mappers' grids: same resolution, origins on tile edges), else None."""
    res = onto.resolution_m
    dc = (grid.origin_x - onto.origin_x) / res
    dr = (grid.origin_y - onto.origin_y) / res
    if abs(dc - round(dc)) > 1e-6 or abs(dr - round(dr)) > 1e-6:
        return None
    return int(round(dc)), int(round(dr))


def _shifted(grid: CSpaceGrid, dc: int, dr: int, r0: int, r1: int, c0: int,
             c1: int) -> np.ndarray:
    """Whole-cell offset: one slice copy of the overlap instead of a gather per cell."""
    out = np.full((r1 - r0, c1 - c0), -1, dtype=np.int8)
    oc0, oc1 = max(c0, dc), min(c1, dc + grid.width)
    or0, or1 = max(r0, dr), min(r1, dr + grid.height)
    if oc0 < oc1 and or0 < or1:
        out[or0 - r0:or1 - r0, oc0 - c0:oc1 - c0] = \
            grid.cells[or0 - dr:or1 - dr, oc0 - dc:oc1 - dc]
    return out
