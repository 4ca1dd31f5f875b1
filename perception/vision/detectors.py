"""Colour detectors for the vision mapper: orange barrels, white lines on grass, any colour.

Each detector is a plain function of a BGR image (no bus, no camera model), so it can be
checked on still frames (``optctl vision``) and reused by the mapper.

- Orange objects: an HSV threshold, then connected components merged across the white
  stripes of a construction barrel: two orange blobs belong to one object when they overlap
  horizontally and the vertical gap between them is no taller than the bands themselves.
  The footprint is the lowest mask pixel of every column in the object's bottom band --
  where the object touches the ground.
- White lines on grass: painted lines are thin, brighter than the grass around them in
  every channel, and neutral or bluish where grass is green or yellow and soil is red. The
  test runs on a copy reduced to ``line_work_width_px`` (grass blades average out, lines of
  a few centimetres survive), against a median background, only where grass dominates the
  neighbourhood (so sky, buildings and barrel stripes are not lines), keeping connected
  strokes at least ``line_min_length`` long.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class DetectorSettings:
    """Thresholds of the detectors (OpenCV HSV: hue 0..179, saturation and value 0..255)."""

    orange_hue_max: int = 22
    orange_hue_wrap_min: int = 170
    orange_sat_min: int = 120
    orange_val_min: int = 90
    min_object_area_frac: float = 2e-4
    stripe_gap_ratio: float = 1.5
    footprint_band_frac: float = 0.12
    line_work_width_px: int = 320
    line_background_px: int = 21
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
    return image.max(axis=2) > 10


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


def _stacked(a, b, gap_ratio: float) -> bool:
    """Two blobs (x, y, w, h) one above the other, as bands of one striped object."""
    ax, ay, aw, ah = a
    bx, by, bw, bh = b
    centre_offset = abs((ax + aw / 2) - (bx + bw / 2))
    if centre_offset > 0.25 * max(aw, bw) or min(aw, bw) < 0.6 * max(aw, bw):
        return False
    gap = max(ay, by) - min(ay + ah, by + bh)
    return gap <= gap_ratio * max(min(ah, bh), 0.25 * min(aw, bw))


def _contained(a, b) -> bool:
    """Box ``a`` lies mostly (> 60 % of its area) inside box ``b`` (a band cut by a stake)."""
    ax, ay, aw, ah = a
    bx, by, bw, bh = b
    ix = min(ax + aw, bx + bw) - max(ax, bx)
    iy = min(ay + ah, by + bh) - max(ay, by)
    return ix > 0 and iy > 0 and ix * iy > 0.6 * aw * ah


def objects_from_mask(mask: np.ndarray, s: DetectorSettings,
                      merge_stripes: bool = True) -> tuple[list[DetectedObject], np.ndarray]:
    """Objects of a binary mask (stripe-merged) and the label image (0 = none, k = object k)."""
    m = mask.astype(np.uint8)
    m = cv2.morphologyEx(m, cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
    n, labels, stats, _ = cv2.connectedComponentsWithStats(m, connectivity=8)
    min_area = max(4, s.min_object_area_frac * mask.size)
    blobs = [i for i in range(1, n) if stats[i, 4] >= min_area * 0.25]
    boxes = {i: tuple(int(v) for v in stats[i, :4]) for i in blobs}
    groups = _UnionFind(n)
    if merge_stripes:
        for j, a in enumerate(blobs):
            for b in blobs[j + 1:]:
                if _stacked(boxes[a], boxes[b], s.stripe_gap_ratio):
                    groups.union(a, b)
    members = _groups(blobs, groups)
    if merge_stripes:  # pieces inside a larger object's box (cut by a stake) join it
        changed = True
        while changed:
            changed = False
            group_boxes = {k: _union_box([boxes[i] for i in v]) for k, v in members.items()}
            for a in group_boxes:
                for b in group_boxes:
                    if a != b and _contained(group_boxes[a], group_boxes[b]):
                        groups.union(a, b)
                        changed = True
                        break
                if changed:
                    break
            members = _groups(blobs, groups)
    out_labels = np.zeros(mask.shape, dtype=np.int32)
    objects: list[DetectedObject] = []
    for parts in members.values():
        area = int(sum(stats[i, 4] for i in parts))
        if area < min_area:
            continue
        x0, y0, w, h = _union_box([boxes[i] for i in parts])
        x1, y1 = x0 + w, y0 + h
        sub = np.isin(labels[y0:y1, x0:x1], parts)
        for c0, c1 in _split_columns(sub) if merge_stripes else [(0, x1 - x0)]:
            piece = sub[:, c0:c1]
            rows = np.nonzero(piece.any(axis=1))[0]
            top, bottom = int(rows[0]), int(rows[-1]) + 1
            objects.append(DetectedObject(
                (x0 + c0, y0 + top, c1 - c0, bottom - top), int(piece.sum()),
                _footprint(piece[top:bottom], x0 + c0, y0 + top, s.footprint_band_frac)))
            out_labels[y0:y1, x0 + c0:x0 + c1][piece] = len(objects)
    return objects, out_labels


def _split_columns(sub: np.ndarray) -> list[tuple[int, int]]:
    """Column ranges of objects standing one behind the other in one orange blob.

    A barrel's bottom edge is a smooth arc; where the lowest pixel jumps by more than a
    quarter of the blob's height between neighbouring columns, and both sides are wide
    enough to be objects themselves, a farther object begins.
    """
    h, w = sub.shape
    has = sub.any(axis=0)
    lowest = np.where(has, h - 1 - np.argmax(sub[::-1], axis=0), -1)
    jumps = np.nonzero(np.abs(np.diff(lowest)) > max(3, h / 4))[0] + 1
    cuts = [0]
    for j in jumps:
        if j - cuts[-1] >= max(3, 0.35 * h) and w - j >= max(3, 0.35 * h):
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


def _footprint(sub: np.ndarray, x0: int, y0: int, band_frac: float) -> np.ndarray:
    """Lowest pixel of each column, kept where it lies in the object's bottom band."""
    h = sub.shape[0]
    has = sub.any(axis=0)
    lowest = h - 1 - np.argmax(sub[::-1], axis=0)
    bottom = lowest[has].max()
    keep = has & (lowest >= bottom - max(2.0, band_frac * h))
    cols = np.nonzero(keep)[0]
    return np.column_stack([cols + x0, lowest[cols] + y0]).astype(np.int32)


