"""Combining C-space maps and checking a footprint against them.

``fuse`` is the one map-fusion function the planner and the speed profiler use: the
maximum cost over every source, on the first grid's cells, with unknown handled by one
parameter. ``footprint_cost`` samples the robot's real polygon at a set of poses (vectorised
over poses and sample points) so a path check is footprint-aware, not just a point test.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np

from optctl.messages import CSpaceGrid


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
    fused = base.cells.astype(np.int16)
    for grid in present[1:]:
        fused = np.maximum(_unknown_as(fused, unknown_cost), _unknown_as(
            _resample(grid, base).astype(np.int16), unknown_cost))
    if unknown_cost != -1:
        fused = _unknown_as(fused, unknown_cost)
    stamp = max(g.stamp for g in present)
    return CSpaceGrid(stamp, base.resolution_m, base.origin_x, base.origin_y,
                      fused.astype(np.int8), source="fused")


class MapFusion:
    """``fuse`` for a node that asks every cycle: recomputed only when an input changed.

    Messages are immutable, so the identity of the input grids says whether anything
    changed; the inputs are held so their identities cannot be reused.
    """

    def __init__(self, unknown_cost: int = -1):
        self.unknown_cost = unknown_cost
        self._inputs: tuple = ()
        self._fused: CSpaceGrid | None = None

    def __call__(self, grids: Iterable[CSpaceGrid | None]) -> CSpaceGrid | None:
        grids = tuple(grids)
        if len(grids) != len(self._inputs) or any(
                a is not b for a, b in zip(grids, self._inputs, strict=True)):
            self._inputs = grids
            self._fused = fuse(grids, self.unknown_cost)
        return self._fused


def _unknown_as(cells: np.ndarray, unknown_cost: int) -> np.ndarray:
    if unknown_cost == -1:
        return cells
    return np.where(cells < 0, np.int16(unknown_cost), cells)


def _resample(grid: CSpaceGrid, onto: CSpaceGrid) -> np.ndarray:
    """``grid``'s cost at the centres of ``onto``'s cells (-1 off ``grid``)."""
    if (grid.resolution_m == onto.resolution_m and grid.origin_x == onto.origin_x
            and grid.origin_y == onto.origin_y and grid.cells.shape == onto.cells.shape):
        return grid.cells
    if grid.resolution_m == onto.resolution_m:
        shift = _cell_shift(grid, onto)
        if shift is not None:
            return _shifted(grid, onto, *shift)
    cols = np.arange(onto.width)
    rows = np.arange(onto.height)
    xs, _ = onto.cell_center(cols, 0)
    _, ys = onto.cell_center(0, rows)
    src_cols, _ = grid.world_to_cell(xs, 0.0)
    _, src_rows = grid.world_to_cell(0.0, ys)
    out = np.full((onto.height, onto.width), -1, dtype=np.int8)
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


def _shifted(grid: CSpaceGrid, onto: CSpaceGrid, dc: int, dr: int) -> np.ndarray:
    """Whole-cell offset: one slice copy of the overlap instead of a gather per cell."""
    out = np.full((onto.height, onto.width), -1, dtype=np.int8)
    c0, c1 = max(0, dc), min(onto.width, dc + grid.width)
    r0, r1 = max(0, dr), min(onto.height, dr + grid.height)
    if c0 < c1 and r0 < r1:
        out[r0:r1, c0:c1] = grid.cells[r0 - dr:r1 - dr, c0 - dc:c1 - dc]
    return out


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


def _inside(polygon: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Even-odd rule, vectorised over points."""
    x, y = points[:, 0:1], points[:, 1:2]
    ax, ay = polygon[:, 0], polygon[:, 1]
    bx, by = np.roll(ax, -1), np.roll(ay, -1)
    crosses = (ay > y) != (by > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        x_at = ax + (y - ay) * (bx - ax) / (by - ay)
    return np.count_nonzero(crosses & (x < x_at), axis=1) % 2 == 1


def footprint_cost(grid: CSpaceGrid, poses: np.ndarray, samples: np.ndarray,
                   outside: int = -1) -> np.ndarray:
    """Highest cell cost under the footprint at each pose.

    ``poses`` is (N, 3) of x, y, psi; ``samples`` comes from :func:`footprint_samples`
    (compute it once per robot). Unknown cells count -1, cells off the grid ``outside``.
    """
    poses = np.atleast_2d(np.asarray(poses, dtype=float))
    if len(poses) == 0:
        return np.zeros(0, dtype=np.int16)
    c, s = np.cos(poses[:, 2:3]), np.sin(poses[:, 2:3])
    xs = poses[:, 0:1] + c * samples[:, 0] - s * samples[:, 1]
    ys = poses[:, 1:2] + s * samples[:, 0] + c * samples[:, 1]
    return grid.cost_at(xs, ys, outside).max(axis=1)
