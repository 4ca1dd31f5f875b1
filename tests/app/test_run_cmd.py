"""``optctl run``'s exit status a script can trust: 0 reached, 2 a user's mistake (goals
checked against the simulated world up front, as the start is), 3 not reached (unreachable
or timeout, the summary's ``result`` and ``reason`` say which), 4 a collision."""

from __future__ import annotations

import json

import pytest

from optctl.app.cli import main
from optctl.app.commands.run import EXIT_STATUS
from optctl.app.monitor import RunMonitor


def _summary(capsys) -> dict:
    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])


@pytest.mark.parametrize("goal,words", [
    ("1000,1000", "outside world 'room'"),   # off the world
    ("6,1", "inside an obstacle"),           # inside the dividing wall
    ("2.5,6.5", "inside an obstacle"),       # inside a box
    ("6.1,1", "inside an obstacle"),         # free, but too close to the wall to stand
])
def test_a_goal_the_world_refuses_is_one_line_and_status_2(capsys, goal, words):
    assert main(["run", "--world", "room", "--goal", goal, "--quiet"]) == 2
    err = capsys.readouterr().err
    assert words in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1


def test_a_short_run_that_reaches_its_goal_is_status_0(capsys):
    assert main(["run", "--world", "corridor", "--goal", "3,1", "--duration", "30",
                 "--json", "--quiet"]) == 0
    summary = _summary(capsys)
    assert summary["reached"] == 1 and summary["collisions"] == 0
    assert summary["result"] == "reached"


def test_duration_too_short_is_status_3_timeout(capsys):
    assert main(["run", "--world", "corridor", "--duration", "2", "--json",
                 "--quiet"]) == 3
    summary = _summary(capsys)
    assert summary["reached"] == 0 and summary["result"] == "timeout"
    assert "time limit" in summary["reason"]


def test_a_realtime_run_reports_each_nodes_timing_and_the_late_mpc_solves(capsys):
    assert main(["run", "--world", "corridor", "--duration", "3", "--realtime", "--json",
                 "--quiet"]) == 3
    summary = _summary(capsys)
    steering = summary["timing"]["steering"]
    assert steering["nominal_ms"] == 20.0 and steering["steps"] >= 100
    assert steering["period_p50_ms"] == pytest.approx(20.0, abs=2.0)
    assert isinstance(summary["mpc_late_solves"], int)
    # simulated time has no wall-clock figures
    assert main(["run", "--world", "corridor", "--duration", "2", "--json", "--quiet"]) == 3
    assert not {"timing", "mpc_late_solves"} & set(_summary(capsys))


FIELD = """\
name: field
bounds: [-2.0, -2.0, 400.0, 4.0]
walls:
  - {start: [-1.0, -1.0], end: [-1.0, 3.0], thickness_m: 0.1}
start: {x: 1.0, y: 1.0, psi: 0.0}
goals:
  - {x: 350.0, y: 1.0}
"""


def test_goal_off_the_planners_map_gives_up_with_status_3(tmp_path, capsys):
    """A goal in the world but beyond the bounds of the mappers' grids (350 m out,
    ``grid.max_size_m`` 300 m): the planner reports ``goal_off_map`` (as on a robot, with
    no world to check it against) and after
    ``planner.give_up_s`` without progress the run ends, unreachable, with the reason."""
    world = tmp_path / "field.yaml"
    world.write_text(FIELD)
    config = tmp_path / "robot.yaml"
    config.write_text("planner:\n  give_up_s: 1.0\n")
    assert main(["run", "--world", str(world), "--config", str(config), "--duration", "60",
                 "--json", "--quiet"]) == 3
    summary = _summary(capsys)
    assert summary["result"] == "unreachable" and summary["unreachable"]
    assert summary["planner_state"] == "gave_up"
    assert "outside the map" in summary["reason"]
    assert summary["sim_time_s"] < 5.0  # not the 60 s of --duration


LONG_CORRIDOR = """\
name: long_corridor
walls:
  - {start: [-0.05, -0.05], end: [80.05, -0.05], thickness_m: 0.1}
  - {start: [-0.05, 3.05], end: [80.05, 3.05], thickness_m: 0.1}
  - {start: [-0.05, -0.05], end: [-0.05, 3.05], thickness_m: 0.1}
  - {start: [80.05, -0.05], end: [80.05, 3.05], thickness_m: 0.1}
boxes:
  - {x: 30.0, y: 1.0, size: [1.0, 1.2]}
start: {x: 2.0, y: 1.5, psi: 0.0}
goals:
  - {x: 75.0, y: 1.5, psi: 0.0}
"""


