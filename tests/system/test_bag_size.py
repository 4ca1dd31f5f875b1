"""Bags a user can keep: the default run's bag is small, and what it keeps is the run.

One short recorded run of the default world and seed (10 simulated seconds, as
``optctl run --seed 7 --record BAG`` starts): its size per simulated minute, the maps
rebuilt from the bag against the maps the mappers published, and ``optctl bag info``.
The first seconds hold the three first full grids, so scaling them up overstates a long run.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from optctl.app.cli import main
from optctl.app.registry import Config
from optctl.app.stack import StackOptions, build_stack
from optctl.core.messages import CSpaceGrid, CSpaceTile
from robot_io.recording import bag_summary, final_maps, live_messages
from robot_io.sim.world import load_world

RUN_S = 10.0
MAX_MB_PER_MINUTE = 15.0
#: every topic a replay of any node needs (the simulator's ground truth for the report)
NEEDED = {"scan", "odom_raw", "gps/fix", "sonar_pings", "camera/image", "pose_actual",
          "pose_goal", "path_list", "crawler_des_state", "speed_nominal", "cmd_vel",
          "cmd_vel/steering", "sim/ground_truth", "cspace/lidar", "cspace/lidar/updates",
          "cspace/sonar", "cspace/sonar/updates", "cspace/vision", "cspace/vision/updates"}


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """(bag, the full grids each mapper published, each map at the end as its consumers
    held it: the last grid with every tile since patched in)."""
    bag = tmp_path_factory.mktemp("size") / "igvc"
    world = load_world("igvc")
    stack = build_stack(Config(), world, list(world.goals), None,
                        StackOptions(seed=7, record=str(bag)))
    grids: dict[str, list[CSpaceGrid]] = {}
    live: dict[str, np.ndarray] = {}

    def tap(topic, message):
        if isinstance(message, CSpaceGrid):
            grids.setdefault(topic, []).append(message)
            live[topic] = np.array(message.cells)
        elif isinstance(message, CSpaceTile) and topic.removesuffix("/updates") in live:
            h, w = message.cells.shape
            live[topic.removesuffix("/updates")][message.row:message.row + h,
                                                 message.col:message.col + w] = message.cells

    stack.executor.bus.tap(tap)
    try:
        stack.executor.run_for(RUN_S)
    finally:
        stack.close()
    return bag, grids, live


def test_bag_is_at_most_15_mb_per_simulated_minute_with_every_topic(run):
    bag, _, _ = run
    summary = bag_summary(bag)
    assert set(summary["topics"]) >= NEEDED
    assert summary["compression"] == "zstd"
    mb_per_minute = summary["size_bytes"] / 1e6 * 60.0 / summary["duration_s"]
    assert summary["duration_s"] == pytest.approx(RUN_S, abs=0.05)
    assert mb_per_minute <= MAX_MB_PER_MINUTE, f"{mb_per_minute:.1f} MB per minute"


def test_maps_rebuilt_from_grid_and_tiles_are_the_published_ones(run):
    bag, grids, live = run
    assert set(grids) == {"cspace/lidar", "cspace/sonar", "cspace/vision"}
    rebuilt: dict[str, list[CSpaceGrid]] = {}
    for topic, _, grid in live_messages(bag, list(grids)):
        rebuilt.setdefault(topic, []).append(grid)
    for topic, published in grids.items():
        assert len(rebuilt[topic]) == len(published) >= 19  # 2 Hz for 10 s
        for a, b in zip(published, rebuilt[topic], strict=True):
            assert a.stamp == b.stamp and np.array_equal(a.cells, b.cells), topic
    final = final_maps(bag)
    for topic, cells in live.items():
        assert np.array_equal(final[topic].cells, cells), topic  # cell for cell


def test_bag_info_says_what_ros2_bag_info_says(run, capsys):
    bag, _, _ = run
    assert main(["bag", "info", str(bag), "--json"]) == 0
    out = capsys.readouterr().out
    info = json.loads(out.strip().splitlines()[-1])
    assert info["storage_id"] == "mcap" and info["compression"] == "zstd"
    assert info["clock"] == "simulated" and info["maps"] == "keyframes"
    assert info["start_s"] == 0.0 and info["duration_s"] == pytest.approx(RUN_S, abs=0.05)
    assert info["messages"] == sum(info["topics"].values())
    assert info["size_bytes"] > 0 and info["files"] == [f"{bag.name}.mcap"]
    assert info["types"]["scan"] == "sensor_msgs/msg/LaserScan"
    assert info["formats"]["scan"] == "cdr"
    assert info["rates_hz"]["scan"] == pytest.approx(75.0, rel=0.02)
    for field in ("Files:", "Bag size:", "Storage id:        mcap", "Compression:       zstd",
                  "Duration:", "Start:             0.000000000 s on the simulated clock",
                  "End:", "Messages:", "Topic information: ",
                  "Topic: /camera/image/compressed", "Serialization Format: cdr"):
        assert field in out, field
