"""The recorder's choices: topic selection, chunk compression, maps as keyframes and tiles.

All in process on a bare bus with made-up messages (no stack run): cheap.
"""

from __future__ import annotations

import numpy as np
import pytest
from mcap.records import Chunk
from mcap.stream_reader import StreamReader

from optctl.core import messages as m
from optctl.core.bus import Bus
from optctl.core.errors import UserError
from robot_io.bag_repair import repair_bag, scan_mcap
from robot_io.recording import (
    BagRecorder,
    TopicFilter,
    bag_summary,
    diff_tiles,
    final_maps,
    live_messages,
    read_bag,
)


def _odometry(t: float) -> m.RawOdometry:
    return m.RawOdometry(t, 0.1 * t, 0.2 * t, 0.1, 0.2, 0.0)


def _scan(t: float) -> m.LaserScan:
    return m.LaserScan(t, -1.0, 0.01, np.full(200, 3.0), 0.1, 10.0)


def _grid(t: float, cells: np.ndarray, origin=(-5.0, -5.0)) -> m.CSpaceGrid:
    return m.CSpaceGrid(t, 0.05, origin[0], origin[1], cells)


def _chunk_compressions(bag) -> set[str]:
    (file,) = bag.glob("*.mcap")
    with file.open("rb") as stream:
        return {r.compression for r in StreamReader(stream, emit_chunks=True).records
                if isinstance(r, Chunk)}


# ------------------------------------------------------------------ topic selection


def test_include_and_exclude_keep_exactly_the_matched_topics(tmp_path):
    bus = Bus()
    recorder = BagRecorder(tmp_path / "sel", include=["/cspace/.*", "scan", "odom.*"],
                           exclude=[".*/vision.*", "/odom_raw"]).attach(bus)
    cells = np.zeros((64, 64), np.int8)
    for i in range(5):
        t = 0.1 * i
        bus.publish("scan", _scan(t))
        bus.publish("scan_front", _scan(t))  # "scan" must match the whole name
        bus.publish("odom_raw", _odometry(t))  # included by odom.*, excluded by name
        bus.publish("odometer", _odometry(t))
        bus.publish("cspace/lidar", _grid(t, cells))
        bus.publish("cspace/vision", _grid(t, cells))
        bus.publish("cspace/lidar/updates", m.CSpaceTile(t + 0.05, 0, 0, cells[:32, :32]))
        bus.publish("cspace/vision/updates", m.CSpaceTile(t + 0.05, 0, 0, cells[:32, :32]))
        bus.publish("camera/image", m.Image(t, np.zeros((4, 4, 3), np.uint8)))
    recorder.close()
    assert set(bag_summary(tmp_path / "sel")["topics"]) == {
        "scan", "odometer", "cspace/lidar", "cspace/lidar/updates"}


def test_an_image_answers_to_the_name_it_is_recorded_under():
    keep = TopicFilter(exclude=["/camera/image/compressed"])
    assert not keep("camera/image", "camera/image/compressed")
    assert keep("camera/image/status")
    with pytest.raises(UserError, match="regular expression"):
        TopicFilter(include=["(unclosed"])


# ------------------------------------------------------------------ compression


@pytest.mark.parametrize("compression,header", [("zstd", "zstd"), ("lz4", "lz4"),
                                                ("none", "")])