def test_a_goal_beyond_what_the_robot_has_seen_is_planned_to_through_unknown_space(
        tmp_path, capsys):
    """73 m down a corridor, past a box, from a start whose first map (40 m) does not hold
    the goal: the mappers' grids grow to hold it and the planner plans through unknown
    space (earlier: ``goal_off_map`` for 30 s, then gave up). The lidar marks returns only
    within ``lidar_mapper.max_range_m`` (20 m): with a degree of heading error a return 40 m
    out lands across the corridor, and put the goal "inside an obstacle"."""
    world = tmp_path / "long.yaml"
    world.write_text(LONG_CORRIDOR)
    assert main(["run", "--world", str(world), "--duration", "200", "--json",
                 "--quiet"]) == 0
    summary = _summary(capsys)
    assert summary["reached"] == 1 and summary["collisions"] == 0
    assert summary["optimal_time_ratio"] < 2.0  # 1.83 today: it brakes where it first sees


def test_give_up_s_is_validated(tmp_path, capsys):
    config = tmp_path / "robot.yaml"
    config.write_text("planner:\n  give_up_s: -1\n")
    assert main(["run", "--config", str(config), "--quiet"]) == 2
    assert "give_up_s" in capsys.readouterr().err


def test_result_order_collision_first_then_reached_unreachable_timeout():
    monitor = RunMonitor(goal_count=1)
    assert monitor.result(5.0, 0)[0] == "timeout"
    monitor.gave_up = True
    assert monitor.result(5.0, 0)[0] == "unreachable"
    monitor.reached = 1
    assert monitor.result(5.0, 0)[0] == "reached"
    assert monitor.result(5.0, 2)[0] == "collision"  # arriving does not excuse a contact
    assert monitor.result(5.0, None)[0] == "reached"  # no simulator: no collision count
    assert EXIT_STATUS == {"reached": 0, "unreachable": 3, "timeout": 3, "collision": 4}


def test_help_documents_the_exit_status(capsys):
    with pytest.raises(SystemExit):
        main(["run", "--help"])
    out = capsys.readouterr().out
    assert "exit status" in out and "give_up_s" in out and "collision" in out


DOOR = """\
name: door
walls:
  - {start: [0.0, 0.0], end: [10.0, 0.0], thickness_m: 0.1}
  - {start: [0.0, 6.0], end: [10.0, 6.0], thickness_m: 0.1}
  - {start: [0.0, 0.0], end: [0.0, 6.0], thickness_m: 0.1}
  - {start: [10.0, 0.0], end: [10.0, 6.0], thickness_m: 0.1}
  - {start: [5.0, 0.0], end: [5.0, 2.6], thickness_m: 0.1}
  - {start: [5.0, 3.4], end: [5.0, 6.0], thickness_m: 0.1}
start: {x: 2.0, y: 1.5, psi: 0.0}
goals:
  - {x: 8.0, y: 4.5}
"""


def test_the_small_indoor_robot_passes_a_door_08_m_wide(tmp_path, capsys):
    """configs/indoor_small.yaml (0.5 x 0.4 m, padded to 0.5 m wide) through a 0.8 m door
    between two rooms it has not seen, in 16 s against the 12 s of the shortest way driven
    at the limits with both rooms known (before ``planner.blocked_patience_s`` the door's
    edges moving a cell in each map sent the robot round the rooms' outside: 31 s), which
    the default 0.6 m wide wheelchair base (0.8 m padded) cannot pass."""
    from pathlib import Path

    world = tmp_path / "door.yaml"
    world.write_text(DOOR)
    small = Path(__file__).resolve().parents[2] / "configs" / "indoor_small.yaml"
    assert main(["run", "--world", str(world), "--config", str(small), "--duration", "120",
                 "--json", "--quiet"]) == 0
    summary = _summary(capsys)
    assert summary["reached"] == 1 and summary["collisions"] == 0
    assert summary["optimal_time_ratio"] < 1.8
    assert main(["run", "--world", str(world), "--duration", "60", "--json",
                 "--quiet"]) == 3
    assert _summary(capsys)["reached"] == 0
