"""The whole stack: `optctl run` end to end, recording, replay, report, bad input."""

from __future__ import annotations

import json
from collections import Counter
from dataclasses import replace

import numpy as np
import pytest

from optctl.app.cli import main
from optctl.app.registry import Config
from optctl.app.stack import StackOptions, run_stack
from optctl.core.messages import Goal
from robot_io.recording import bag_summary, live_messages, read_bag
from robot_io.sim.scene import Pose2D, Wall
from robot_io.sim.world import World, default_world, load_world


def _last_json(text: str) -> dict:
    return json.loads(text.strip().splitlines()[-1])


def test_default_run_reaches_every_goal_without_collision(capsys):
    assert main(["run", "--json", "--quiet"]) == 0
    summary = _last_json(capsys.readouterr().out)
    assert summary["goals"] == 4 and summary["reached"] == 4
    assert summary["collisions"] == 0
    assert summary["node_failures"] == {}
    # close to the best possible: time to each goal vs. the time-optimal way with the world known
    assert summary["optimal_time_ratio"] is not None and summary["optimal_time_ratio"] <= 1.25
    for key in ("sim_time_s", "wall_time_s", "real_time_factor", "max_lateral_error_m",
                "replans", "fallbacks", "outputs"):
        assert key in summary


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """A short recorded run in the corridor world (8 simulated seconds)."""
    bag = tmp_path_factory.mktemp("bags") / "corridor"
    world = load_world("corridor")
    summary = run_stack(Config(), world, list(world.goals), None,
                        StackOptions(duration_s=8.0, record=str(bag)))
    return bag, summary


def test_recorded_bag_lists_the_topics_with_sensible_counts(recorded):
    bag, summary = recorded
    assert summary["outputs"] == [str(bag)]
    counts = bag_summary(bag)["topics"]
    # 8 s: LIDAR at 75 Hz, control at 50 Hz, maps at 2 Hz (plus tile updates between)
    assert 590 <= counts["scan"] <= 602
    assert 395 <= counts["cmd_vel"] <= 402 and 395 <= counts["pose_actual"] <= 402
    assert counts["path_list"] >= 1
    # the maps are kept as keyframes: the first grid (and any grown one) whole, then tiles;
    # rebuilt, they are the grids the mappers published at 2 Hz
    assert 1 <= counts["cspace/lidar"] <= 3 and counts["cspace/lidar/updates"] > 100
    rebuilt = Counter(t for t, _, _ in live_messages(bag, ["cspace/lidar", "cspace/sonar"]))
    assert 14 <= rebuilt["cspace/lidar"] <= 18 and rebuilt["cspace/sonar"] >= 14
    assert 15 <= counts["camera/image"] <= 17  # the simulated camera at 2 Hz
    types = bag_summary(bag)["types"]
    assert types["scan"] == "sensor_msgs/msg/LaserScan"
    assert types["cspace/lidar"] == "nav_msgs/msg/OccupancyGrid"
    assert types["pose_actual"] == "nav_msgs/msg/Odometry"
    assert types["cmd_vel"] == "geometry_msgs/msg/Twist"
    assert types["path_list"] == "optctl_msgs/msg/PathList"
    assert types["camera/image"] == "sensor_msgs/msg/CompressedImage"  # /camera/image/compressed


def test_bag_opens_with_plain_mcap_readers(recorded):
    from mcap.reader import make_reader

    bag, _ = recorded
    (mcap_file,) = bag.glob("*.mcap")
    with open(mcap_file, "rb") as stream:
        topics = Counter(channel.topic for _, channel, _ in make_reader(stream).iter_messages())
    assert topics["/scan"] == bag_summary(bag)["topics"]["scan"]


def test_replaying_the_mapper_rebuilds_the_same_map(recorded, tmp_path, capsys):
    bag, _ = recorded
    replayed = tmp_path / "replayed"
    assert main(["replay", str(bag), "--nodes", "lidar_mapper", "--record", str(replayed),
                 "--json"]) == 0
    figures = _last_json(capsys.readouterr().out)
    # the player delivers each input at its recorded instant and one publisher's messages
    # at a time, so the mapper steps as it did live: in a tick where a scan and a pose
    # coincide (every whole second, the GPS fix's tick) it publishes the full map between
    # them, and it forgets (decay_per_s) at the recorded instants, not a 1 kHz grid's
    for topic in ("cspace/lidar", "cspace/lidar/updates"):
        row = figures["outputs"][topic]
        assert row["replayed"] == row["recorded"]
    assert figures["outputs"]["cspace/lidar"]["map_agreement"] == 1.0

    def maps(path):
        return [(stamp, grid.cells) for _, stamp, grid in live_messages(path, ["cspace/lidar"])]

    # not only the last map: every map the replay published is the recorded one, cell for cell
    live, again = maps(bag), maps(replayed)
    assert [stamp for stamp, _ in again] == [stamp for stamp, _ in live]
    assert all(np.array_equal(a, b) for (_, a), (_, b) in zip(live, again, strict=True))