def test_chunks_are_compressed_as_asked_and_read_back(tmp_path, compression, header):
    bag = tmp_path / compression
    with BagRecorder(bag, compression=compression) as recorder:
        for i in range(300):  # 3 s at 100 Hz: several 0.5 s chunks
            recorder.write("odom_raw", _odometry(0.01 * i))
            recorder.write("scan", _scan(0.01 * i))
    assert _chunk_compressions(bag) == {header}
    summary = bag_summary(bag)
    assert summary["compression"] == compression and summary["messages"] == 600
    assert sum(1 for _ in read_bag(bag)) == 600
    # a recorder killed mid-chunk: the complete compressed chunks are recovered, compressed
    (file,) = bag.glob("*.mcap")
    cut = tmp_path / "cut"
    cut.mkdir()
    (cut / "cut.mcap").write_bytes(file.read_bytes()[: file.stat().st_size * 2 // 3])
    assert scan_mcap(cut).summary()["compression"] == compression
    figures = repair_bag(cut, tmp_path / "fixed")
    assert 0 < figures["written"] < 600
    assert _chunk_compressions(tmp_path / "fixed") == {header}


def test_zstd_shrinks_a_scan_stream(tmp_path):
    sizes = {}
    for compression in ("none", "zstd"):
        with BagRecorder(tmp_path / compression, compression=compression) as recorder:
            for i in range(200):
                recorder.write("scan", _scan(0.01 * i))
        sizes[compression] = bag_summary(tmp_path / compression)["size_bytes"]
    assert sizes["zstd"] < 0.2 * sizes["none"]


def test_an_unknown_compression_is_refused(tmp_path):
    with pytest.raises(UserError, match="zstd"):
        BagRecorder(tmp_path / "bad", compression="bz2")
    assert not (tmp_path / "bad").exists()


# ------------------------------------------------------------------ maps as keyframes


def _map_run(bus: Bus) -> tuple[list[m.CSpaceGrid], np.ndarray]:
    """A mapper's publications: full grids at 2 Hz, tiles between, some changes made just
    before a full grid (not in any tile), and a grid that grows. Returns the full grids
    and the final map (the last grid with the tiles after it)."""
    rng = np.random.default_rng(3)
    cells = np.full((96, 128), -1, np.int8)
    grids = []
    final = None
    for step in range(40):  # 20 Hz for 2 s
        t = 0.05 * step
        r, c = rng.integers(0, cells.shape[0] - 8), rng.integers(0, cells.shape[1] - 8)
        cells[r:r + 8, c:c + 8] = rng.integers(0, 101)
        if step == 25:  # the mapper grows its grid: new shape and origin
            grown = np.full((160, 160), -1, np.int8)
            grown[32:128, 16:144] = cells
            cells = grown
        if step % 10 == 0 or step == 25:
            grid = _grid(t, cells, origin=(-5.0, -5.0) if step < 25 else (-5.8, -6.6))
            grids.append(grid)
            bus.publish("cspace/lidar", grid)
            final = np.array(grid.cells)
        else:
            tile = m.CSpaceTile(t, (c // 32) * 32, (r // 32) * 32,
                                cells[(r // 32) * 32:(r // 32) * 32 + 64,
                                      (c // 32) * 32:(c // 32) * 32 + 64])
            bus.publish("cspace/lidar/updates", tile)
            h, w = tile.cells.shape
            final[tile.row:tile.row + h, tile.col:tile.col + w] = tile.cells
            cells[5, 5] = step  # changed after the tile: only the next full grid has it
    return grids, final


def test_maps_are_recorded_as_keyframes_and_rebuilt_cell_for_cell(tmp_path):
    bus = Bus()
    recorder = BagRecorder(tmp_path / "keys").attach(bus)
    grids, final = _map_run(bus)
    recorder.close()
    counts = bag_summary(tmp_path / "keys")["topics"]
    assert counts["cspace/lidar"] == 2  # the first grid and the grown one, nothing else
    rebuilt = [g for t, _, g in live_messages(tmp_path / "keys") if t == "cspace/lidar"]
    assert [g.stamp for g in rebuilt] == [g.stamp for g in grids]
    for live, got in zip(grids, rebuilt, strict=True):
        assert np.array_equal(live.cells, got.cells)
        assert (live.origin_x, live.origin_y, live.resolution_m) == pytest.approx(
            (got.origin_x, got.origin_y, got.resolution_m))
    # the mapper's own tiles are given back, not the recorder's keyframe diffs and marks
    live_tiles = [t for t, _, _ in live_messages(tmp_path / "keys", ["cspace/lidar/updates"])]
    assert len(live_tiles) == 40 - len(grids)
    assert np.array_equal(final_maps(tmp_path / "keys")["cspace/lidar"].cells, final)


def test_full_maps_keeps_every_grid(tmp_path):
    bus = Bus()
    recorder = BagRecorder(tmp_path / "full", full_maps=True).attach(bus)
    grids, final = _map_run(bus)
    recorder.close()
    assert bag_summary(tmp_path / "full")["topics"]["cspace/lidar"] == len(grids)
    assert np.array_equal(final_maps(tmp_path / "full")["cspace/lidar"].cells, final)


def test_a_map_without_its_tiles_is_recorded_whole(tmp_path):
    bus = Bus()
    recorder = BagRecorder(tmp_path / "no-tiles", exclude=[".*/updates"]).attach(bus)
    grids, _ = _map_run(bus)
    recorder.close()
    assert bag_summary(tmp_path / "no-tiles")["topics"] == {"cspace/lidar": len(grids)}


def test_diff_tiles_cover_exactly_the_changed_blocks():
    old = np.zeros((70, 100), np.int8)
    new = old.copy()
    new[3, 3] = new[3, 40] = new[69, 99] = 50  # blocks (0,0), (0,1) adjacent; (2,3) at the edge
    tiles = diff_tiles(old, new, 1.0)
    assert [(t.row, t.col, t.cells.shape) for t in tiles] == [(0, 0, (32, 64)),
                                                             (64, 96, (6, 4))]
    patched = old.copy()
    for t in tiles:
        patched[t.row:t.row + t.cells.shape[0], t.col:t.col + t.cells.shape[1]] = t.cells
    assert np.array_equal(patched, new)
    assert diff_tiles(old, old, 1.0) == []
