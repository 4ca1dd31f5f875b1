"""numba kernels of the vision mapper, for the per-frame work where a numpy or OpenCV pass
over the whole image or window would be mostly wasted. Each gives exactly what the
OpenCV/numpy expression it replaces gives (the tests compare them).

- Colour: :func:`hsv_range` is ``cv2.cvtColor(BGR2HSV)`` then ``cv2.inRange`` in one pass,
  with OpenCV's own integer arithmetic (:func:`_hsv`), skipping pixels whose brightest
  channel cannot give a hue in range (most of the grass, for orange).
- Lines: the grass share (:func:`box_share_above`) and the median background
  (:func:`median_at`, under the pixels :func:`mark_sources` finds) only around the
  candidate pixels, often a few per cent of the image.
- Mapping: :func:`seen_cells` marks the cells of the fixed ground lattice a frame saw,
  :func:`window_updates` lists their log-odds steps for ``LogOddsGrid.apply``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


def _hsv_tables() -> tuple[np.ndarray, np.ndarray]:
    """OpenCV's 8-bit BGR -> HSV division tables (``color_hsv``: 12 fraction bits)."""
    i = np.arange(256, dtype=np.float64)
    with np.errstate(divide="ignore"):
        sdiv = np.where(i > 0, np.rint((255 << 12) / i), 0).astype(np.int64)
        hdiv = np.where(i > 0, np.rint((180 << 12) / (6.0 * i)), 0).astype(np.int64)
    return sdiv, hdiv


SDIV, HDIV = _hsv_tables()


@njit(cache=True, inline="always")
def _hsv(b, g, r, sdiv, hdiv):
    """OpenCV's 8-bit HSV (hue 0..179) of one BGR pixel, integer arithmetic and all."""
    v = max(b, g, r)
    diff = v - min(b, g, r)
    s = (diff * sdiv[v] + 2048) >> 12
    if v == r:
        h = g - b
    elif v == g:
        h = b - r + 2 * diff
    else:
        h = r - g + 4 * diff
    h = (h * hdiv[diff] + 2048) >> 12
    if h < 0:
        h += 180
    return h, s, v


@njit(cache=True, nogil=True)
def hsv_range(image, lo, hi, sdiv, hdiv, out):
    """``out`` (uint8) = 1 where the HSV of the BGR ``image`` lies in [``lo``, ``hi``]
    (hue wrapping through red when ``lo[0] > hi[0]``), as ``cv2.cvtColor`` then
    ``cv2.inRange`` would say, without the HSV image: the hue is computed only for pixels
    whose brightest channel can give a hue in range (red 150..30, green 30..90, blue
    90..150)."""
    wrap = lo[0] > hi[0]
    # which maximum channel can lead to a hue in range (hue intervals of each branch)
    red = wrap or lo[0] <= 30 or hi[0] >= 150
    green = (hi[0] >= 30 and lo[0] <= 90) if not wrap else (hi[0] >= 30 or lo[0] <= 90)
    blue = (hi[0] >= 90 and lo[0] <= 150) if not wrap else (hi[0] >= 90 or lo[0] <= 150)
    height, width = out.shape
    for y in range(height):
        for x in range(width):
            b = np.int64(image[y, x, 0])
            g = np.int64(image[y, x, 1])
            r = np.int64(image[y, x, 2])
            v = max(b, g, r)
            out[y, x] = 0
            if v < lo[2] or v > hi[2]:
                continue
            if not (red if v == r else green if v == g else blue):
                continue
            h, s, v = _hsv(b, g, r, sdiv, hdiv)
            if s < lo[1] or s > hi[1]:
                continue
            if wrap:
                if lo[0] > h > hi[0]:
                    continue
            elif h < lo[0] or h > hi[0]:
                continue
            out[y, x] = 1


@njit(cache=True, nogil=True)
def hsv_image(image, sdiv, hdiv):
    """The whole HSV image by :func:`_hsv`, for checking it against OpenCV."""
    out = np.empty(image.shape, dtype=np.uint8)
    for y in range(image.shape[0]):
        for x in range(image.shape[1]):
            h, s, v = _hsv(np.int64(image[y, x, 0]), np.int64(image[y, x, 1]),
                           np.int64(image[y, x, 2]), sdiv, hdiv)
            out[y, x, 0], out[y, x, 1], out[y, x, 2] = h, s, v
    return out


@njit(cache=True, nogil=True)
def _add_column(src, hist, x, y0, y1, sign, median, below):
    """Add (``sign`` 1) or remove (-1) the column ``x``, rows ``y0..y1`` (clamped into the
    image) from the histogram; returns the new count of values below ``median``."""
    h, w = src.shape
    xx = min(max(x, 0), w - 1)
    for yy in range(y0, y1 + 1):
        value = src[min(max(yy, 0), h - 1), xx]
        hist[value] += sign
        if value < median:
            below += sign
    return below