def test_report_png_shows_the_run(recorded, tmp_path, capsys):
    import cv2

    bag, _ = recorded
    out = tmp_path / "report.png"
    assert main(["report", str(bag), "--out", str(out), "--json"]) == 0
    figures = _last_json(capsys.readouterr().out)
    assert figures["plans"] >= 1 and figures["trajectory_points"] > 100
    image = cv2.imread(str(out))
    assert image is not None and image.shape[1] > 1000
    assert len(np.unique(image.reshape(-1, 3), axis=0)) > 50  # a picture, not a blank page


def test_bag_goal_and_paths_round_trip(recorded):
    bag, _ = recorded
    paths = [m for t, _, m in read_bag(bag, ["path_list"])]
    goals = [m for t, _, m in read_bag(bag, ["pose_goal"])]
    world = load_world("corridor")
    assert goals[0].alternatives[0].x == pytest.approx(world.goals[0].x)
    assert all(p.segments for p in paths)


@pytest.mark.parametrize("argv,words", [
    (["replay", "/nonexistent/bag", "--nodes", "lidar_mapper"], "does not exist"),
    (["report", "/nonexistent/bag"], "does not exist"),
    (["node", "warp_drive", "--duration", "0.1"], "unknown node"),
    (["run", "--goal", "3,nan"], "finite"),
    (["run", "--world", "atlantis"], "no such world"),
    (["run", "--scen", "/nonexistent.scen", "--world", "igvc"], "file not found"),
])
def test_bad_input_is_one_line_and_status_2(capsys, argv, words):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert words in err and "Traceback" not in err


def test_truncated_bag_is_a_clear_error(recorded, tmp_path, capsys):
    import shutil

    bag, _ = recorded
    broken = tmp_path / "broken"
    shutil.copytree(bag, broken)
    (mcap_file,) = broken.glob("*.mcap")
    data = mcap_file.read_bytes()
    mcap_file.write_bytes(data[: len(data) // 3])
    assert main(["report", str(broken), "--out", str(tmp_path / "r.png")]) == 2
    assert "bag" in capsys.readouterr().err


def test_unreachable_goal_is_reported_partial_without_collision():
    # a closed pen 2.5 m ahead, on 16 m maps: an unreachable goal makes every (re)plan search
    # all the map's free and unknown cells, and the default 40 m maps have 6x as many
    pen = [((4, 1.5), (7, 1.5)), ((7, 1.5), (7, 4.5)), ((7, 4.5), (4, 4.5)),
           ((4, 4.5), (4, 1.5))]
    walls = [Wall(start=a, end=b, thickness_m=0.2) for a, b in pen]
    world = World(name="pen", walls=walls, start=Pose2D(x=1.5, y=3.0, psi=0.0),
                  bounds=(0.0, 0.0, 9.0, 6.0))
    config = Config()
    config = replace(config, **{
        section: replace(getattr(config, section),
                         grid=replace(getattr(config, section).grid, initial_size_m=16.0))
        for section in ("lidar_mapper", "sonar_mapper", "vision_mapper")})
    summary = run_stack(config, world, [Goal(5.5, 3.0)], None,
                        StackOptions(duration_s=45.0))
    assert summary["reached"] == 0 and summary["collisions"] == 0
    # "partial" is reported (after ~30 s, once the pen's far side is seen) and held; later,
    # walls not seen again fade to unknown (forgetting) and the planner may try again,
    # which is what a robot in a changing world should do
    assert summary["partial_reported"] and summary["planner_state"] == "partial"


def test_a_wall_corner_no_sensor_has_seen_is_not_swept_into(shared_data, capsys):
    # MovingAI den312d at 0.5 m per cell, scenario 40: the start cell's diagonal neighbour
    # is a wall whose corner is 4 cm behind the body. No sensor sees that corner (the LIDAR
    # looks ahead, the sonar cones pass it by), only the wall face beside it. The first
    # spin of every plan swept the rear corner into it (6 contacts). A cell next to a seen
    # obstacle that no sensor has seen may be part of it: the spin is refused. The robot
    # drives on along its heading to where the heading lattice can turn it, down corridors
    # too narrow for the body to reach the goal (its cell turns out to be wall once seen),
    # and the goal is given up after planner.give_up_s (30 s): unreachable, no contact.
    maps = shared_data / "movingai"
    status = main(["run", "--world", str(maps / "maps" / "den312d.map"), "--resolution",
                   "0.5", "--scen", str(maps / "scen" / "den312d.map.scen"), "--index", "40",
                   "--duration", "60", "--quiet", "--json"])
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["collisions"] == 0 and summary["result"] == "unreachable"
    assert status == 3 and summary["sim_time_s"] < 45.0


def test_default_world_goals_are_the_run_goals():
    world = default_world()
    assert len(world.goals) == 4 and world.start is not None
