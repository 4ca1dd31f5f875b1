"""The vision mapper's fast paths against the whole-image OpenCV/numpy computations they
replace: each must give exactly the same pixels, objects and grid cells."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from optctl.app.registry import Config
from optctl.core.camera_model import intrinsics_for
from optctl.core.geometry import points_to_world
from optctl.core.messages import Image
from perception.vision import detectors
from perception.vision.detectors import DetectorSettings, detect_lines, objects_from_mask
from perception.vision.kernels import HDIV, SDIV, hsv_image, median_at
from perception.vision.mapper import VisionMapper
from robot_io.sim.camera import CameraRenderer
from robot_io.sim.world import default_world

CONFIG = Config()


@pytest.fixture(scope="module")
def sim_frames():
    """Frames along the start of the default IGVC-like course (barrels, lines, grass),
    with the stack's camera; the last one has a black border, as an undistorted frame."""
    world = default_world()
    renderer = CameraRenderer(intrinsics_for(CONFIG.camera), CONFIG.robot.camera_mount, world)
    s = world.start
    poses = [(s.x + 1.5 * k, s.y + 0.4 * math.sin(k), s.psi + 0.3 * math.sin(k / 2))
             for k in range(6)]
    frames = [(renderer.render(*p).copy(), p) for p in poses]
    frames[-1][0][:, :40] = 0
    frames[-1][0][:25] = 0
    return frames


def test_hsv_of_every_colour_is_opencvs():
    code = np.arange(1 << 24, dtype=np.uint32)
    image = np.stack([code >> 16, (code >> 8) & 255, code & 255], axis=-1).astype(
        np.uint8).reshape(4096, 4096, 3)
    hsv = cv2.cvtColor(image, cv2.COLOR_BGR2HSV)
    assert np.array_equal(hsv_image(image, SDIV, HDIV), hsv)
    # orange (through red), blue, a barrel's white, and ranges ending on the hue bounds
    # between the brightest-channel branches (30, 90, 150)
    for lo, hi in [((165, 110, 50), (22, 255, 255)), ((100, 120, 80), (130, 255, 255)),
                   ((0, 0, 120), (179, 60, 255)), ((30, 5, 5), (30, 255, 255)),
                   ((90, 0, 0), (150, 255, 200)), ((150, 0, 0), (30, 255, 255))]:
        if lo[0] <= hi[0]:
            expected = cv2.inRange(hsv, lo, hi) > 0
        else:
            expected = (cv2.inRange(hsv, lo, (179, *hi[1:]))
                        | cv2.inRange(hsv, (0, *lo[1:]), hi)) > 0
        assert np.array_equal(detectors.hsv_range_mask(image, lo, hi), expected), (lo, hi)


def test_median_at_chosen_pixels_is_median_blurs():
    rng = np.random.default_rng(3)
    for k in range(60):
        h, w = rng.integers(1, 50), rng.integers(1, 70)
        src = rng.integers(0, 256, (h, w), dtype=np.uint8) if k % 2 else \
            (rng.integers(0, 4, (h, w)) * 60).astype(np.uint8)  # many equal values
        ksize = int(rng.choice([3, 5, 11, 21]))
        want = rng.random((h, w)) < rng.random()
        out = np.zeros_like(src)
        median_at(src, want, ksize, out)
        assert np.array_equal(out[want], cv2.medianBlur(src, ksize)[want])


def _lines_whole_image(image: np.ndarray, s: DetectorSettings, exclude=()) -> np.ndarray:
    """The line detector with every filter over the whole working image (the reference)."""
    scale = min(1.0, s.line_work_width_px / image.shape[1])
    small = cv2.resize(image, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    b, g, r = cv2.split(small)
    valid = (cv2.max(cv2.max(b, g), r) > 10).astype(np.uint8)
    valid_core = cv2.erode(valid, np.ones((5, 5), np.uint8)) > 0
    white = cv2.min(cv2.min(b, g), r)
    blue = cv2.addWeighted(b, 1.0, cv2.addWeighted(g, 0.5, r, 0.5, 0.0), -1.0, 128.0)
    contrast = cv2.subtract(white, detectors._background(white, s.line_background_px))
    blue_contrast = cv2.subtract(blue, detectors._background(blue, s.line_background_px))
    hsv = cv2.cvtColor(small, cv2.COLOR_BGR2HSV)
    grass = (cv2.inRange(hsv, (8, 25, 0), (95, 255, 255))
             | cv2.inRange(hsv, (0, 0, 0), (179, 40, 130))).astype(np.float32) / 255.0
    win = max(3, int(s.grass_window_frac * small.shape[1]) | 1)
    grass_frac = cv2.blur(grass, (win, win)) / np.maximum(
        cv2.blur(valid.astype(np.float32), (win, win)), 1e-3)
    neutral = ((blue >= 123) & (white >= 120)).astype(np.uint8)
    square = np.ones((s.line_max_width_px | 1,) * 2, np.uint8)
    wide = cv2.dilate(cv2.morphologyEx(neutral, cv2.MORPH_OPEN, square), square) > 0
    mask = ((contrast > s.line_contrast_min) & (blue_contrast > s.line_blue_contrast_min)
            & (hsv[..., 1] < s.line_sat_max) & (grass_frac > s.grass_fraction_min)
            & valid_core & ~wide)
    for x, y, w, h in exclude:
        mx, my = 0.15 * w + 1, 0.15 * h + 1
        mask[max(0, int((y - my) * scale)):int((y + h + my) * scale) + 1,
             max(0, int((x - mx) * scale)):int((x + w + mx) * scale) + 1] = False
    _, labels, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8),
                                                           connectivity=8)
    keep = np.hypot(stats[:, 2], stats[:, 3]) >= s.line_min_length_frac * small.shape[1]
    keep[0] = False
    return keep[labels]


