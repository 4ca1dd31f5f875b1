"""The ``optctl`` CLI on user mistakes: exit status 2 and one line on stderr, never a
traceback; a reader that stops early ends the command quietly; help that matches the tool."""

from __future__ import annotations

import os
import sys

import pytest

from optctl.app.cli import BROKEN_PIPE_STATUS, main
from optctl.app.commands.report import report_text
from optctl.app.registry import STACK_NODES

SMALL_MAP = "type octile\nheight 3\nwidth 4\nmap\n...@\n....\n@...\n"


def mistake(argv, capsys) -> str:
    """Run the CLI on a mistake: exit 2, one line on stderr (returned), no traceback."""
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    assert len(err.strip().splitlines()) == 1, err
    return err.strip()


def test_closed_stdout_ends_quietly_with_141(monkeypatch, capsys):
    read_end, write_end = os.pipe()
    os.close(read_end)  # the reader (`head`) has gone before optctl writes a byte
    with open(write_end, "w") as closed_pipe:
        monkeypatch.setattr(sys, "stdout", closed_pipe)
        assert main(["config"]) == BROKEN_PIPE_STATUS
        print("more", file=closed_pipe, flush=True)  # stdout now goes to devnull
        monkeypatch.undo()
    assert capsys.readouterr().err == ""


def test_version(capsys):
    with pytest.raises(SystemExit) as caught:
        main(["--version"])
    assert caught.value.code == 0
    assert capsys.readouterr().out.startswith("optctl ")


@pytest.mark.parametrize("value", ["inf", "nan", "0", "-1"])
def test_run_resolution_must_be_finite_and_positive(tmp_path, capsys, value):
    world = tmp_path / "small.map"
    world.write_text(SMALL_MAP)
    err = mistake(["run", "--world", str(world), "--resolution", value], capsys)
    assert "--resolution must be a finite number" in err


def test_run_resolution_with_a_scene_is_a_conflict(capsys):
    err = mistake(["run", "--world", "corridor", "--resolution", "0.1"], capsys)
    assert "--resolution 0.1 is for a .map or image world" in err


def test_run_world_folder_is_not_a_world_file(tmp_path, capsys):
    assert "is a folder, not a world file" in mistake(["run", "--world", str(tmp_path)],
                                                      capsys)


@pytest.mark.parametrize("out,words", [("DIR", "is a folder"), ("map", "no extension"),
                                       ("map.txt", "extension '.txt'"),
                                       ("missing/map.png", "does not exist")])
def test_map_out_is_checked_before_any_work(tmp_path, capsys, out, words):
    (tmp_path / "DIR").mkdir()
    log = tmp_path / "scans.log"
    log.write_text("")  # never read: the output path is checked first
    err = mistake(["map", str(log), "--out", str(tmp_path / out)], capsys)
    assert words in err and "--out" in err


def test_profile_plot_into_a_missing_folder(tmp_path, capsys):
    err = mistake(["profile", "path.yaml", "--plot", str(tmp_path / "no" / "p.png")], capsys)
    assert err.startswith("optctl profile: --plot") and "does not exist" in err


@pytest.mark.parametrize("out,words", [("no/r.png", "does not exist"),
                                       ("DIR", "is a folder"), ("r", "no extension")])
def test_report_out_is_checked(tmp_path, capsys, out, words):
    (tmp_path / "DIR").mkdir()
    err = mistake(["report", str(tmp_path / "bag"), "--out", str(tmp_path / out)], capsys)
    assert words in err


def test_vision_overlay_onto_a_file(tmp_path, capsys):
    target = tmp_path / "taken"
    target.write_text("")
    err = mistake(["vision", "x.png", "--overlay", str(target)], capsys)
    assert "--overlay" in err and "is a file, not a folder" in err


def test_help_matches_the_tool(capsys):
    with pytest.raises(SystemExit):
        main(["profile", "--help"])
    assert "- {type: arc, radius: 1.5, angle: 1.57}" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        main(["node", "--help"])
    out = " ".join(capsys.readouterr().out.split())
    assert all(name in out for name in STACK_NODES) and "collision_guard" in out


def test_plan_says_why_length_ratio_is_below_one(tmp_path, capsys):
    (tmp_path / "m.map").write_text(SMALL_MAP)
    (tmp_path / "m.scen").write_text("version 1\n0\tm.map\t4\t3\t0\t0\t3\t2\t3.8284\n")
    assert main(["plan", str(tmp_path / "m.map"), "--scen", str(tmp_path / "m.scen")]) == 0
    assert "any-angle" in capsys.readouterr().out


def test_report_lists_message_counts_one_topic_a_line():
    text = report_text({"bag": "b", "plans": 1, "trajectory_points": 2, "commands": 3,
                        "messages": {"scan": 40, "cmd_vel": 7}, "outputs": ["b/report.png"]})
    assert "{" not in text
    assert "messages (47 on 2 topics):" in text
    lines = text.splitlines()
    assert any(line.split() == ["scan", "40"] for line in lines)
    assert any(line.split() == ["cmd_vel", "7"] for line in lines)
