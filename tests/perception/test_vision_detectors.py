"""Detectors on real IGVC frames, and the ``optctl vision`` command.

References (pixel coordinates, 1024x768): the barrel boxes list every orange/white barrel
of the foreground (at least a tenth of the image tall); each box was checked by eye on the
overlay to hold exactly that one barrel, tight. The line polylines were traced by hand
over a pixel grid along the painted lines on the ground.
"""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from optctl.app.cli import main as cli
from perception.vision.detectors import (
    DetectorSettings,
    detect_all,
    detect_orange,
    line_pixels,
    objects_from_mask,
)

BARRELS = {
    "images/Sun_Jun_8_12_07_12_2014img.jpg": [(121, 241, 59, 84), (218, 258, 66, 87),
                                              (354, 250, 67, 128), (544, 247, 57, 116),
                                              (736, 243, 63, 102)],
    "images/Sun_Jun_8_12_08_13_2014img.jpg": [(325, 268, 123, 168)],
    "images/Sun_Jun_8_12_08_57_2014img.jpg": [(58, 327, 208, 314), (231, 294, 97, 137),
                                              (556, 272, 62, 93), (710, 262, 92, 164)],
    "images/Sun_Jun_8_14_34_28_2014img.jpg": [(239, 274, 100, 167), (376, 250, 50, 80)],
    "images/Sun_Jun_8_14_35_11_2014img.jpg": [(305, 320, 166, 290)],
    "webcam_2015/normal.jpg": [(317, 227, 88, 180)],
}

LINES = {
    "images/Sun_Jun_8_14_34_28_2014img.jpg": [
        [(430, 325), (520, 335), (600, 360), (650, 390), (700, 430), (760, 480), (820, 530),
         (870, 580), (920, 630), (970, 690), (1000, 730)],
        [(60, 355), (120, 360), (180, 370), (235, 392)],
        [(230, 450), (180, 490), (120, 540), (60, 590)]],
    "webcam_2015/normal.jpg": [
        [(315, 352), (250, 395), (190, 460), (130, 520), (90, 555)],
        [(632, 300), (680, 360), (740, 430), (780, 490), (815, 540)]],
    "images/Wed_Jun_4_19_19_14_2014_left.jpg": [
        [(420, 200), (395, 260), (370, 330), (330, 420), (290, 490), (250, 570), (200, 650)],
        [(200, 655), (330, 660), (480, 658), (640, 650), (750, 645)],
        [(330, 432), (640, 428)], [(380, 340), (620, 335)], [(400, 283), (560, 272)]],
}


def _iou(a, b) -> float:
    ax, ay, aw, ah = a
    bx, by, bw, bh = b
    ix = max(0, min(ax + aw, bx + bw) - max(ax, bx))
    iy = max(0, min(ay + ah, by + bh) - max(ay, by))
    inter = ix * iy
    return inter / (aw * ah + bw * bh - inter)


def _overlap_of(a, b) -> float:
    """Share of box ``a``'s area inside box ``b``."""
    ax, ay, aw, ah = a
    bx, by, bw, bh = b
    ix = max(0, min(ax + aw, bx + bw) - max(ax, bx))
    iy = max(0, min(ay + ah, by + bh) - max(ay, by))
    return ix * iy / (aw * ah)


def _polyline_distance(points: np.ndarray, poly) -> np.ndarray:
    best = np.full(len(points), np.inf)
    poly = np.asarray(poly, dtype=float)
    for a, b in zip(poly[:-1], poly[1:], strict=True):
        d = b - a
        t = np.clip(((points - a) @ d) / (d @ d), 0.0, 1.0)
        best = np.minimum(best, np.hypot(*(points - (a + t[:, None] * d)).T))
    return best


@pytest.fixture(scope="module")
def igvc(shared_data):
    return shared_data / "igvc"


def test_every_foreground_barrel_is_one_object(igvc):
    found = 0
    for name, boxes in BARRELS.items():
        objects, _ = detect_orange(cv2.imread(str(igvc / name)))
        for ref in boxes:
            ious = [_iou(ref, o.box) for o in objects]
            best = int(np.argmax(ious))
            assert ious[best] > 0.7, (name, ref, ious[best])
            # not split by its stripes: no other sizeable object lies mostly inside it
            pieces = [o.box for k, o in enumerate(objects) if k != best
                      and _overlap_of(o.box, ref) > 0.5 and o.area_px > 0.02 * ref[2] * ref[3]]
            assert not pieces, (name, ref, pieces)
            found += 1
    assert found == 14


