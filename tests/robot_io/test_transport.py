"""Topics across processes over Zenoh: CDR payloads, map tiles, late joiners, bad input."""

from __future__ import annotations

import time

import numpy as np
import pytest

from optctl.app.distributed import free_port
from optctl.core import messages as m
from optctl.core.bus import Bus
from optctl.core.errors import UserError
from robot_io.transport import TileDecoder, TileEncoder, TransportParams, ZenohBridge


def _pair(export, import_, latched=()):
    port = free_port()
    a = ZenohBridge(TransportParams(listen=(f"tcp/127.0.0.1:{port}",)), export, (),
                    latched=latched).bind(Bus())
    b = ZenohBridge(TransportParams(listen=(), connect=(f"tcp/127.0.0.1:{port}",)), (),
                    import_, latched=latched).bind(Bus())
    return a, b


def _pump(a, b, until, timeout=5.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end and not until():
        a.step(0.0)
        b.step(0.0)
        time.sleep(0.02)


def test_messages_cross_over_loopback_unchanged():
    a, b = _pair(("scan", "cmd_vel"), ("scan", "cmd_vel"))
    try:
        got = []
        b.bus.on("scan", got.append)
        time.sleep(0.3)
        scan = m.LaserScan(1.0, -1.57, 0.01745, np.linspace(1, 5, 181), 0.05, 80.0)
        a.bus.publish("scan", scan)
        _pump(a, b, lambda: got)
        assert got and np.allclose(got[0].ranges, scan.ranges)
        assert got[0].stamp == scan.stamp
    finally:
        a.close()
        b.close()


def test_latched_goal_and_map_reach_a_late_joiner_as_tiles():
    port = free_port()
    a = ZenohBridge(TransportParams(listen=(f"tcp/127.0.0.1:{port}",)),
                    ("pose_goal", "cspace/lidar"), (),
                    latched=("pose_goal", "cspace/lidar")).bind(Bus())
    cells = np.full((400, 400), -1, np.int8)
    cells[50:60, 50:90] = 0
    a.bus.publish("pose_goal", m.PoseGoal(0.0, 7, (m.Goal(1.0, 2.0),)))
    a.bus.publish("cspace/lidar", m.CSpaceGrid(0.0, 0.05, 0.0, 0.0, cells))
    a.step(0.0)
    time.sleep(0.3)
    b = ZenohBridge(TransportParams(listen=(), connect=(f"tcp/127.0.0.1:{port}",)), (),
                    ("pose_goal", "cspace/lidar"),
                    latched=("pose_goal", "cspace/lidar")).bind(Bus())
    try:
        goals, grids = [], []
        b.bus.on("pose_goal", goals.append)
        b.bus.on("cspace/lidar", grids.append)
        time.sleep(0.5)
        changed = cells.copy()
        changed[200, 200] = 100
        a.bus.publish("cspace/lidar", m.CSpaceGrid(1.0, 0.05, 0.0, 0.0, changed))
        _pump(a, b, lambda: goals and grids)
        assert goals and goals[0].goal_id == 7
        assert grids and np.array_equal(grids[-1].cells, changed)
        whole, sent = a.bytes_saved()["cspace/lidar"]
        assert sent < whole / 100  # tiles, compressed: not whole grids
    finally:
        a.close()
        b.close()


def test_tile_encoder_sends_only_changes():
    encoder, decoder = TileEncoder(64, 6), TileDecoder()
    cells = np.zeros((300, 500), np.int8)
    first = encoder.encode(m.CSpaceGrid(0.0, 0.05, 1.0, 2.0, cells))
    assert np.array_equal(decoder.decode(first).cells, cells)
    assert encoder.encode(m.CSpaceGrid(0.5, 0.05, 1.0, 2.0, cells)) is None  # no change
    moved = cells.copy()
    moved[10, 490] = 100
    update = encoder.encode(m.CSpaceGrid(1.0, 0.05, 1.0, 2.0, moved))
    grid = decoder.decode(update)
    assert np.array_equal(grid.cells, moved) and (grid.origin_x, grid.origin_y) == (1.0, 2.0)
    assert len(update) < len(first)


def test_port_in_use_is_a_clear_error():
    port = free_port()
    a = ZenohBridge(TransportParams(listen=(f"tcp/127.0.0.1:{port}",)), ("scan",), ())
    try:
        with pytest.raises(UserError, match="port already in use"):
            ZenohBridge(TransportParams(listen=(f"tcp/127.0.0.1:{port}",)), ("scan",), ())
    finally:
        a.close()


def test_a_topic_cannot_go_both_ways():
    with pytest.raises(UserError, match="both exported and imported"):
        ZenohBridge(TransportParams(listen=()), ("scan",), ("scan",))


def test_distributed_run_reaches_the_goal_over_zenoh(capsys):
    """Simulator (camera included) + control in this process, mapping + planning in another,
    on loopback. On a loaded host the child's start alone took 26 s of the run's wall-clock
    time, so the run may take 120 s; it ends when the goal is reached (about 15 s here)."""
    import json

    from optctl.app.cli import main

    assert main(["run", "--distributed", "--world", "corridor", "--goal", "6,1",
                 "--duration", "120", "--json", "--quiet"]) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["processes"] == 2
    assert summary["reached"] == 1 and summary["collisions"] == 0
    zenoh = summary["zenoh_messages"]
    assert zenoh["received"] > 0
    # the whole stack: the camera runs here, its mapper there, and its maps come back
    assert zenoh["sent_by_topic"]["camera/image"] > 0
    assert zenoh["received_by_topic"]["cspace/vision"] > 0
    # the monitor (this process) sees the child's planner status: plans and state
    assert summary["plans"] > 0 and summary["planner_state"] == "ok"
    assert summary["result"] == "reached"