def detect_orange(image: np.ndarray, s: DetectorSettings | None = None,
                  hsv: np.ndarray | None = None):
    """Orange objects (one per barrel) and their label image."""
    s = s or DetectorSettings()
    hsv = cv2.cvtColor(image, cv2.COLOR_BGR2HSV) if hsv is None else hsv
    return objects_from_mask(orange_mask(hsv, s), s, merge_stripes=True)


def detect_color(image: np.ndarray, lo: tuple[int, int, int], hi: tuple[int, int, int],
                 s: DetectorSettings | None = None, hsv: np.ndarray | None = None):
    """Objects of any HSV colour range (no stripe merging) and their label image."""
    s = s or DetectorSettings()
    hsv = cv2.cvtColor(image, cv2.COLOR_BGR2HSV) if hsv is None else hsv
    return objects_from_mask(hsv_range_mask(hsv, lo, hi), s, merge_stripes=False)


def detect_lines(image: np.ndarray, s: DetectorSettings | None = None,
                 exclude: np.ndarray | None = None) -> tuple[np.ndarray, float]:
    """Mask of painted-line pixels at the working scale, and that scale (work / full).

    ``exclude`` (full-resolution boolean) removes pixels known to be something else, such as
    the boxes of detected barrels whose white stripes would otherwise read as paint.
    """
    s = s or DetectorSettings()
    height, width = image.shape[:2]
    scale = min(1.0, s.line_work_width_px / width)
    small = image if scale == 1.0 else cv2.resize(image, None, fx=scale, fy=scale,
                                                  interpolation=cv2.INTER_AREA)
    valid = valid_mask(small).astype(np.uint8)
    valid_core = cv2.erode(valid, np.ones((5, 5), np.uint8)) > 0
    b, g, r = (small[..., i].astype(np.int16) for i in range(3))
    white = np.minimum(np.minimum(b, g), r)
    blue = np.clip(b - ((g + r) >> 1) + 128, 0, 255).astype(np.uint8)
    k = s.line_background_px | 1
    contrast = white - cv2.medianBlur(white.astype(np.uint8), k)
    blue_contrast = blue.astype(np.int16) - cv2.medianBlur(blue, k)
    hsv = cv2.cvtColor(small, cv2.COLOR_BGR2HSV)
    # grass: green to yellow, or the grey it turns under an overcast white balance
    grass = (cv2.inRange(hsv, (8, 25, 0), (95, 255, 255))
             | cv2.inRange(hsv, (0, 0, 0), (179, 40, 130))).astype(np.float32) / 255.0
    win = max(3, int(s.grass_window_frac * small.shape[1]) | 1)
    grass_frac = cv2.blur(grass, (win, win)) / np.maximum(
        cv2.blur(valid.astype(np.float32), (win, win)), 1e-3)
    # sky seen through a tree line is bright and neutral too: not where it fills the window
    sky = cv2.inRange(hsv, (0, 0, 200), (179, 50, 255)).astype(np.float32) / 255.0
    sky_frac = cv2.blur(sky, (win, win))
    mask = ((contrast > s.line_contrast_min) & (sky_frac < 0.25) & (blue_contrast > s.line_blue_contrast_min)
            & (hsv[..., 1] < s.line_sat_max) & (grass_frac > s.grass_fraction_min)
            & valid_core)
    if exclude is not None:
        ex = cv2.resize(exclude.astype(np.uint8), (small.shape[1], small.shape[0]),
                        interpolation=cv2.INTER_NEAREST)
        mask &= ex == 0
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


def object_exclusion(shape: tuple[int, int], objects: list[DetectedObject],
                     margin_frac: float = 0.15) -> np.ndarray:
    """Boolean mask covering the (slightly grown) boxes of ``objects``."""
    out = np.zeros(shape[:2], dtype=np.uint8)
    for x, y, w, h in (o.box for o in objects):
        mx, my = int(margin_frac * w) + 1, int(margin_frac * h) + 1
        out[max(0, y - my):y + h + my, max(0, x - mx):x + w + mx] = 1
    return out > 0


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
        exclude = object_exclusion(image.shape, objects + colour_objects)
        line_mask, scale = detect_lines(image, s, exclude)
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
