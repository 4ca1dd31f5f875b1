"""Goal publisher: single goals, sub-goal sequences, alternatives, GPS goals, bad input."""

from __future__ import annotations

import math

import pytest

from optctl.core.bus import Bus
from optctl.core.errors import UserError
from optctl.core.geodesy import enu_to_geodetic
from optctl.core.messages import GpsFix, PoseEstimate
from planning.goal_publisher import (
    GoalPublisher,
    GoalPublisherParams,
    load_goal_file,
    parse_goal_data,
    parse_goal_text,
)

DATUM = (41.5045, -81.6087)


def _node(**kw):
    bus = Bus()
    node = GoalPublisher(GoalPublisherParams(**kw)).bind(bus)
    goals, statuses = [], []
    bus.on("pose_goal", goals.append)
    bus.on("goal_publisher/status", statuses.append)
    return bus, node, goals, statuses


def test_sequence_advances_only_when_reached():
    bus, node, goals, statuses = _node(goals="5,0; 5,5,1.57|-5,5", tolerance_m=0.3)
    node.step(0.0)
    assert len(goals) == 1 and (goals[0].index, goals[0].count) == (0, 2)
    assert (goals[0].alternatives[0].x, goals[0].alternatives[0].y) == (5.0, 0.0)
    bus.publish("pose_actual", PoseEstimate(0.1, 4.0, 0.0, 0.0))  # 1 m short
    node.step(0.1)
    assert len(goals) == 1
    bus.publish("pose_actual", PoseEstimate(0.2, 4.8, 0.1, 0.0))  # within 0.3 m
    node.step(0.2)
    assert len(goals) == 2 and goals[1].goal_id == goals[0].goal_id + 1
    assert [(g.x, g.y, g.psi) for g in goals[1].alternatives] == [(5, 5, 1.57), (-5, 5, None)]
    # at the first alternative's position but the wrong heading: not reached
    bus.publish("pose_actual", PoseEstimate(0.3, 5.0, 5.0, 0.0))
    node.step(0.3)
    assert statuses[-1].state == "active" and node.reached == 1
    # the second alternative has no heading: reached
    bus.publish("pose_actual", PoseEstimate(0.4, -5.1, 5.0, 3.0))
    node.step(0.4)
    assert statuses[-1].state == "done" and dict(statuses[-1].counters)["reached"] == 2


def test_gps_goal_through_the_datum_and_waiting_for_it():
    lat, lon, _ = enu_to_geodetic(12.0, -7.0, *DATUM)
    bus, node, goals, statuses = _node(goals=f"gps:{float(lat)!r},{float(lon)!r}")
    node.step(0.0)
    assert statuses[-1].state == "waiting_for_datum" and not goals
    bus.publish("gps/fix", GpsFix(0.1, *DATUM))  # the first fix fixes the datum
    node.step(0.1)
    goal = goals[-1].alternatives[0]
    assert math.hypot(goal.x - 12.0, goal.y + 7.0) < 1e-3


def test_yaml_file(tmp_path):
    path = tmp_path / "goals.yaml"
    lat, lon, _ = enu_to_geodetic(3.0, 4.0, *DATUM)
    path.write_text(f"datum: {{latitude_deg: {DATUM[0]}, longitude_deg: {DATUM[1]}}}\n"
                    "goals:\n  - {x: 1, y: 2, psi: 0.5, tolerance_m: 0.1}\n"
                    "  - [{x: 3, y: 3}, {x: 6, y: 0}]\n"
                    f"  - {{latitude_deg: {float(lat)!r}, longitude_deg: {float(lon)!r}}}\n")
    mission, datum = load_goal_file(path)
    assert datum == DATUM and [len(m) for m in mission] == [1, 2, 1]
    bus, node, goals, _ = _node(goals_file=str(path))
    node.step(0.0)
    assert goals[0].alternatives[0].tolerance_m == 0.1
    node.index = 2
    node.current = None
    node.step(0.1)
    g = goals[-1].alternatives[0]
    assert math.hypot(g.x - 3.0, g.y - 4.0) < 1e-3


@pytest.mark.parametrize("text", ["1", "1,2,3,4", "a,b", "nan,1", "gps:100,0"])
def test_bad_goal_text_is_a_user_error(text):
    with pytest.raises(UserError):
        parse_goal_text(text)


def test_bad_yaml_and_bad_pose_are_refused():
    with pytest.raises(UserError, match="goals"):
        parse_goal_data({"goal": []})
    with pytest.raises(UserError, match="unknown keys"):
        parse_goal_data({"goals": [{"x": 1, "y": 2, "z": 3}]})
    bus, node, goals, _ = _node(goals="1,1")
    node.step(0.0)
    bus.publish("pose_actual", PoseEstimate(0.1, math.nan, 1.0, 0.0))
    node.step(0.1)
    assert node.rejected["pose_actual"] == 1 and node.reached == 0
