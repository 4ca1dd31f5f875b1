"""The beam-integration kernels of the log-odds grid (numba; numpy cannot walk rays).

Every kernel updates a cell at most once per call, the way Cartographer's update marker
does: hits are applied first and a ray's free-space update skips any cell already updated
in the same call. Without it, a wall seen at a grazing angle would be cleared by the many
beams that cross its cells before they end further along it, and cells near the sensor
would be hammered by every beam. Each kernel records, per tile of the grid, whether a cell
changed state (unknown / free / occupied) and whether occupancy itself changed, so the
C-space can be refreshed only where it must.
"""

from __future__ import annotations

import numpy as np
from numba import njit

#: bits of the per-tile flags
OCCUPANCY_CHANGED = np.uint8(1)
STATE_CHANGED = np.uint8(2)


@njit(cache=True, inline="always")
def _state(value, occupied_above, free_below):
    if value > occupied_above:
        return 2
    if value < free_below:
        return 0
    return 1


@njit(cache=True, inline="always")
def _update(logodds, flags, shift, row, col, delta, lo, hi, occupied_above, free_below):
    old = logodds[row, col]
    new = old + delta
    if new > hi:
        new = hi
    elif new < lo:
        new = lo
    logodds[row, col] = new
    before = _state(old, occupied_above, free_below)
    after = _state(new, occupied_above, free_below)
    if before != after:
        bits = STATE_CHANGED
        if before == 2 or after == 2:
            bits |= OCCUPANCY_CHANGED
        flags[row >> shift, col >> shift] |= bits


@njit(cache=True, inline="always")
def _extend(extent, r0, r1, c0, c1):
    """Grow ``extent`` (rows [0]..[1], cols [2]..[3], half-open; empty when [0] >= [1]) to
    hold the box r0..r1 x c0..c1."""
    if extent[0] >= extent[1]:
        extent[0], extent[1], extent[2], extent[3] = r0, r1, c0, c1
    else:
        extent[0] = min(extent[0], r0)
        extent[1] = max(extent[1], r1)
        extent[2] = min(extent[2], c0)
        extent[3] = max(extent[3], c1)


@njit(cache=True, nogil=True)
def integrate_beams(logodds, mark, flags, extent, shift, stamp, sx, sy, ex, ey, hit,
                    l_hit, l_miss, lo, hi, occupied_above, free_below, hit_margin):
    """Integrate one scan; coordinates are in cells from the grid's origin corner.

    ``(sx, sy)`` is the sensor, ``ex, ey`` the beam ends; ``hit[i]`` marks a return (the
    end cell is occupied) as opposed to a no-return beam (free all the way, end included).
    ``mark`` holds the id of the last call that touched a cell; ``stamp`` is this call's.
    Return ``i``'s ray stops ``hit_margin[i]`` cells short of its end cell (see
    LogOddsModel).
    ``extent`` grows to the box of the sensor and beam-end cells (every ray lies in it).
    Returns the number of cell updates.
    """
    h, w = logodds.shape
    n = ex.shape[0]
    updates = 0
    c0 = int(np.floor(sx))
    r0 = int(np.floor(sy))
    rmin, rmax, cmin, cmax = r0, r0, c0, c0
    for i in range(n):
        rmin = min(rmin, int(np.floor(ey[i])))
        rmax = max(rmax, int(np.floor(ey[i])))
        cmin = min(cmin, int(np.floor(ex[i])))
        cmax = max(cmax, int(np.floor(ex[i])))
    rmin, rmax = max(rmin, 0), min(rmax + 1, h)
    cmin, cmax = max(cmin, 0), min(cmax + 1, w)
    if rmin < rmax and cmin < cmax:
        _extend(extent, rmin, rmax, cmin, cmax)
    for i in range(n):
        if not hit[i]:
            continue
        col = int(np.floor(ex[i]))
        row = int(np.floor(ey[i]))
        if 0 <= row < h and 0 <= col < w and mark[row, col] != stamp:
            mark[row, col] = stamp
            _update(logodds, flags, shift, row, col, l_hit, lo, hi, occupied_above,
                    free_below)
            updates += 1
    for i in range(n):
        c1 = int(np.floor(ex[i]))
        r1 = int(np.floor(ey[i]))
        dc = abs(c1 - c0)
        dr = abs(r1 - r0)
        step_c = 1 if c1 > c0 else -1
        step_r = 1 if r1 > r0 else -1
        steps = max(dc, dr)
        if hit[i]:
            steps -= 1 + hit_margin[i]  # the end cell got the hit
        col = c0
        row = r0
        err = dc - dr
        for _ in range(steps + 1):
            if row < 0 or row >= h or col < 0 or col >= w:
                break
            if mark[row, col] != stamp:
                mark[row, col] = stamp
                _update(logodds, flags, shift, row, col, l_miss, lo, hi, occupied_above,
                        free_below)
                updates += 1
            e2 = 2 * err
            if e2 > -dr:
                err -= dr
                col += step_c
            if e2 < dc:
                err += dc
                row += step_r
    return updates


@njit(cache=True, nogil=True)
def apply_cells(logodds, mark, flags, extent, shift, stamp, rows, cols, deltas, lo, hi,
                occupied_above, free_below):
    """Add ``deltas`` to cells in order, each cell at most once per ``stamp`` (sonar cones:
    the caller lists the arc's hits before the cone's free cells); ``extent`` grows to hold
    them."""
    h, w = logodds.shape
    updates = 0
    for i in range(rows.shape[0]):
        row = rows[i]
        col = cols[i]
        if 0 <= row < h and 0 <= col < w and mark[row, col] != stamp:
            _extend(extent, row, row + 1, col, col + 1)
            mark[row, col] = stamp
            _update(logodds, flags, shift, row, col, deltas[i], lo, hi, occupied_above,
                    free_below)
            updates += 1
    return updates


@njit(cache=True, nogil=True)
def decay_cells(logodds, flags, extent, shift, amount, occupied_above, free_below):
    """Move every cell ``amount`` toward 0 (unknown), flagging tiles whose cells change
    state; only the ``extent`` that updates reached can be non-zero. Returns the number of
    cells that changed state."""
    changed = 0
    for row in range(extent[0], extent[1]):
        for col in range(extent[2], extent[3]):
            old = logodds[row, col]
            if old == 0.0:
                continue
            if old > 0.0:
                new = old - amount if old > amount else 0.0
            else:
                new = old + amount if -old > amount else 0.0
            logodds[row, col] = new
            before = _state(old, occupied_above, free_below)
            after = _state(new, occupied_above, free_below)
            if before != after:
                bits = STATE_CHANGED
                if before == 2:
                    bits |= OCCUPANCY_CHANGED
                flags[row >> shift, col >> shift] |= bits
                changed += 1
    return changed


def bresenham_cells(c0: int, r0: int, c1: int, r1: int) -> list[tuple[int, int]]:
    """The cells of a line from (c0, r0) to (c1, r1), both included: the plain Python
    algorithm the naive integrator of the benchmark uses."""
    cells = []
    dc, dr = abs(c1 - c0), abs(r1 - r0)
    step_c = 1 if c1 > c0 else -1
    step_r = 1 if r1 > r0 else -1
    err = dc - dr
    col, row = c0, r0
    while True:
        cells.append((col, row))
        if col == c1 and row == r1:
            return cells
        e2 = 2 * err
        if e2 > -dr:
            err -= dr
            col += step_c
        if e2 < dc:
            err += dc
            row += step_r

