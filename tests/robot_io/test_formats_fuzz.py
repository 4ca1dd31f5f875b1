"""Fuzzed log formats: NMEA (decoder and GPS driver), CARMEN, URG-04LX, MovingAI.

Whatever bytes come in, a parser returns a result whose invariants hold or raises one of
the project's typed errors (:class:`optctl.errors.OptctlError`); anything else fails the
test. Each target runs 1000 derandomized examples with no example database, so CI sees the
same inputs every time. The ``*_real`` variants mutate lines of ``../shared/data``.
"""

from __future__ import annotations

import gzip
import math

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from optctl.core.bus import Bus
from optctl.core.errors import OptctlError
from optctl.core.robot import RobotProfile
from robot_io import ros
from robot_io.driver_params import DriversParams
from robot_io.formats.carmen import CarmenLog, CarmenOdom, CarmenScan
from robot_io.formats.movingai import parse_map, parse_scen, read_map
from robot_io.formats.nmea import NmeaDecoder
from robot_io.formats.urg import BEAMS, MIN_TOKENS, parse_urg
from robot_io.gps import GpsSerialDriver

FUZZ = settings(max_examples=1000, deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
GARBAGE = st.binary(max_size=400)
# tokens that probe number parsing: signs, exponents, overflow, NaN/inf, empty, junk
NUMBERS = st.sampled_from(["0", "1", "-1", "2", "180", "361", "0.5", "1e3", "-0", "nan",
                           "inf", "-inf", "1e400", "9" * 25, "-" + "9" * 25, "100001", "x",
                           "", "0x1F", "1_0", "\u0661"])


EDITS = st.lists(st.tuples(st.integers(0, 1000), st.sampled_from(["replace", "drop", "dup",
                                                                  "cut"]), NUMBERS),
                min_size=1, max_size=3)


def _mutate(draw, line: str) -> str:
    """A real line with a few fields replaced, dropped, duplicated, or cut short."""
    sep = "," if "," in line else " "
    fields = line.split(sep)
    for index, action, token in draw(EDITS):
        if not fields:
            break
        i = index % len(fields)
        if action == "replace":
            fields[i] = token
        elif action == "drop":
            del fields[i]
        elif action == "dup":
            fields.insert(i, fields[i])
        else:
            fields = fields[:i]
    return sep.join(fields)


def _nmea_line(body: str, checksum: bool = True) -> bytes:
    value = 0
    for char in body.encode("ascii", "replace"):
        value ^= char
    return (f"${body}*{value:02X}\r\n" if checksum else f"${body}\r\n").encode("ascii",
                                                                            "replace")


# ----------------------------------------------------------------------------- NMEA

SENTENCES = ["GPGGA,123519,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,",
             "GPRMC,123519,A,4807.038,N,01131.000,E,022.4,084.4,230394,003.1,W",
             "GPVTG,054.7,T,034.4,M,005.5,N,010.2,K",
             "GPZDA,201530.00,04,07,2002,00,00",
             "GNRMC,235959.99,A,8959.999,S,17959.999,W,0.0,359.9,311299,,,D",
             "GPGSA,A,3,04,05,,09,12,,,24,,,,,2.5,1.3,2.1"]


def _check_fixes(decoder: NmeaDecoder, fixes: list) -> None:
    assert len(fixes) == decoder.counters.fixes
    for fix in fixes:
        assert abs(fix.latitude_deg) <= 90 and abs(fix.longitude_deg) <= 180
        message = fix.message(0.0, 5.0)
        assert math.isfinite(message.position_variance_m2) \
            and message.position_variance_m2 > 0
        ros.serialize(message)  # what the recorder and the Zenoh bridge do with it


def _decode(chunks: list[bytes], require_checksum: bool) -> None:
    decoder = NmeaDecoder(require_checksum)
    fixes = []
    for chunk in chunks:
        fixes += decoder.feed(chunk)
    fixes += decoder.flush()
    _check_fixes(decoder, fixes)


@FUZZ
@given(st.lists(GARBAGE, max_size=4), st.booleans())
def test_nmea_decoder_any_bytes(chunks, require_checksum):
    _decode(chunks, require_checksum)


@st.composite
def nmea_streams(draw, lines=SENTENCES):
    out = []
    for _ in range(draw(st.integers(1, 3))):
        line = _mutate(draw, draw(st.sampled_from(lines)).lstrip("$").split("*")[0])
        out.append(_nmea_line(line, draw(st.booleans())))
        if draw(st.booleans()):
            out.append(draw(st.binary(max_size=8)))
    return out


@FUZZ
@given(nmea_streams(), st.booleans())
def test_nmea_decoder_mutated_sentences(chunks, require_checksum):
    _decode(chunks, require_checksum)


@pytest.fixture(scope="module")
def real_nmea(shared_data) -> list[str]:
    lines = []
    for path in sorted((shared_data / "gps_nmea").rglob("*")):
        if path.suffix in (".nmea", ".log"):
            text = path.read_bytes().decode("ascii", "replace")
            lines += [line.strip() for line in text.splitlines() if line.startswith("$")]
    assert len(lines) > 100
    return lines


@FUZZ
@given(data=st.data())
def test_nmea_decoder_mutated_real_lines(real_nmea, data):
    chunks = data.draw(nmea_streams(real_nmea))
    _decode(chunks, data.draw(st.booleans()))


class _FakePort:
    """What pyserial's Serial offers the driver: ``read``, ``in_waiting``, ``close``."""

    def __init__(self, chunks: list[bytes]):
        self.chunks = list(chunks)

    @property
    def in_waiting(self) -> int:
        return len(self.chunks[0]) if self.chunks else 0

    def read(self, size: int) -> bytes:
        return self.chunks.pop(0) if self.chunks else b""

    def close(self) -> None:
        pass


@FUZZ
@given(st.one_of(st.lists(GARBAGE, max_size=3), nmea_streams()))
def test_gps_driver_line_handling(chunks):
    bus = Bus()
    driver = GpsSerialDriver(DriversParams(), RobotProfile(), port="/dev/fake",
                             opener=lambda *args: _FakePort(chunks))
    driver.bind(bus)
    received = bus.subscribe("gps/fix", depth=100)
    for step in range(len(chunks) + 1):
        driver.step(0.1 * step)
    fixes = received.take()
    for fix in fixes:
        assert abs(fix.latitude_deg) <= 90 and math.isfinite(fix.position_variance_m2)
    assert len(fixes) + driver.epochs.duplicates == driver.decoder.counters.fixes


# ----------------------------------------------------------------------------- CARMEN

CARMEN_KINDS = ("FLASER", "ROBOTLASER1", "LASER_READING", "ODOM")


def _read_carmen(path, strict: bool) -> None:
    log = CarmenLog(path, strict=strict)
    try:
        records = list(log)
    except OptctlError:
        assert strict  # otherwise a bad record is counted and skipped
        return
    for record in records:
        assert isinstance(record, CarmenScan | CarmenOdom)
        pose = (record.x, record.y, record.theta, record.stamp)
        assert all(math.isfinite(v) for v in pose)
        if isinstance(record, CarmenScan):
            assert len(record.ranges) > 0
            record.to_message()  # a LaserScan the mapper accepts
    assert sum(log.skipped.values()) >= len(log.problems)
    log.report()


@pytest.fixture(scope="module")
def scratch(tmp_path_factory):
    return tmp_path_factory.mktemp("fuzz") / "log"


@FUZZ
@given(GARBAGE, st.sampled_from(["plain", "gzip", "gzip-cut"]), st.booleans())
def test_carmen_any_bytes(scratch, data, packing, strict):
    if packing != "plain":
        packed = gzip.compress(data)
        data = packed if packing == "gzip" else packed[:len(packed) // 2]
    scratch.write_bytes(data)
    _read_carmen(scratch, strict)


@st.composite
def carmen_lines(draw, real: list[str] | None = None):
    lines = []
    for _ in range(draw(st.integers(1, 2))):
        if real:
            lines.append(_mutate(draw, draw(st.sampled_from(real))))
        else:
            kind = draw(st.sampled_from(CARMEN_KINDS))
            n = draw(st.sampled_from(["3", "2", "0", "-1", "x", "100001", "180"]))
            tokens = draw(st.lists(NUMBERS, max_size=24))
            lines.append(" ".join([kind, n, *tokens]))
    return "\n".join(lines) + draw(st.sampled_from(["\n", "", "\r\n"]))


@FUZZ
@given(carmen_lines(), st.booleans())
def test_carmen_structured_records(scratch, text, strict):
    scratch.write_text(text, encoding="utf-8")
    _read_carmen(scratch, strict)


@pytest.fixture(scope="module")
def real_carmen(shared_data) -> list[str]:
    lines = []
    for name in ("intel-corrected.log.gz", "csail_raw_odometry/csail.corrected.gfs"):
        path = shared_data / "carmen" / name
        opener = gzip.open if name.endswith(".gz") else open
        with opener(path, "rt", encoding="ascii", errors="replace") as stream:
            kept = 0
            for line in stream:
                if line.split(" ", 1)[0] in CARMEN_KINDS:
                    lines.append(line.strip())
                    kept += 1
                if kept >= 200:
                    break
    assert len(lines) >= 300
    return lines


@FUZZ
@given(data=st.data())
def test_carmen_mutated_real_lines(scratch, real_carmen, data):
    scratch.write_text(data.draw(carmen_lines(real_carmen)), encoding="utf-8")
    _read_carmen(scratch, data.draw(st.booleans()))


# ----------------------------------------------------------------------------- URG-04LX


def _parse_urg(text: str) -> None:
    try:
        log = parse_urg(text)
    except OptctlError:
        return
    assert log.ranges_mm.shape == (len(log), BEAMS)
    assert (log.ranges_mm >= 0).all()
    assert len(log) == 1 or (log.stamps_s[1:] > log.stamps_s[:-1]).all()


@FUZZ
@given(st.text(max_size=300))
def test_urg_any_text(text):
    _parse_urg(text)


@st.composite
def urg_lines(draw, real: list[str] | None = None):
    lines = []
    for _ in range(draw(st.integers(1, 3))):
        if real:
            tokens = draw(st.sampled_from(real)).split()
        else:
            tokens = [draw(st.sampled_from(["212387282", "1", "0"]))] + ["100"] * (
                MIN_TOKENS - 1)
        for _ in range(draw(st.integers(0, 4))):
            i = draw(st.integers(0, len(tokens) - 1))
            tokens[i] = draw(NUMBERS)
        cut = draw(st.sampled_from([None, None, MIN_TOKENS - 1, 30, 3]))
        lines.append(" ".join(tokens[:cut]))
    return "\n".join(lines)


@FUZZ
@given(urg_lines())
def test_urg_structured_lines(text):
    _parse_urg(text)


@pytest.fixture(scope="module")
def real_urg(shared_data) -> list[str]:
    with open(shared_data / "urg04lx" / "exp1.dat", encoding="ascii") as stream:
        return [next(stream).strip() for _ in range(20)]


@FUZZ
@given(data=st.data())
def test_urg_mutated_real_lines(real_urg, data):
    _parse_urg(data.draw(urg_lines(real_urg)))


# ----------------------------------------------------------------------------- MovingAI


def _parse_map(text: str) -> None:
    try:
        blocked = parse_map(text)
    except OptctlError:
        return
    lines = text.splitlines()
    end = next(i for i, line in enumerate(lines) if line.split() == ["map"])
    header = dict(line.split() for line in lines[:end])
    assert blocked.dtype == bool
    assert blocked.shape == (int(header["height"]), int(header["width"]))


def _parse_scen(text: str) -> None:
    try:
        scenarios = parse_scen(text)
    except OptctlError:
        return
    for s in scenarios:
        assert 0 <= s.start_col < s.width and 0 <= s.goal_row < s.height
        assert math.isfinite(s.optimal_length) and s.optimal_length >= 0


@FUZZ
@given(st.text(max_size=200))
def test_movingai_any_text(text):
    _parse_map(text)
    _parse_scen(text)


@FUZZ
@given(GARBAGE)
def test_movingai_any_bytes(scratch, data):
    scratch.write_bytes(data)
    try:
        blocked = read_map(scratch)
    except OptctlError:
        return
    assert blocked.dtype == bool and blocked.size > 0


@st.composite
def map_texts(draw):
    sizes = st.sampled_from(["1", "2", "3", "0", "-1", "x", "1e3", "9" * 20])
    header = [f"type {draw(st.sampled_from(['octile', '']))}".strip(),
              f"height {draw(sizes)}", f"width {draw(sizes)}"]
    header = draw(st.permutations(header))
    rows = draw(st.lists(st.text(alphabet=".@GSTWO\r\t ", max_size=4), max_size=4))
    return "\n".join([*header, draw(st.sampled_from(["map", "map x", "", " map"])), *rows])


@st.composite
def scen_texts(draw):
    lines = [draw(st.sampled_from(["version 1", "", "version x"]))]
    for _ in range(draw(st.integers(1, 3))):
        fields = ["0", "maps/arena.map", "49", "49", "1", "2", "30", "40", "42.5"]
        for _ in range(draw(st.integers(0, 3))):
            fields[draw(st.integers(0, 8))] = draw(NUMBERS)
        if draw(st.booleans()):
            fields = fields[:draw(st.integers(0, 9))]
        lines.append(draw(st.sampled_from(["\t", " "])).join(fields))
    return "\n".join(lines)


@FUZZ
@given(map_texts(), scen_texts())
def test_movingai_structured(map_text, scen_text):
    _parse_map(map_text)
    _parse_scen(scen_text)


@pytest.fixture(scope="module")
def real_movingai(shared_data) -> tuple[list[str], list[str]]:
    maps = sorted((shared_data / "movingai" / "maps").glob("*.map"))
    scens = sorted((shared_data / "movingai" / "scen").glob("*.scen"))
    header = maps[0].read_text(encoding="ascii").splitlines()[:6]
    scen = scens[0].read_text(encoding="ascii").splitlines()[:40]
    return header, scen


@FUZZ
@given(data=st.data())
def test_movingai_mutated_real(real_movingai, data):
    header, scen = real_movingai
    lines = header[:4]
    i = data.draw(st.integers(0, 3))
    lines[i] = _mutate(data.draw, lines[i])
    rows = data.draw(st.lists(st.sampled_from([".", "@", "..", "@.", ".T.", "G\r"]),
                              max_size=4))
    _parse_map("\n".join(lines + rows))
    picked = data.draw(st.lists(st.sampled_from(scen), max_size=4))
    _parse_scen("\n".join(_mutate(data.draw, line) for line in picked))
