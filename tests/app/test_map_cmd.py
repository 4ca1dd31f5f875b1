"""``optctl map`` on the real GMapping-corrected CARMEN logs, and on broken logs."""

from __future__ import annotations

import argparse
import json

import cv2
import numpy as np
import pytest

from optctl.app.cli import main
from optctl.app.commands import map_cmd
from optctl.core.errors import FormatError
from robot_io.formats.map_server import read_map_yaml
from robot_io.sim.world import load_world


def run_map(argv, capsys):
    parser = argparse.ArgumentParser()
    map_cmd.add_arguments(parser)
    assert map_cmd.main(parser.parse_args(argv)) == 0
    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])


@pytest.mark.parametrize("name", ["intel", "aces"])
def test_endpoint_hit_ratio_on_real_logs(shared_data, tmp_path, capsys, name):
    out = tmp_path / f"{name}.png"
    log = shared_data / "carmen" / f"{name}-corrected.log.gz"
    figures = run_map([str(log), "--out", str(out), "--json"], capsys)
    print(name, {k: figures[k] for k in ("scans", "endpoint_hit_ratio", "scans_per_s")})
    assert figures["endpoint_hit_ratio"] >= 0.95
    assert figures["scans"] == {"intel": 910, "aces": 440}[name]
    assert figures["endpoints_checked"] > 5000 and figures["scans_per_s"] > 0
    image = cv2.imread(str(out), cv2.IMREAD_GRAYSCALE)
    assert image.shape[1] == figures["png_size"][0]
    assert (image == 0).mean() > 0.005 and (image == 255).mean() > 0.1  # walls and free


def test_freiburg_subset_and_live_defaults(shared_data):
    log = shared_data / "carmen" / "freiburg-079-corrected.log.gz"
    args = argparse.Namespace(max_range=None)
    scans = list(map_cmd.carmen_scans(str(log), args, []))[:1500]
    assert len(scans[0][0].ranges) == 360 and scans[0][0].range_max == pytest.approx(81.9)
    survey = map_cmd.build_map(scans, 0.05)
    ratio, n = map_cmd.endpoint_hit_ratio(survey.mapper, survey.held)
    live = map_cmd.build_map(scans, 0.05, log_odds_miss=-0.4)
    live_ratio, _ = map_cmd.endpoint_hit_ratio(live.mapper, live.held)
    print(f"freiburg-079, first 1500 scans: {ratio:.4f} survey, {live_ratio:.4f} with the live "
          f"mapper's miss of -0.4 ({n} endpoints)")
    assert survey.integrated == 1350 and ratio >= 0.95 and live_ratio > 0.8


def test_broken_logs(tmp_path, capsys):
    good = "FLASER 3 1.0 1.0 1.0 0 0 0 0 0 0 1.0 h 1.0\n"
    path = tmp_path / "broken.log"
    path.write_text(good * 12 + "FLASER 3 1.0 1.0\n" + good * 3 + "FLASER 3 a b c 0 0 0 "
                    "0 0 0 2.0 h 2.0\n")
    figures = run_map([str(path), "--out", str(tmp_path / "b.png"), "--json"], capsys)
    assert figures["scans"] == 15
    assert "1 truncated" in figures["problems"][0] and "line 13" in figures["problems"][0]
    assert "line 17" in figures["problems"][0]
    empty = tmp_path / "empty.log"
    empty.write_text("ODOM 0 0 0 0 0 0 1.0 h 1.0\n")
    parser = argparse.ArgumentParser()
    map_cmd.add_arguments(parser)
    with pytest.raises(FormatError, match="no laser scans"):
        map_cmd.main(parser.parse_args([str(empty)]))


def test_a_written_map_has_no_unknown_specks_in_open_floor_but_keeps_unknown_by_walls():
    cells = np.zeros((20, 20), dtype=np.int8)
    cells[3:5, 3:5] = -1  # a 2 x 2 speck no beam crossed, floor all round: free
    cells[10, 0:20] = 100  # a wall ...
    cells[11, 6] = -1  # ... and a cell beside it no beam reached: may be wall, kept
    cells[14:20, 10:20] = -1  # an unseen room corner, 60 cells: kept
    filled = map_cmd.fill_free_holes(cells)
    assert (filled[3:5, 3:5] == 0).all()
    assert filled[11, 6] == -1 and (filled[14:20, 10:20] == -1).all()
    assert (filled[10] == 100).all() and np.count_nonzero(filled != cells) == 4


