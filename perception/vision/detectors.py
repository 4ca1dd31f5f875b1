"""Colour detectors for the vision mapper: orange barrels, white lines on grass, any colour.

Each detector is a plain function of a BGR image (no bus, no camera model), so it can be
checked on still frames (``optctl vision``) and reused by the mapper.

- Orange objects: an HSV threshold (wide enough for a barrel in shade), connected
  components cut where a barrel stands in front of another (a step in the blob's bottom
  edge), then merged across the white stripes of a construction barrel: two orange bands
  belong to one object when they are centred on each other, of similar width, and the gap
  between them is no taller than the bands. The footprint is the lowest pixel of every
  column in the object's bottom band that has ground below it -- where the object stands.
- White lines on grass: painted lines are thin, brighter than the grass around them in
  every channel, and neutral or bluish where grass is green or yellow and soil is red. The
  test runs on a copy reduced to ``line_work_width_px`` (grass blades average out, lines of
  a few centimetres survive), against a median background, only where grass dominates the
  neighbourhood and not on bright neutral areas wider than a line (sky, white barrels,
  walls, a barrel's stripes), keeping connected strokes at least ``line_min_length_frac``
  of the width long.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class DetectorSettings:
    """Thresholds of the detectors (OpenCV HSV: hue 0..179, saturation and value 0..255).

    ``line_*_px`` are pixels of the working copy (``line_work_width_px`` wide); ``*_frac``
    are fractions of the image (area, width or an object's height).
    """

    orange_hue_max: int = 22
    orange_hue_wrap_min: int = 165
    orange_sat_min: int = 110
    orange_val_min: int = 50
    min_object_area_frac: float = 2e-4
    stripe_gap_ratio: float = 1.5
    footprint_band_frac: float = 0.12
    line_work_width_px: int = 320
    line_background_px: int = 21
    line_max_width_px: int = 15
    line_contrast_min: int = 12
    line_blue_contrast_min: int = 0
    line_sat_max: int = 110
    line_min_length_frac: float = 0.045
    grass_fraction_min: float = 0.25
    grass_window_frac: float = 0.13


@dataclass(frozen=True)
class DetectedObject:
    """One object in pixel coordinates; ``footprint`` is (N, 2) (u, v) ground-contact pixels."""

    box: tuple[int, int, int, int]  # x, y, width, height
    area_px: int
    footprint: np.ndarray


def valid_mask(image: np.ndarray) -> np.ndarray:
    """Pixels that carry image content: not the black border an undistortion remap leaves."""
    b, g, r = cv2.split(image)
    return cv2.max(cv2.max(b, g), r) > 10


def hsv_range_mask(hsv: np.ndarray, lo: tuple[int, int, int],
                   hi: tuple[int, int, int]) -> np.ndarray:
    """HSV in [lo, hi]; a hue range with lo > hi wraps through red (e.g. 170..10)."""
    (h_lo, s_lo, v_lo), (h_hi, s_hi, v_hi) = lo, hi
    if h_lo <= h_hi:
        return cv2.inRange(hsv, (h_lo, s_lo, v_lo), (h_hi, s_hi, v_hi)) > 0
    return (cv2.inRange(hsv, (h_lo, s_lo, v_lo), (179, s_hi, v_hi))
            | cv2.inRange(hsv, (0, s_lo, v_lo), (h_hi, s_hi, v_hi))) > 0


def orange_mask(hsv: np.ndarray, s: DetectorSettings) -> np.ndarray:
    return hsv_range_mask(hsv, (s.orange_hue_wrap_min, s.orange_sat_min, s.orange_val_min),
                          (s.orange_hue_max, 255, 255))


class _UnionFind:
    def __init__(self, n: int):
        self.parent = list(range(n))

    def find(self, i: int) -> int:
        while self.parent[i] != i:
            self.parent[i] = self.parent[self.parent[i]]
            i = self.parent[i]
        return i

    def union(self, a: int, b: int) -> None:
        self.parent[self.find(a)] = self.find(b)


def _stacked(boxes: np.ndarray, gap_ratio: float) -> np.ndarray:
    """Pairs of boxes (x, y, w, h) one above the other, as bands of one striped object:
    centred on each other, of similar width, the gap no taller than the bands."""
    x, y, w, h = (boxes[:, i, None].astype(np.float64) for i in range(4))
    xt, yt, wt, ht = x.T, y.T, w.T, h.T
    wide, narrow = np.maximum(w, wt), np.minimum(w, wt)
    aligned = np.abs((x + w / 2) - (xt + wt / 2)) <= 0.25 * wide
    gap = np.maximum(y, yt) - np.minimum(y + h, yt + ht)
    close = gap <= gap_ratio * np.maximum(np.minimum(h, ht), 0.25 * narrow)
    return aligned & (narrow >= 0.6 * wide) & close


def _contained(boxes: np.ndarray) -> np.ndarray:
    """``[a, b]``: box a lies mostly (> 60 % of its area) inside box b (a band cut by a
    stake in front of the barrel)."""
    x, y, w, h = (boxes[:, i, None].astype(np.float64) for i in range(4))
    ix = np.minimum(x + w, (x + w).T) - np.maximum(x, x.T)
    iy = np.minimum(y + h, (y + h).T) - np.maximum(y, y.T)
    inside = (ix > 0) & (iy > 0) & (ix * iy > 0.6 * w * h)
    np.fill_diagonal(inside, False)
    return inside


def objects_from_mask(mask: np.ndarray, s: DetectorSettings, merge_stripes: bool = True,
                      ground: np.ndarray | None = None
                      ) -> tuple[list[DetectedObject], np.ndarray]:
    """Objects of a binary mask and the label image (0 = none, k = object k).

    ``ground`` marks pixels that may be the ground an object stands on (see
    :func:`_footprint`); by default anything outside ``mask``.

    With ``merge_stripes`` a blob is first cut where two objects, one behind the other,
    touch in the image (:func:`_split_columns`); the pieces are then joined into objects
    across white stripes (:func:`_stacked`) and stakes in front (:func:`_contained`).
    Piece 0 is the background, never joined.
    """
    m = mask.astype(np.uint8)
    m = cv2.morphologyEx(m, cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
    ground = ~mask if ground is None else ground
    n, labels, stats, _ = cv2.connectedComponentsWithStats(m, connectivity=8)
    min_area = max(4, s.min_object_area_frac * mask.size)
    piece_labels = np.zeros(mask.shape, dtype=np.int32)
    boxes: list[tuple[int, int, int, int]] = [(0, 0, 0, 0)]  # piece 0 = background
    areas = [0]
    for i in range(1, n):
        if stats[i, 4] < min_area * 0.25:
            continue
        x, y, w, h = (int(v) for v in stats[i, :4])
        sub = labels[y:y + h, x:x + w] == i
        for c0, c1 in _split_columns(sub) if merge_stripes else [(0, w)]:
            part = sub[:, c0:c1]
            rows = np.nonzero(part.any(axis=1))[0]
            piece_labels[y:y + h, x + c0:x + c1][part] = len(boxes)
            boxes.append((x + c0, y + int(rows[0]), c1 - c0, int(rows[-1] - rows[0]) + 1))
            areas.append(int(part.sum()))
    pieces = list(range(1, len(boxes)))
    groups = _UnionFind(len(boxes))
    if merge_stripes and pieces:
        for a, b in zip(*np.nonzero(np.triu(_stacked(np.array(boxes), s.stripe_gap_ratio),
                                            1)), strict=True):
            if a and b:
                groups.union(int(a), int(b))
    members = _groups(pieces, groups)
    while merge_stripes and len(members) > 1:  # pieces inside a larger object's box join it
        keys = list(members)
        inside = _contained(np.array([_union_box([boxes[i] for i in members[k]])
                                      for k in keys]))
        if not inside.any():
            break
        for a, b in zip(*np.nonzero(inside), strict=True):
            groups.union(keys[a], keys[b])
        members = _groups(pieces, groups)
    out_labels = np.zeros(mask.shape, dtype=np.int32)
    objects: list[DetectedObject] = []
    for parts in members.values():
        area = sum(areas[i] for i in parts)
        if area < min_area:
            continue
        x0, y0, w, h = _union_box([boxes[i] for i in parts])
        sub = np.isin(piece_labels[y0:y0 + h, x0:x0 + w], parts)
        # a whole barrel's bottom is one arc: a step in it is a second barrel behind
        for c0, c1 in _split_columns(sub, 1 / 6, 0.2) if merge_stripes else [(0, w)]:
            part = sub[:, c0:c1]
            rows = np.nonzero(part.any(axis=1))[0]
            top, bottom = int(rows[0]), int(rows[-1]) + 1
            objects.append(DetectedObject(
                (x0 + c0, y0 + top, c1 - c0, bottom - top), int(part.sum()),
                _footprint(part[top:bottom], x0 + c0, y0 + top, s.footprint_band_frac,
                           ground)))
            out_labels[y0:y0 + h, x0 + c0:x0 + c1][part] = len(objects)
    return objects, out_labels


def _split_columns(sub: np.ndarray, step_frac: float = 0.25,
                   width_frac: float = 0.35) -> list[tuple[int, int]]:
    """Column ranges of objects standing one behind the other in one orange blob.

    A barrel's band has a smooth bottom edge; where the lowest pixel jumps by more than
    ``step_frac`` of the blob's height between neighbouring columns, and both sides are at
    least ``width_frac`` of it wide (objects themselves), a farther object begins.
    """
    h, w = sub.shape
    min_width = max(3, width_frac * h)
    if w < 2 * min_width:
        return [(0, w)]
    has = sub.any(axis=0)
    lowest = np.where(has, h - 1 - np.argmax(sub[::-1], axis=0), -1)
    jumps = np.nonzero(np.abs(np.diff(lowest)) > max(3, step_frac * h))[0] + 1
    cuts = [0]
    for j in jumps:
        if j - cuts[-1] >= min_width and w - j >= min_width:
            cuts.append(int(j))
    cuts.append(w)
    return [(a, b) for a, b in zip(cuts[:-1], cuts[1:], strict=True) if has[a:b].any()]


def _groups(blobs: list[int], groups: _UnionFind) -> dict[int, list[int]]:
    members: dict[int, list[int]] = {}
    for i in blobs:
        members.setdefault(groups.find(i), []).append(i)
    return members


def _union_box(boxes) -> tuple[int, int, int, int]:
    x0 = min(b[0] for b in boxes)
    y0 = min(b[1] for b in boxes)
    x1 = max(b[0] + b[2] for b in boxes)
    y1 = max(b[1] + b[3] for b in boxes)
    return x0, y0, x1 - x0, y1 - y0


def _footprint(sub: np.ndarray, x0: int, y0: int, band_frac: float,
               ground: np.ndarray | None) -> np.ndarray:
    """Lowest pixel of each column where the object stands on the ground.

    A column counts when its lowest pixel lies in the object's bottom band and the pixel
    two rows below it is ``ground`` (inside the image, neither the object's colour nor a
    white stripe): a barrel whose foot is hidden by another object in front, cut off by
    the image's edge, or seen only down to a white stripe gives no footprint there.
    """
    h = sub.shape[0]
    has = sub.any(axis=0)
    lowest = h - 1 - np.argmax(sub[::-1], axis=0)
    bottom = lowest[has].max()
    keep = has & (lowest >= bottom - max(2.0, band_frac * h))
    cols = np.nonzero(keep)[0]
    u, v = cols + x0, lowest[cols] + y0
    if ground is not None:
        below = v + 2
        inside = below < ground.shape[0]
        ok = np.zeros(len(u), dtype=bool)
        ok[inside] = ground[below[inside], u[inside]]
        u, v = u[ok], v[ok]
    return np.column_stack([u, v]).astype(np.int32)


def detect_orange(image: np.ndarray, s: DetectorSettings | None = None,
                  hsv: np.ndarray | None = None):
    """Orange objects (one per barrel) and their label image."""
    s = s or DetectorSettings()
    hsv = cv2.cvtColor(image, cv2.COLOR_BGR2HSV) if hsv is None else hsv
    orange = orange_mask(hsv, s)
    white = cv2.inRange(hsv, (0, 0, 120), (179, 60, 255)) > 0
    return objects_from_mask(orange, s, merge_stripes=True, ground=~(orange | white))


def detect_color(image: np.ndarray, lo: tuple[int, int, int], hi: tuple[int, int, int],
                 s: DetectorSettings | None = None, hsv: np.ndarray | None = None):
    """Objects of any HSV colour range (no stripe merging) and their label image."""
    s = s or DetectorSettings()
    hsv = cv2.cvtColor(image, cv2.COLOR_BGR2HSV) if hsv is None else hsv
    return objects_from_mask(hsv_range_mask(hsv, lo, hi), s, merge_stripes=False)


def _background(channel: np.ndarray, window_px: int) -> np.ndarray:
    """Median over ``window_px``, computed at half resolution (it is smooth) and upsampled."""
    h, w = channel.shape
    half = cv2.resize(channel, (max(1, w // 2), max(1, h // 2)), interpolation=cv2.INTER_AREA)
    return cv2.resize(cv2.medianBlur(half, max(3, (window_px // 2) | 1)), (w, h),
                      interpolation=cv2.INTER_LINEAR)


def detect_lines(image: np.ndarray, s: DetectorSettings | None = None,
                 exclude: list[tuple[int, int, int, int]] = ()) -> tuple[np.ndarray, float]:
    """Mask of painted-line pixels at the working scale, and that scale (work / full).

    ``exclude`` (full-resolution boxes x, y, w, h) removes pixels known to be something
    else, such as detected barrels whose white stripes would otherwise read as paint.
    """
    s = s or DetectorSettings()
    scale = min(1.0, s.line_work_width_px / image.shape[1])
    small = image if scale == 1.0 else cv2.resize(image, None, fx=scale, fy=scale,
                                                  interpolation=cv2.INTER_AREA)
    valid = valid_mask(small).astype(np.uint8)
    valid_core = cv2.erode(valid, np.ones((5, 5), np.uint8)) > 0
    b, g, r = cv2.split(small)
    white = cv2.min(cv2.min(b, g), r)
    blue = cv2.addWeighted(b, 1.0, cv2.addWeighted(g, 0.5, r, 0.5, 0.0), -1.0, 128.0)
    k_line = s.line_max_width_px | 1
    contrast = cv2.subtract(white, _background(white, s.line_background_px))
    blue_contrast = cv2.subtract(blue, _background(blue, s.line_background_px))
    hsv = cv2.cvtColor(small, cv2.COLOR_BGR2HSV)
    # grass: green to yellow, or the grey it turns under an overcast white balance
    grass = (cv2.inRange(hsv, (8, 25, 0), (95, 255, 255))
             | cv2.inRange(hsv, (0, 0, 0), (179, 40, 130))).astype(np.float32) / 255.0
    win = max(3, int(s.grass_window_frac * small.shape[1]) | 1)
    grass_frac = cv2.blur(grass, (win, win)) / np.maximum(
        cv2.blur(valid.astype(np.float32), (win, win)), 1e-3)
    # sky, white barrels and walls are bright and neutral too, but wider than any line:
    # what survives an opening by a square of the widest line is not paint
    neutral = ((blue >= 123) & (white >= 120)).astype(np.uint8)
    square = np.ones((k_line, k_line), np.uint8)
    wide = cv2.dilate(cv2.morphologyEx(neutral, cv2.MORPH_OPEN, square), square) > 0
    mask = ((contrast > s.line_contrast_min) & (blue_contrast > s.line_blue_contrast_min)
            & (hsv[..., 1] < s.line_sat_max) & (grass_frac > s.grass_fraction_min)
            & valid_core & ~wide)
    for x, y, w, h in exclude:  # grown by 15 %, at the working scale
        mx, my = 0.15 * w + 1, 0.15 * h + 1
        mask[max(0, int((y - my) * scale)):int((y + h + my) * scale) + 1,
             max(0, int((x - mx) * scale)):int((x + w + mx) * scale) + 1] = False
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8),
                                                           connectivity=8)
    length = np.hypot(stats[:, 2], stats[:, 3])
    keep = length >= s.line_min_length_frac * small.shape[1]
    keep[0] = False
    return keep[labels], scale


def line_pixels(mask: np.ndarray, scale: float) -> np.ndarray:
    """Full-resolution (u, v) pixel centres of a working-scale line mask, (N, 2) float."""
    v, u = np.nonzero(mask)
    return np.column_stack([(u + 0.5) / scale - 0.5, (v + 0.5) / scale - 0.5])


@dataclass(frozen=True)
class Detections:
    """Everything found in one image."""

    objects: list[DetectedObject]
    labels: np.ndarray
    line_mask: np.ndarray
    line_scale: float
    colour_objects: list[DetectedObject]

    @property
    def line_pixel_count(self) -> int:
        """Line pixels counted at full resolution (each working pixel covers 1/scale^2)."""
        return int(round(np.count_nonzero(self.line_mask) / self.line_scale ** 2))


def detect_all(image: np.ndarray, s: DetectorSettings | None = None, orange: bool = True,
               lines: bool = True, colour: tuple | None = None) -> Detections:
    """Run the enabled detectors; lines exclude the boxes of orange objects."""
    s = s or DetectorSettings()
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise ValueError(f"expected an 8-bit BGR image, got shape {image.shape} "
                         f"{image.dtype}")
    hsv = cv2.cvtColor(image, cv2.COLOR_BGR2HSV)
    objects, labels = detect_orange(image, s, hsv) if orange else ([], None)
    colour_objects = detect_color(image, colour[0], colour[1], s, hsv)[0] if colour else []
    if lines:
        line_mask, scale = detect_lines(image, s, [o.box for o in objects + colour_objects])
    else:
        line_mask, scale = np.zeros((1, 1), bool), 1.0
    if labels is None:
        labels = np.zeros(image.shape[:2], np.int32)
    return Detections(objects, labels, line_mask, scale, colour_objects)


def draw_overlay(image: np.ndarray, det: Detections) -> np.ndarray:
    """A copy of ``image`` with line pixels in cyan, object boxes in magenta, footprints red."""
    out = image.copy()
    if det.line_mask.any():
        full = cv2.resize(det.line_mask.astype(np.uint8), (image.shape[1], image.shape[0]),
                          interpolation=cv2.INTER_NEAREST) > 0
        out[full] = (255, 255, 0)
    for k, obj in enumerate(det.objects + det.colour_objects):
        x, y, w, h = obj.box
        cv2.rectangle(out, (x, y), (x + w - 1, y + h - 1), (255, 0, 255), 2)
        cv2.putText(out, str(k + 1), (x, max(12, y - 4)), cv2.FONT_HERSHEY_SIMPLEX, 0.6,
                    (255, 0, 255), 2)
        out[obj.footprint[:, 1], obj.footprint[:, 0]] = (0, 0, 255)
    return out
