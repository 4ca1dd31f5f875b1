"""The URG-04LX log format and `optctl map` on it with raw encoder odometry."""

from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest

from optctl.app.cli import main as cli
from robot_io.formats import urg


def test_reads_the_log(shared_data):
    log = urg.read_urg(shared_data / "urg04lx" / "exp1.dat")
    assert len(log) == 756 and log.skipped_lines == ()
    assert log.ranges_mm.shape == (756, 682)
    assert 74.0 < log.stamps_s[-1] - log.stamps_s[0] < 75.0  # 10 Hz for 74.6 s
    first, step = urg.ANGLE_MIN_RAD, urg.ANGLE_INCREMENT_RAD  # URG steps 44..725 of 1024
    assert first == pytest.approx(math.radians(-119.53125))
    assert first + 681 * step == pytest.approx(math.radians(119.8828125))
    left, right = urg.wheel_distances(log)
    assert 40 < left[-1] < 48 and 40 < right[-1] < 48  # metres of travel in 75 s


def test_map_with_encoder_odometry(shared_data, tmp_path, capsys):
    """Acceptance: the map from raw odometry has walls; its hit ratio is below a corrected
    log's (Intel, ACES: 0.99, 0.95) but most held-back endpoints still land on walls."""
    png = tmp_path / "exp1.png"
    assert cli(["map", str(shared_data / "urg04lx" / "exp1.dat"), "--out", str(png),
                "--json"]) == 0
    figures = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert figures["scans"] == 756
    assert 0.8 < figures["endpoint_hit_ratio"] < 0.95
    image = cv2.imread(str(png), cv2.IMREAD_GRAYSCALE)
    assert image is not None
    walls = np.count_nonzero(image < 50)
    free = np.count_nonzero(image > 200)
    assert walls > 2000 and free > 50 * walls / 10


def test_map_format_option(shared_data, tmp_path, capsys):
    copy = tmp_path / "exp1.txt"  # an extension that does not tell
    data = (shared_data / "urg04lx" / "exp1.dat").read_bytes()[:300000]
    copy.write_bytes(data)
    assert cli(["map", str(copy), "--format", "urg04lx", "--out", str(tmp_path / "a.png"),
                "--json"]) == 0
    figures = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert figures["scans"] == data.count(b"\n")  # the last line, cut short, is skipped
    assert len(figures["problems"]) == 1 and "skipped 1 malformed" in figures["problems"][0]
    # without --format an extension that does not tell is the user's to settle, as in replay
    assert cli(["map", str(copy), "--out", str(tmp_path / "b.png")]) == 2
    err = capsys.readouterr().err
    assert "cannot tell the format" in err and "--format" in err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