def test_a_map_saved_for_map_server_loads_back_as_the_same_map_and_as_a_world(
        shared_data, tmp_path, capsys):
    log = shared_data / "carmen" / "aces-corrected.log.gz"
    png = run_map([str(log), "--out", str(tmp_path / "aces.png"), "--json"], capsys)
    figures = run_map([str(log), "--out", str(tmp_path / "aces.yaml"), "--json"], capsys)
    assert figures["map_image"].endswith("aces.pgm") and figures["map_size"] == png["png_size"]
    saved = read_map_yaml(figures["map_yaml"])
    picture = cv2.imread(png["png"], cv2.IMREAD_GRAYSCALE)[::-1]  # the PNG, +y up
    # the same cells: occupied black, free white, unknown grey in the picture
    np.testing.assert_array_equal(saved.cells == 100, picture == 0)
    np.testing.assert_array_equal(saved.cells == 0, picture == 255)
    world = load_world(figures["map_yaml"])  # a building to drive in: unknown is solid
    truth = world.occupancy(saved.resolution_m)
    assert truth.cells.shape == saved.cells.shape
    np.testing.assert_array_equal(truth.cells == 0, saved.cells == 0)


def test_localize_on_raw_odometry_explains_the_held_back_scans_and_follows_gmapping(
        shared_data, tmp_path, capsys):
    folder = shared_data / "carmen" / "csail_raw_odometry"
    raw = run_map([str(folder / "csail.corrected.gfs"), "--out", str(tmp_path / "raw.png"),
                   "--json"], capsys)
    figures = run_map([str(folder / "csail.corrected.gfs"), "--localize", "--reference",
                       str(folder / "csail.corrected.log"), "--out",
                       str(tmp_path / "csail.png"), "--json"], capsys)
    print({k: figures[k] for k in ("endpoint_hit_ratio", "ate_rms_m", "ate_max_m",
                                   "matches_per_s", "matches_rejected_by_reason")},
          "raw", raw["endpoint_hit_ratio"])
    assert raw["endpoint_hit_ratio"] < 0.81 and "matches" not in raw
    assert figures["endpoint_hit_ratio"] >= 0.95
    assert figures["matches"] == 406 and figures["matches_rejected"] <= 10
    assert figures["ate_rms_m"] < 0.3 and figures["ate_max_m"] >= figures["ate_rms_m"]
    assert figures["matches_per_s"] > 20 and figures["scans_integrated"] == 366


def test_closing_loops_on_raw_odometry_spreads_the_snaps_and_follows_gmapping_closer(
        shared_data, tmp_path, capsys):
    folder = shared_data / "carmen" / "csail_raw_odometry"
    common = [str(folder / "csail.corrected.gfs"), "--reference",
              str(folder / "csail.corrected.log"), "--json"]
    localized = run_map(common + ["--localize", "--out", str(tmp_path / "a.png")], capsys)
    closed = run_map(common + ["--close-loops", "--out", str(tmp_path / "b.png")], capsys)
    keys = ("endpoint_hit_ratio", "ate_rms_m", "ate_max_m")
    print("localized", {k: localized[k] for k in keys})
    print("closed", {k: closed[k] for k in keys + ("loop_closures", "snaps_undone")})
    assert closed["endpoint_hit_ratio"] >= 0.97 and closed["ate_rms_m"] <= 0.3
    assert closed["endpoint_hit_ratio"] > localized["endpoint_hit_ratio"]
    assert closed["ate_max_m"] < localized["ate_max_m"]
    assert closed["loop_closures"] >= 50 and closed["snaps_undone"] >= 1
    assert closed["scans_integrated"] == 366 and closed["matches"] == 406


def test_reference_without_localize_measures_the_odometry(tmp_path, capsys):
    line = "FLASER 3 1.0 1.0 1.0 {x} 0 0 {x} 0 0 1.0 h 1.0\n"
    log, reference = tmp_path / "a.log", tmp_path / "b.log"
    log.write_text("".join(line.format(x=0.1 * i) for i in range(12)))
    reference.write_text("".join(line.format(x=0.1 * i + 5.0) for i in range(12)))
    figures = run_map([str(log), "--reference", str(reference), "--out",
                       str(tmp_path / "a.png"), "--json"], capsys)
    assert figures["ate_rms_m"] == pytest.approx(0.0, abs=1e-9)  # a shift is aligned away


def test_reference_with_another_scan_count_is_one_line_and_exit_2(tmp_path, capsys):
    line = "FLASER 3 1.0 1.0 1.0 0 0 0 0 0 0 1.0 h 1.0\n"
    log, reference = tmp_path / "a.log", tmp_path / "b.log"
    log.write_text(line * 12)
    reference.write_text(line * 11)
    assert main(["map", str(log), "--localize", "--reference", str(reference), "--out",
                 str(tmp_path / "a.png")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert "b.log has 11 scans, a.log 12" in err and "paired scan by scan" in err
