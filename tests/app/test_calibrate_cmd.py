"""``optctl calibrate`` on OpenCV's chessboard set, against OpenCV's published intrinsics."""

from __future__ import annotations

import json
import shutil

import pytest

from optctl.app.cli import main as cli
from optctl.core.camera_model import load_intrinsics


@pytest.fixture(scope="module")
def chessboard(shared_data):
    return shared_data / "chessboard"


def test_calibration_matches_opencv_published_values(chessboard, tmp_path, capsys):
    out = tmp_path / "left.yml"
    status = cli(["calibrate", "--images", str(chessboard), "--pattern", "9x6",
                  "--square", "0.025", "--out", str(out), "--json"])
    assert status == 0
    figures = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    ref = load_intrinsics(chessboard / "left_intrinsics.yml")
    assert abs(figures["fx"] / ref.fx - 1) < 0.005
    assert abs(figures["fy"] / ref.fy - 1) < 0.005
    assert abs(figures["cx"] - ref.cx) < 2.0
    assert abs(figures["cy"] - ref.cy) < 2.0
    assert figures["views"] == 13 and figures["rms_px"] < 0.6
    assert len(figures["dist"]) == 5 and abs(figures["dist"][0] - ref.dist[0]) < 0.02
    # the file is OpenCV YAML that the camera model (and OpenCV) read back
    back = load_intrinsics(out)
    assert (back.width, back.height) == (640, 480)
    assert back.fx == pytest.approx(figures["fx"]) and back.dist[0] == pytest.approx(
        figures["dist"][0])


def test_too_few_views_is_a_clear_error(chessboard, tmp_path, capsys):
    for name in ("left01.jpg", "left02.jpg"):
        shutil.copy(chessboard / name, tmp_path / name)
    (tmp_path / "left03.jpg").write_bytes(b"broken")
    status = cli(["calibrate", "--images", str(tmp_path), "--json"])
    assert status == 2
    captured = capsys.readouterr()
    assert "only 2 of 3 images show a 9x6 chessboard" in captured.err
    assert "1 unreadable" in captured.err and "at least 5" in captured.err
    assert "Traceback" not in captured.err and captured.out == ""


def test_bad_pattern_and_folder_are_user_errors(tmp_path, capsys):
    assert cli(["calibrate", "--images", str(tmp_path), "--pattern", "nine"]) == 2
    assert "--pattern must look like 9x6" in capsys.readouterr().err
    assert cli(["calibrate", "--images", str(tmp_path / "nope")]) == 2
    assert "not a folder" in capsys.readouterr().err


def test_reads_the_igvc_teams_xml_calibration(shared_data):
    intr = load_intrinsics(shared_data / "igvc" / "reference" /
                           "bumblebee2_out_camera_data_2013.xml")
    assert (intr.width, intr.height) == (1024, 768)
    assert intr.fx == pytest.approx(819.99041, abs=1e-4) and intr.cx == 511.5
    assert intr.dist[0] == pytest.approx(-0.380929, abs=1e-6)
    half = intr.scaled(512, 384)  # same field of view at half the size
    assert half.fx == pytest.approx(intr.fx / 2) and half.cx == pytest.approx(255.5)
