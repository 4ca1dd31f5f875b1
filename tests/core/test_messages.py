"""Fuzzed messages: path lists (NaN, inf, overflow), CDR decoding, C-space tile batches.

A path list is accepted only when every segment's start and end pose is finite and
consecutive segments meet (``validate`` / ``from_path_list``); otherwise it raises the
segment module's typed errors. CDR for every type of ``robot_io.ros.CONVERSIONS`` and the
Zenoh tile batches decode or raise :class:`~optctl.errors.FormatError`; a bad tile batch
leaves the decoder's grid as it was.
"""

from __future__ import annotations

import math
import zlib

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from optctl.core import messages as m
from optctl.core.errors import FormatError, UserError
from planning import segments as sg
from robot_io import ros, transport
from robot_io.transport import TileDecoder, TileEncoder

FUZZ = settings(max_examples=1000, deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.too_slow])

# ----------------------------------------------------------------------------- path lists

FLOATS = st.one_of(st.floats(), st.sampled_from([0.0, 1.0, -1.0, 0.5, 1e-300, 5e-324, 1e300,
                                                 -1e300, math.pi, math.nan, math.inf]))
SEG_TYPES = st.one_of(st.sampled_from(list(m.SegType)), st.integers(-2, 6))
SEGMENTS = st.builds(m.PathSegment, SEG_TYPES, FLOATS, FLOATS, FLOATS, FLOATS, FLOATS,
                     FLOATS, FLOATS, FLOATS, FLOATS)
LIMITS = sg.SegmentLimits(1.0, 1.0, 0.5, 0.5)


def _check_accepted(path: tuple[m.PathSegment, ...]) -> None:
    previous = None
    for seg in path:
        start, end = sg.start_pose(seg), sg.end_pose(seg)
        assert all(math.isfinite(v) for v in start + end), seg
        assert seg.length >= 0 and min(seg.max_speed, seg.max_spin, seg.max_accel,
                                       seg.max_decel) > 0
        if previous is not None:
            assert math.hypot(start[0] - previous[0], start[1] - previous[1]) \
                <= sg.GAP_TOLERANCE_M
        previous = end


def _validate(segments: list[m.PathSegment]) -> None:
    try:
        path = sg.from_path_list(m.PathList(0.0, 1, tuple(segments)))
    except UserError:  # InvalidSegmentError, DiscontinuousPathError
        return
    _check_accepted(path)


@FUZZ
@given(st.lists(SEGMENTS, max_size=4))
def test_path_list_arbitrary_segments(segments):
    _validate(segments)


@st.composite
def chained(draw):
    """Mostly continuous paths built by the constructors, then one field broken."""
    x = y = psi = 0.0
    path = []
    for _ in range(draw(st.integers(1, 4))):
        kind = draw(st.sampled_from(list(m.SegType)))
        length = draw(st.floats(0.0, 50.0))
        if kind == m.SegType.LINE:
            seg = sg.line(x, y, psi, length, LIMITS)
        elif kind == m.SegType.ARC:
            seg = sg.arc(x, y, psi, draw(st.sampled_from([-2.0, -0.5, 0.1, 1.0, 3.0])),
                         length, LIMITS)
        else:
            seg = sg.spin(x, y, psi, draw(st.floats(-7.0, 7.0)), LIMITS)
        path.append(seg)
        x, y, psi = sg.end_pose(seg)
    if draw(st.booleans()):
        i = draw(st.integers(0, len(path) - 1))
        field = draw(st.sampled_from(["ref_x", "init_tan_angle", "length", "curvature",
                                      "max_speed", "max_decel"]))
        values = {f: getattr(path[i], f) for f in m.PathSegment.__slots__}
        values[field] = draw(FLOATS)
        path[i] = m.PathSegment(**values)
    return path


@FUZZ
@given(chained())
def test_path_list_broken_chains(segments):
    _validate(segments)


# ----------------------------------------------------------------------------- CDR


