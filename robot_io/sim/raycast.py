"""Exact geometry kernels of the simulated world: ray casting, footprint collision, raster.

The world is three kinds of primitive: an occupancy grid (``grid[row, col]``, row = +y,
origin = world corner of cell (0, 0)), line segments (the edges of walls and boxes) and
circles (barrels). Rays are cast exactly: Amanatides–Woo DDA through the grid (every cell a
ray crosses is visited, so thin diagonals are never skipped) and closed-form intersections
with segments and circles. Collision tests are exact polygon–polygon and polygon–circle
tests, touching included. The kernels are numba ``@njit(cache=True)``: a 181-beam scan costs
tens of microseconds, which the simulator needs to run far faster than real time.
``raycast_numpy`` is the vectorised reference the benchmark and the tests compare against.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from optctl.core.kinematics import arc_step

INF = math.inf


# --------------------------------------------------------------------------- ray casting


@njit(cache=True, nogil=True)
def _cast_grid(ox, oy, dx, dy, max_range, grid, gox, goy, res):
    h, w = grid.shape
    if h == 0 or w == 0:
        return INF
    t0 = 0.0
    t1 = max_range
    x0, x1 = gox, gox + w * res
    y0, y1 = goy, goy + h * res
    # clip the ray to the grid's rectangle (slab method)
    if dx == 0.0:
        if ox < x0 or ox >= x1:
            return INF
    else:
        ta = (x0 - ox) / dx
        tb = (x1 - ox) / dx
        if ta > tb:
            ta, tb = tb, ta
        t0 = max(t0, ta)
        t1 = min(t1, tb)
    if dy == 0.0:
        if oy < y0 or oy >= y1:
            return INF
    else:
        ta = (y0 - oy) / dy
        tb = (y1 - oy) / dy
        if ta > tb:
            ta, tb = tb, ta
        t0 = max(t0, ta)
        t1 = min(t1, tb)
    if t0 > t1:
        return INF
    px = ox + dx * t0
    py = oy + dy * t0
    col = min(max(int(math.floor((px - gox) / res)), 0), w - 1)
    row = min(max(int(math.floor((py - goy) / res)), 0), h - 1)
    if dx > 0.0:
        step_c = 1
        tmax_x = (gox + (col + 1) * res - ox) / dx
        tdelta_x = res / dx
    elif dx < 0.0:
        step_c = -1
        tmax_x = (gox + col * res - ox) / dx
        tdelta_x = -res / dx
    else:
        step_c = 0
        tmax_x = INF
        tdelta_x = INF
    if dy > 0.0:
        step_r = 1
        tmax_y = (goy + (row + 1) * res - oy) / dy
        tdelta_y = res / dy
    elif dy < 0.0:
        step_r = -1
        tmax_y = (goy + row * res - oy) / dy
        tdelta_y = -res / dy
    else:
        step_r = 0
        tmax_y = INF
        tdelta_y = INF
    t = t0
    while True:
        if grid[row, col]:
            return t
        if tmax_x < tmax_y:
            t = tmax_x
            col += step_c
            tmax_x += tdelta_x
            if col < 0 or col >= w:
                return INF
        else:
            t = tmax_y
            row += step_r
            tmax_y += tdelta_y
            if row < 0 or row >= h:
                return INF
        if t > t1:
            return INF


@njit(cache=True, nogil=True)
def _cast_segments(ox, oy, dx, dy, best, segments):
    for i in range(segments.shape[0]):
        ax = segments[i, 0]
        ay = segments[i, 1]
        ex = segments[i, 2] - ax
        ey = segments[i, 3] - ay
        denom = dx * ey - dy * ex
        if denom == 0.0:
            continue
        fx = ax - ox
        fy = ay - oy
        t = (fx * ey - fy * ex) / denom
        if t < 0.0 or t >= best:
            continue
        s = (fx * dy - fy * dx) / denom
        if 0.0 <= s <= 1.0:
            best = t
    return best


@njit(cache=True, nogil=True)
def _cast_circles(ox, oy, dx, dy, best, circles):
    for i in range(circles.shape[0]):
        fx = ox - circles[i, 0]
        fy = oy - circles[i, 1]
        r = circles[i, 2]
        c = fx * fx + fy * fy - r * r
        if c <= 0.0:
            return 0.0  # the origin is inside a circle
        b = fx * dx + fy * dy
        disc = b * b - c
        if disc < 0.0 or b > 0.0:
            continue
        t = -b - math.sqrt(disc)
        if 0.0 <= t < best:
            best = t
    return best


@njit(cache=True, nogil=True)
def raycast_kernel(ox, oy, angles, max_range, grid, gox, goy, res, segments, circles):
    """Range of the first hit along each angle (inf when none within ``max_range``)."""
    n = angles.shape[0]
    out = np.empty(n)
    for k in range(n):
        dx = math.cos(angles[k])
        dy = math.sin(angles[k])
        best = _cast_grid(ox, oy, dx, dy, max_range, grid, gox, goy, res)
        best = _cast_segments(ox, oy, dx, dy, min(best, max_range + 1e-12), segments)
        best = _cast_circles(ox, oy, dx, dy, best, circles)
        out[k] = best if best <= max_range else INF
    return out


def raycast_numpy(ox, oy, angles, max_range, grid, gox, goy, res, segments, circles):
    """Vectorised numpy reference of :func:`raycast_kernel` (same results, slower)."""
    angles = np.asarray(angles, dtype=np.float64)
    dx, dy = np.cos(angles), np.sin(angles)
    best = np.full(angles.shape, np.inf)
    if len(segments):
        ax, ay = segments[:, 0], segments[:, 1]
        ex, ey = segments[:, 2] - ax, segments[:, 3] - ay
        denom = dx[:, None] * ey - dy[:, None] * ex
        fx, fy = ax - ox, ay - oy
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (fx * ey - fy * ex) / denom
            s = (fx * dy[:, None] - fy * dx[:, None]) / denom
        hit = (denom != 0) & (t >= 0) & (s >= 0) & (s <= 1)
        best = np.minimum(best, np.where(hit, t, np.inf).min(axis=1))
    if len(circles):
        fx, fy = ox - circles[:, 0], oy - circles[:, 1]
        c = fx * fx + fy * fy - circles[:, 2] ** 2
        b = fx * dx[:, None] + fy * dy[:, None]
        disc = b * b - c
        with np.errstate(invalid="ignore"):
            t = -b - np.sqrt(disc)
        hit = (disc >= 0) & (b <= 0) & (t >= 0)
        t = np.where(c <= 0, 0.0, np.where(hit, t, np.inf))
        best = np.minimum(best, t.min(axis=1))
    if grid.size:
        best = np.minimum(best, _grid_numpy(ox, oy, dx, dy, max_range, grid, gox, goy, res))
    return np.where(best <= max_range, best, np.inf)


def _grid_numpy(ox, oy, dx, dy, max_range, grid, gox, goy, res):
    """DDA of every beam at once: one numpy step per cell boundary crossed."""
    h, w = grid.shape
    n = dx.shape[0]
    with np.errstate(divide="ignore", invalid="ignore"):
        tx = np.where(dx != 0, np.stack([(gox - ox) / dx, (gox + w * res - ox) / dx]), np.nan)
        ty = np.where(dy != 0, np.stack([(goy - oy) / dy, (goy + h * res - oy) / dy]), np.nan)
    inside_x = (ox >= gox) & (ox < gox + w * res)
    inside_y = (oy >= goy) & (oy < goy + h * res)
    t0 = np.maximum.reduce([np.zeros(n),
                            np.where(dx != 0, tx.min(0), np.where(inside_x, 0, np.inf)),
                            np.where(dy != 0, ty.min(0), np.where(inside_y, 0, np.inf))])
    t1 = np.minimum.reduce([np.full(n, max_range),
                            np.where(dx != 0, tx.max(0), np.where(inside_x, np.inf, -np.inf)),
                            np.where(dy != 0, ty.max(0), np.where(inside_y, np.inf, -np.inf))])
    out = np.full(n, np.inf)
    live = t0 <= t1
    col = np.clip(np.floor((ox + dx * t0 - gox) / res), 0, w - 1).astype(np.int64)
    row = np.clip(np.floor((oy + dy * t0 - goy) / res), 0, h - 1).astype(np.int64)
    step_c, step_r = np.sign(dx).astype(np.int64), np.sign(dy).astype(np.int64)
    with np.errstate(divide="ignore", invalid="ignore"):
        tmax_x = np.where(dx != 0, (gox + (col + (dx > 0)) * res - ox) / dx, np.inf)
        tmax_y = np.where(dy != 0, (goy + (row + (dy > 0)) * res - oy) / dy, np.inf)
        tdx = np.where(dx != 0, res / np.abs(dx), np.inf)
        tdy = np.where(dy != 0, res / np.abs(dy), np.inf)
    t = t0.copy()
    while live.any():
        hit = live & grid[row, col].astype(bool)
        out[hit] = t[hit]
        live &= ~hit
        along_x = tmax_x < tmax_y
        t = np.where(along_x, tmax_x, tmax_y)
        col = np.where(along_x, col + step_c, col)
        row = np.where(along_x, row, row + step_r)
        tmax_x = np.where(along_x, tmax_x + tdx, tmax_x)
        tmax_y = np.where(along_x, tmax_y, tmax_y + tdy)
        live &= (col >= 0) & (col < w) & (row >= 0) & (row < h) & (t <= t1)
        col = np.clip(col, 0, w - 1)
        row = np.clip(row, 0, h - 1)
    return out


# --------------------------------------------------------------------------- collisions


@njit(cache=True, nogil=True)
def _orient(ax, ay, bx, by, cx, cy):
    v = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)
    return 1 if v > 0.0 else (-1 if v < 0.0 else 0)


@njit(cache=True, nogil=True)
def _on_segment(ax, ay, bx, by, px, py):
    return min(ax, bx) <= px <= max(ax, bx) and min(ay, by) <= py <= max(ay, by)


@njit(cache=True, nogil=True)
def _segments_touch(ax, ay, bx, by, cx, cy, dx, dy):
    o1 = _orient(ax, ay, bx, by, cx, cy)
    o2 = _orient(ax, ay, bx, by, dx, dy)
    o3 = _orient(cx, cy, dx, dy, ax, ay)
    o4 = _orient(cx, cy, dx, dy, bx, by)
    if o1 != o2 and o3 != o4:
        return True
    return ((o1 == 0 and _on_segment(ax, ay, bx, by, cx, cy))
            or (o2 == 0 and _on_segment(ax, ay, bx, by, dx, dy))
            or (o3 == 0 and _on_segment(cx, cy, dx, dy, ax, ay))
            or (o4 == 0 and _on_segment(cx, cy, dx, dy, bx, by)))


@njit(cache=True, nogil=True)
def _point_in_polygon(px, py, poly):
    inside = False
    n = poly.shape[0]
    j = n - 1
    for i in range(n):
        xi, yi = poly[i, 0], poly[i, 1]
        xj, yj = poly[j, 0], poly[j, 1]
        if (yi > py) != (yj > py) and px < (xj - xi) * (py - yi) / (yj - yi) + xi:
            inside = not inside
        j = i
    return inside


@njit(cache=True, nogil=True)
def polygons_touch(a, b):
    """True if polygons ``a`` (n,2) and ``b`` (m,2) overlap or touch (any shape)."""
    n, m = a.shape[0], b.shape[0]
    for i in range(n):
        i2 = (i + 1) % n
        for j in range(m):
            j2 = (j + 1) % m
            if _segments_touch(a[i, 0], a[i, 1], a[i2, 0], a[i2, 1],
                               b[j, 0], b[j, 1], b[j2, 0], b[j2, 1]):
                return True
    return _point_in_polygon(a[0, 0], a[0, 1], b) or _point_in_polygon(b[0, 0], b[0, 1], a)


@njit(cache=True, nogil=True)
def _segment_distance2(px, py, ax, ay, bx, by):
    ex, ey = bx - ax, by - ay
    l2 = ex * ex + ey * ey
    s = 0.0 if l2 == 0.0 else min(1.0, max(0.0, ((px - ax) * ex + (py - ay) * ey) / l2))
    qx, qy = ax + s * ex - px, ay + s * ey - py
    return qx * qx + qy * qy


@njit(cache=True, nogil=True)
def polygon_touches_circle(poly, cx, cy, r):
    if _point_in_polygon(cx, cy, poly):
        return True
    n = poly.shape[0]
    for i in range(n):
        i2 = (i + 1) % n
        if _segment_distance2(cx, cy, poly[i, 0], poly[i, 1], poly[i2, 0], poly[i2, 1]) <= r * r:
            return True
    return False


@njit(cache=True, nogil=True)
def collides_kernel(poly, quads, circles, grid, gox, goy, res):
    """True if polygon ``poly`` touches a quad (Q,4,2), a circle (K,3) or an occupied cell."""
    xmin, xmax = poly[:, 0].min(), poly[:, 0].max()
    ymin, ymax = poly[:, 1].min(), poly[:, 1].max()
    for q in range(quads.shape[0]):
        quad = quads[q]
        if (quad[:, 0].max() < xmin or quad[:, 0].min() > xmax
                or quad[:, 1].max() < ymin or quad[:, 1].min() > ymax):
            continue
        if polygons_touch(poly, quad):
            return True
    for k in range(circles.shape[0]):
        cx, cy, r = circles[k, 0], circles[k, 1], circles[k, 2]
        if cx + r < xmin or cx - r > xmax or cy + r < ymin or cy - r > ymax:
            continue
        if polygon_touches_circle(poly, cx, cy, r):
            return True
    h, w = grid.shape
    if h == 0:
        return False
    c0 = max(int(math.floor((xmin - gox) / res)), 0)
    c1 = min(int(math.floor((xmax - gox) / res)), w - 1)
    r0 = max(int(math.floor((ymin - goy) / res)), 0)
    r1 = min(int(math.floor((ymax - goy) / res)), h - 1)
    cell = np.empty((4, 2))
    for row in range(r0, r1 + 1):
        for col in range(c0, c1 + 1):
            if not grid[row, col]:
                continue
            x0 = gox + col * res
            y0 = goy + row * res
            cell[0, 0], cell[0, 1] = x0, y0
            cell[1, 0], cell[1, 1] = x0 + res, y0
            cell[2, 0], cell[2, 1] = x0 + res, y0 + res
            cell[3, 0], cell[3, 1] = x0, y0 + res
            if polygons_touch(poly, cell):
                return True
    return False


# --------------------------------------------------------------------------- rasterising


@njit(cache=True, nogil=True)
def rasterize_kernel(out, ox, oy, res, quads, circles, grid, gox, goy, gres):
    """Set ``out[row, col] = 100`` for every output cell whose interior meets an obstacle."""
    h, w = out.shape
    shrink = 1e-9 * res
    cell = np.empty((4, 2))
    for q in range(quads.shape[0]):
        quad = quads[q]
        c0 = max(int(math.floor((quad[:, 0].min() - ox) / res)), 0)
        c1 = min(int(math.floor((quad[:, 0].max() - ox) / res)), w - 1)
        r0 = max(int(math.floor((quad[:, 1].min() - oy) / res)), 0)
        r1 = min(int(math.floor((quad[:, 1].max() - oy) / res)), h - 1)
        for row in range(r0, r1 + 1):
            for col in range(c0, c1 + 1):
                x0 = ox + col * res + shrink
                y0 = oy + row * res + shrink
                x1 = ox + (col + 1) * res - shrink
                y1 = oy + (row + 1) * res - shrink
                cell[0, 0], cell[0, 1] = x0, y0
                cell[1, 0], cell[1, 1] = x1, y0
                cell[2, 0], cell[2, 1] = x1, y1
                cell[3, 0], cell[3, 1] = x0, y1
                if polygons_touch(cell, quad):
                    out[row, col] = 100
    for k in range(circles.shape[0]):
        cx, cy, r = circles[k, 0], circles[k, 1], circles[k, 2]
        c0 = max(int(math.floor((cx - r - ox) / res)), 0)
        c1 = min(int(math.floor((cx + r - ox) / res)), w - 1)
        r0 = max(int(math.floor((cy - r - oy) / res)), 0)
        r1 = min(int(math.floor((cy + r - oy) / res)), h - 1)
        for row in range(r0, r1 + 1):
            for col in range(c0, c1 + 1):
                nx = min(max(cx, ox + col * res), ox + (col + 1) * res) - cx
                ny = min(max(cy, oy + row * res), oy + (row + 1) * res) - cy
                if nx * nx + ny * ny < r * r:
                    out[row, col] = 100
    gh, gw = grid.shape
    eps = 1e-9
    for grow in range(gh):
        for gcol in range(gw):
            if not grid[grow, gcol]:
                continue
            c0 = max(int(math.floor((gox + gcol * gres - ox) / res + eps)), 0)
            c1 = min(int(math.ceil((gox + (gcol + 1) * gres - ox) / res - eps)) - 1, w - 1)
            r0 = max(int(math.floor((goy + grow * gres - oy) / res + eps)), 0)
            r1 = min(int(math.ceil((goy + (grow + 1) * gres - oy) / res - eps)) - 1, h - 1)
            for row in range(r0, r1 + 1):
                for col in range(c0, c1 + 1):
                    out[row, col] = 100


# --------------------------------------------------------------------------- motion sweep


#: the robot's own arc step (:func:`optctl.core.kinematics.arc_step`), compiled
_arc = njit(cache=True)(arc_step)


@njit(cache=True, nogil=True)
def _placed(footprint, x, y, psi, out):
    c, s = math.cos(psi), math.sin(psi)
    for i in range(footprint.shape[0]):
        out[i, 0] = x + c * footprint[i, 0] - s * footprint[i, 1]
        out[i, 1] = y + s * footprint[i, 0] + c * footprint[i, 1]
    return out


@njit(cache=True, nogil=True)
def free_fraction_kernel(footprint, x, y, psi, speed, spin, dt, quads, circles, grid, gox,
                         goy, res, iterations):
    """Largest fraction f of a constant (speed, spin) step whose end pose is free: 1.0 when
    the step's end is free, else bisected to 2**-iterations (0.0: blocked at once)."""
    poly = np.empty_like(footprint)
    ex, ey, epsi = _arc(x, y, psi, speed, spin, dt)
    if not collides_kernel(_placed(footprint, ex, ey, epsi, poly), quads, circles, grid,
                           gox, goy, res):
        return 1.0
    lo, hi = 0.0, 1.0
    for _ in range(iterations):
        mid = 0.5 * (lo + hi)
        ex, ey, epsi = _arc(x, y, psi, speed, spin, mid * dt)
        if collides_kernel(_placed(footprint, ex, ey, epsi, poly), quads, circles, grid,
                           gox, goy, res):
            hi = mid
        else:
            lo = mid
    return lo