def _check_lines(frames, monkeypatch) -> int:
    """Every frame's line mask equals the reference, with the median computed sparsely
    and over the whole image; returns the line pixels found."""
    s = DetectorSettings()
    found = 0
    for k, frame in enumerate(frames):
        exclude = [(100 + 37 * k, 200, 60, 90)] if k % 2 else []
        expected = _lines_whole_image(frame, s, exclude)
        for share in (0.0, 1.0):  # always whole-image, always sparse
            monkeypatch.setattr(detectors, "SPARSE_MEDIAN_SHARE", share)
            assert np.array_equal(detect_lines(frame, s, exclude)[0], expected)
        found += int(expected.sum())
    return found


def test_sparse_line_detector_is_the_whole_image_one_on_simulated_frames(sim_frames,
                                                                         monkeypatch):
    assert _check_lines([f for f, _ in sim_frames], monkeypatch) > 500


def test_sparse_line_detector_is_the_whole_image_one_on_real_frames(shared_data,
                                                                    monkeypatch):
    paths = sorted((shared_data / "igvc" / "images").glob("*.jpg"))[:4]
    frames = [cv2.imread(str(p)) for p in paths]
    frames += [cv2.resize(f, (640, 480), interpolation=cv2.INTER_AREA) for f in frames]
    assert _check_lines(frames, monkeypatch) > 5000


def test_objects_found_in_the_masks_window_are_the_whole_images(monkeypatch):
    """Objects and labels from the window around the mask's pixels equal those from the
    whole image (components numbered as OpenCV numbers them there), blobs anywhere."""
    rng = np.random.default_rng(5)
    s = DetectorSettings(min_object_area_frac=1e-3)
    cases = []
    for _ in range(40):
        mask = np.zeros((90, 120), bool)
        for _ in range(rng.integers(1, 10)):
            x, y = rng.integers(0, 120), rng.integers(0, 90)
            mask[y:y + rng.integers(2, 30), x:x + rng.integers(2, 25)] = True
        mask &= rng.random(mask.shape) > 0.03
        cases.append(mask)
    windowed = [objects_from_mask(m, s, merge) for m in cases for merge in (False, True)]
    monkeypatch.setattr(detectors, "_mask_box",
                        lambda m: (0, 0, m.shape[1], m.shape[0]) if m.any() else None)
    whole = [objects_from_mask(m, s, merge) for m in cases for merge in (False, True)]
    for (objects, labels), (expected, expected_labels) in zip(windowed, whole, strict=True):
        assert [(o.box, o.area_px) for o in objects] == [(o.box, o.area_px) for o in expected]
        assert all(np.array_equal(a.footprint, b.footprint)
                   for a, b in zip(objects, expected, strict=True))
        assert np.array_equal(labels, expected_labels)
    assert sum(len(objects) for objects, _ in windowed) > 100


def test_mapper_grid_is_the_one_of_whole_image_visibility(sim_frames):
    """``integrate`` (visible lattice points marked by a kernel) against the same frames
    added through ``_accumulate`` with visibility computed over whole images."""
    intr = intrinsics_for(CONFIG.camera)
    fast = VisionMapper(CONFIG.vision_mapper, CONFIG.robot, intr)
    reference = VisionMapper(CONFIG.vision_mapper, CONFIG.robot, intr)
    hidden = 0
    for k, (frame, pose) in enumerate(sim_frames):
        assert fast.integrate(Image(0.5 * k, frame), pose) is None
        det = reference.detect(frame)
        visible = (det.labels.ravel()[reference.view_pixels] == 0) & (
            frame.max(axis=2).ravel()[reference.view_pixels] > 10)
        hidden += int((~visible).sum())
        reference._accumulate(points_to_world(reference.view_points[visible], pose),
                              points_to_world(reference.ground_hits(det), pose), pose)
    assert hidden > 1000  # barrels and the black border hid some of the ground
    assert (fast.grid.origin_x, fast.grid.origin_y) == (reference.grid.origin_x,
                                                        reference.grid.origin_y)
    assert np.array_equal(fast.grid.logodds, reference.grid.logodds)
    assert np.count_nonzero(fast.grid.logodds > 0.5) > 30  # barrels and lines mapped