def test_white_lines_are_found_with_little_grass_noise(igvc):
    precision, recall = [], []
    for name, polys in LINES.items():
        det = detect_all(cv2.imread(str(igvc / name)))
        px = line_pixels(det.line_mask, det.line_scale)
        near = np.min([_polyline_distance(px, p) for p in polys], axis=0) <= 20
        precision.append(near.mean())
        samples = np.vstack([np.linspace(a, b, 20) for p in polys
                             for a, b in zip(np.asarray(p[:-1], float), np.asarray(p[1:], float),
                                             strict=True)])
        from scipy.spatial import cKDTree

        gap, _ = cKDTree(px).query(samples)
        recall.append((gap <= 12).mean())
    # measured: recall 0.99 / 0.99 / 0.83, precision 0.86 / 0.53 / 0.56 (what is not near
    # a labelled line is mostly buildings above the horizon and faint unlabelled rungs)
    assert min(recall) > 0.75 and np.mean(recall) > 0.85
    assert min(precision) > 0.45 and np.mean(precision) > 0.55


def test_stripes_merge_but_neighbours_do_not():
    """A striped barrel is one object; two barrels side by side stay two."""
    mask = np.zeros((200, 300), bool)
    for x0 in (40, 180):
        for y0 in (40, 90, 140):  # three orange bands, white gaps of 20 px between them
            mask[y0:y0 + 30, x0:x0 + 60] = True
    objects, labels = objects_from_mask(mask, DetectorSettings())
    assert sorted(o.box for o in objects) == [(40, 40, 60, 130), (180, 40, 60, 130)]
    assert {int(v) for v in np.unique(labels)} == {0, 1, 2}
    # footprints: the bottom row of each barrel
    assert all(np.all(o.footprint[:, 1] == 169) and len(o.footprint) == 60 for o in objects)


def test_vision_command_reports_and_writes_overlays(igvc, tmp_path, capsys):
    names = [str(igvc / n) for n in ("images/Sun_Jun_8_12_08_57_2014img.jpg",
                                     "images/Wed_Jun_4_19_16_39_2014_left.jpg")]
    broken = tmp_path / "broken.jpg"
    broken.write_bytes(b"not a jpeg")
    status = cli(["vision", *names, str(broken), "--overlay", str(tmp_path / "ov"), "--json"])
    assert status == 0
    out = capsys.readouterr().out.strip().splitlines()
    rows = json.loads(out[-1])
    assert [r["image"] for r in rows] == [*names, str(broken)]
    barrels, lines_only, bad = rows
    assert barrels["orange_objects"] == len(barrels["orange_boxes"]) >= 4
    assert lines_only["orange_objects"] == 0 and lines_only["line_pixels"] > 10_000
    assert bad["error"] == "not a readable image"
    for row in rows[:2]:
        overlay = cv2.imread(row["overlay"])
        assert overlay is not None and overlay.shape == (768, 1024, 3)
        assert row["overlay"].endswith(".png")
    assert "1 unreadable" in out[-2]


def test_vision_command_fails_cleanly_without_readable_images(tmp_path, capsys):
    assert cli(["vision", str(tmp_path / "missing.png")]) == 2
    err = capsys.readouterr().err
    assert "no image could be read" in err and "Traceback" not in err


def test_colour_range_detector_finds_blue_boxes_and_ignores_orange():
    image = np.zeros((240, 320, 3), np.uint8)
    image[:] = (45, 125, 55)
    cv2.rectangle(image, (20, 60), (70, 120), (200, 60, 20), -1)  # blue (BGR)
    cv2.rectangle(image, (150, 80), (190, 200), (0, 105, 250), -1)  # orange
    det = detect_all(image, colour=((100, 120, 80), (130, 255, 255)))
    assert [o.box for o in det.colour_objects] == [(20, 60, 51, 61)]
    assert [o.box for o in det.objects] == [(150, 80, 41, 121)]
    assert len(det.colour_objects[0].footprint) == 51  # its whole bottom edge, on grass