def _samples() -> dict[type, object]:
    """One valid message of every type the ROS edge converts."""
    seg = sg.line(0.0, 0.0, 0.0, 1.0, LIMITS)
    crawler = m.CrawlerState(1.0, 3, 0, 0.5, 0.5, 0.0, 0.0, 0.0, m.SegType.LINE, 0.4)
    grid = np.arange(12, dtype=np.int8).reshape(3, 4)
    return {
        m.LaserScan: m.LaserScan(1.0, -1.0, 0.5, np.array([1.0, np.inf, 2.0]), 0.1, 30.0),
        m.CSpaceGrid: m.CSpaceGrid(1.0, 0.05, -1.0, 2.0, grid),
        m.CSpaceTile: m.CSpaceTile(1.0, 4, 8, grid),
        m.PoseEstimate: m.PoseEstimate(1.0, 1.0, 2.0, 0.3, 0.5, 0.1),
        m.GroundTruth: m.GroundTruth(1.0, 1.0, 2.0, 0.3, 0.5, 0.1),
        m.VelocityCommand: m.VelocityCommand(1.0, 0.5, -0.2),
        m.GpsFix: m.GpsFix(1.0, 41.5, -81.6, 200.0),
        m.Image: m.Image(1.0, np.zeros((2, 3, 3), np.uint8)),
        m.PathList: m.PathList(1.0, 3, (seg,), 1),
        m.CrawlerState: crawler,
        m.SpeedNominal: m.SpeedNominal(1.0, 3, 0.4),
        m.PoseGoal: m.PoseGoal(1.0, 1, (m.Goal(1.0, 2.0, None), m.Goal(3.0, 4.0, 0.5))),
        m.RawOdometry: m.RawOdometry(1.0, 0.1, 0.2, 0.3, 0.4, 0.0),
        m.SonarPings: m.SonarPings(1.0, np.full(8, 2.0), 0.1, 5.0),
        m.Status: m.Status(1.0, "planner", "ok", "fine", (("plans", 2),)),
        m.Goal: m.Goal(1.0, 2.0, None),
        m.PathSegment: seg,
        m.GridTiles: m.GridTiles(1.0, 0.05, -1.0, 2.0, 4, 3, True,
                                 (m.CSpaceTile(1.0, 0, 0, grid),)),
    }


SAMPLES = {kind: ros.serialize(message)[1] for kind, message in _samples().items()}
KINDS = list(ros.CONVERSIONS)


def _deserialize(data: bytes, kind: type) -> None:
    try:
        message = ros.deserialize(data, ros.CONVERSIONS[kind].ros_type, kind, 1.0)
    except FormatError:
        return
    assert isinstance(message, kind)


def test_every_conversion_has_a_sample():
    assert set(SAMPLES) == set(ros.CONVERSIONS)


@FUZZ
@given(st.sampled_from(KINDS), st.binary(max_size=300))
def test_cdr_any_bytes(kind, data):
    _deserialize(data, kind)


@FUZZ
@given(st.sampled_from(KINDS), st.lists(st.tuples(st.integers(0, 10_000), st.integers(0, 255)),
                                        min_size=1, max_size=6),
       st.integers(0, 64))
def test_cdr_mutated_messages(kind, flips, cut):
    data = bytearray(SAMPLES[kind])
    for index, value in flips:
        data[index % len(data)] = value  # sequence lengths, string sizes, enum values ...
    _deserialize(bytes(data[:len(data) - cut]), kind)


# ----------------------------------------------------------------------------- tile batches

GRID = m.CSpaceGrid(1.0, 0.05, 0.0, 0.0, (np.arange(20 * 13) % 101).astype(np.int8)
                    .reshape(20, 13))
BATCH = zlib.decompress(TileEncoder(8, 6).encode(GRID))


def _decode(decoder: TileDecoder, payload: bytes) -> None:
    before = None if decoder.cells is None else decoder.cells.copy()
    try:
        grid = decoder.decode(payload)
    except FormatError:
        after = decoder.cells
        assert (before is None and after is None) or np.array_equal(before, after)
        return
    assert grid.cells.shape == (grid.height, grid.width) and grid.resolution_m > 0


@FUZZ
@given(st.binary(max_size=200), st.booleans())
def test_tile_decoder_any_bytes(data, compress):
    _decode(TileDecoder(), zlib.compress(data) if compress else data)


@FUZZ
@given(st.lists(st.tuples(st.integers(0, 10_000), st.integers(0, 255)), min_size=1,
                max_size=6), st.booleans())
def test_tile_decoder_mutated_batches(flips, warm):
    decoder = TileDecoder()
    if warm:
        decoder.decode(zlib.compress(BATCH))
    data = bytearray(BATCH)
    for index, value in flips:
        data[index % len(data)] = value
    _decode(decoder, zlib.compress(bytes(data)))


def test_tile_decoder_refuses_a_zlib_bomb(monkeypatch):
    monkeypatch.setattr(transport, "MAX_GRID_BYTES", 1 << 16)  # 256 MiB scaled down
    bomb = zlib.compress(bytes(1 << 22), 9)  # 4 MiB of zeros in 4 KiB
    assert len(bomb) < 1 << 16
    with pytest.raises(FormatError, match="more than"):
        TileDecoder().decode(bomb)