@njit(cache=True, nogil=True)
def median_at(src, want, ksize, out):
    """``out[y, x]`` = median of the ``ksize`` x ``ksize`` window of ``src`` (uint8) around
    every pixel with ``want[y, x]``, the image's edge rows and columns repeated beyond it,
    as ``cv2.medianBlur``; other pixels of ``out`` are left alone.

    Along a run of wanted pixels the window's histogram loses a column and gains one per
    step, and the median moves from its last value, keeping the count of values below it
    (Huang's running median)."""
    h, w = src.shape
    r = ksize // 2
    rank = (ksize * ksize) // 2
    hist = np.zeros(256, dtype=np.int32)
    for y in range(h):
        x = 0
        while x < w:
            if not want[y, x]:
                x += 1
                continue
            hist[:] = 0
            for dx in range(-r, r + 1):
                _add_column(src, hist, x + dx, y - r, y + r, 1, 0, 0)
            median, below = 0, 0
            while below + hist[median] <= rank:
                below += hist[median]
                median += 1
            out[y, x] = median
            x += 1
            while x < w and want[y, x]:
                below = _add_column(src, hist, x - r - 1, y - r, y + r, -1, median, below)
                below = _add_column(src, hist, x + r, y - r, y + r, 1, median, below)
                while below > rank:
                    median -= 1
                    below -= hist[median]
                while below + hist[median] <= rank:
                    below += hist[median]
                    median += 1
                out[y, x] = median
                x += 1


@njit(cache=True, nogil=True)
def mark_sources(ys, xs, height, width, need):
    """Set in ``need`` the pixels a bilinear resize from ``need``'s size to ``height`` x
    ``width`` reads for the pixels (``ys``, ``xs``): the two neighbours along each axis,
    and one more on each side against rounding."""
    hh, hw = need.shape
    ry, rx = hh / height, hw / width
    for i in range(ys.shape[0]):
        sy = int(math.floor((ys[i] + 0.5) * ry - 0.5))
        sx = int(math.floor((xs[i] + 0.5) * rx - 0.5))
        for yy in range(max(0, sy - 1), min(hh, sy + 3)):
            for xx in range(max(0, sx - 1), min(hw, sx + 3)):
                need[yy, xx] = True


@njit(cache=True, nogil=True)
def box_share_above(ys, xs, win, part, whole, threshold):
    """For the pixels (``ys``, ``xs``): is the ``win`` x ``win`` box mean of one 0/1 mask
    over that of another above ``threshold``? ``part`` and ``whole`` are ``cv2.integral``
    of the masks padded by ``win // 2`` (``BORDER_REFLECT_101``). The arithmetic is that of
    ``cv2.blur`` on float32 masks (box sums scaled in double, stored as float32) and of
    numpy dividing the two, the denominator at least 1e-3."""
    scale = 1.0 / (win * win)
    floor = np.float32(1e-3)
    limit = np.float32(threshold)
    out = np.empty(ys.shape[0], dtype=np.bool_)
    for i in range(ys.shape[0]):
        y, x = ys[i], xs[i]
        a = part[y + win, x + win] - part[y, x + win] - part[y + win, x] + part[y, x]
        b = whole[y + win, x + win] - whole[y, x + win] - whole[y + win, x] + whole[y, x]
        out[i] = np.float32(a * scale) / max(np.float32(b * scale), floor) > limit
    return out


@njit(cache=True, nogil=True)
def seen_cells(points, pixels, labels, frame, pose_x, pose_y, psi, origin_x, origin_y,
               inv_res, r0, c0, seen):
    """Mark in the window ``seen`` (top-left cell ``r0``, ``c0``) the cell of every base_link
    ``points[i]`` whose pixel ``pixels[i]`` (flat index) is not covered by an object
    (``labels`` 0) and carries content (brightest channel of ``frame`` above 10); returns
    how many points were visible."""
    c, s = math.cos(psi), math.sin(psi)
    flat_labels = labels.reshape(-1)
    flat_frame = frame.reshape(-1, 3)
    visible = 0
    for i in range(points.shape[0]):
        p = pixels[i]
        if flat_labels[p] != 0:
            continue
        if max(flat_frame[p, 0], flat_frame[p, 1], flat_frame[p, 2]) <= 10:
            continue
        x = pose_x + c * points[i, 0] - s * points[i, 1]
        y = pose_y + s * points[i, 0] + c * points[i, 1]
        seen[int(math.floor((y - origin_y) * inv_res)) - r0,
             int(math.floor((x - origin_x) * inv_res)) - c0] = True
        visible += 1
    return visible


@njit(cache=True, nogil=True)
def window_updates(seen, weight, r0, c0, miss, gain):
    """Grid rows, columns and log-odds steps ``miss + gain * weight`` (float32, as numpy
    computes them for a float32 ``weight``) of the set cells of the window ``seen``, in
    raster order."""
    n = 0
    h, w = seen.shape
    for r in range(h):
        for c in range(w):
            if seen[r, c]:
                n += 1
    rows = np.empty(n, dtype=np.int64)
    cols = np.empty(n, dtype=np.int64)
    deltas = np.empty(n, dtype=np.float32)
    miss32, gain32 = np.float32(miss), np.float32(gain)
    k = 0
    for r in range(h):
        for c in range(w):
            if seen[r, c]:
                rows[k] = r + r0
                cols[k] = c + c0
                deltas[k] = miss32 + gain32 * weight[r, c]
                k += 1
    return rows, cols, deltas
