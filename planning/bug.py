"""Bug2-style boundary following on a grid, for goals the map says cannot be reached.

From the reachable cell nearest the goal (which borders the obstacle in the way), walk
along the free side of the obstacle boundary keeping it on the left (a wall follower on
4-connected free cells), and leave where the walk meets the start–goal line ("m-line")
closer to the goal than where it started, as Bug2 does. The walk is bounded in length;
the planner replans on every map update, so following the boundary is how the robot looks
for an opening the map does not show yet.
"""

from __future__ import annotations

import numpy as np

# 4-connected headings, counter-clockwise: +x, +y, -x, -y as (dcol, drow)
_STEPS = ((1, 0), (0, 1), (-1, 0), (0, -1))


def follow_boundary(free: np.ndarray, start_cell: tuple[int, int], goal_xy: tuple[float, float],
                    mline_from: tuple[float, float], max_steps: int) -> np.ndarray:
    """Cells (K, 2) as (col, row) of a left-hand boundary walk from ``start_cell``.

    ``free`` is the (rows, cols) mask of passable cells; positions are in cell units.
    """
    rows, cols = free.shape

    def ok(c, r):
        return 0 <= c < cols and 0 <= r < rows and free[r, c]

    c, r = start_cell
    gx, gy = goal_xy
    # face the goal, then turn until the cell on our left is blocked (the obstacle)
    heading = int(np.argmax([(gx - c - 0.5) * dc + (gy - r - 0.5) * dr for dc, dr in _STEPS]))
    for _ in range(4):
        lc, lr = _STEPS[(heading + 1) % 4]
        if not ok(c + lc, r + lr):
            break
        heading = (heading + 3) % 4
    mx, my = mline_from
    ux, uy = gx - mx, gy - my
    d_start = np.hypot(gx - c - 0.5, gy - r - 0.5)
    path = [(c, r)]
    for _ in range(max_steps):
        for turn in (1, 0, 3, 2):  # left, straight, right, back: the wall stays on the left
            h = (heading + turn) % 4
            dc, dr = _STEPS[h]
            if ok(c + dc, r + dr):
                heading = h
                c, r = c + dc, r + dr
                break
        else:
            break  # boxed in a single cell
        path.append((c, r))
        px, py = c + 0.5 - mx, r + 0.5 - my
        on_mline = abs(px * uy - py * ux) <= 0.5 * max(abs(ux), abs(uy), 1e-9)
        if on_mline and np.hypot(gx - c - 0.5, gy - r - 0.5) < d_start - 1.0:
            break  # Bug2 leave point
        if len(path) > 2 and (c, r) == path[0] and heading == _initial(path):
            break  # went all the way round
    return np.array(path, dtype=np.int64)


def _initial(path):
    (c0, r0), (c1, r1) = path[0], path[1]
    return _STEPS.index((c1 - c0, r1 - r0))
