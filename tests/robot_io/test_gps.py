"""GPS: pynmea2 decoding against gpsd's reference output, and the serial driver on a pty."""

from __future__ import annotations

import datetime as dt
import errno
import json
import math
import os
import random

import pytest
import serial
from conftest import Pty

from optctl.core.bus import Bus
from optctl.core.errors import FormatError, UserError
from optctl.core.messages import FixStatus
from optctl.core.robot import RobotProfile
from robot_io import serial_port
from robot_io.driver_params import DriversParams
from robot_io.formats.nmea import NmeaDecoder, read_nmea
from robot_io.gps import GpsSerialDriver

CAPTURES = ("haicom-305N.log", "bundg_zeus_9.log")
# gpsd moves dates before 2017 forward 1024 GPS weeks (its week-rollover guard), so its
# output for the 2007 Haicom capture says 2026; the receiver itself said 2007-04-08.
GPSD_ROLLOVER_S = 1024 * 7 * 86400
GPSD_ROLLOVER_BEFORE_S = 1483228800  # 2017-01-01


def _gpsd_time_ms(tpv: dict) -> int | None:
    if "time" not in tpv:
        return None
    stamp = dt.datetime.fromisoformat(tpv["time"].replace("Z", "+00:00")).timestamp()
    return round(stamp * 1000)


def _our_time_ms(utc_time_s: float) -> int | None:
    if not math.isfinite(utc_time_s):
        return None
    if utc_time_s < GPSD_ROLLOVER_BEFORE_S:
        utc_time_s += GPSD_ROLLOVER_S
    return round(utc_time_s * 1000)


POSITION_SENTENCES = ("GGA", "RMC", "GLL")


def _reference(chk_path) -> tuple[list[tuple[str, dict | None]], dict]:
    """(sentence, first TPV gpsd printed after it and before the next position sentence, or
    None), and time -> positions gpsd reported."""
    pairs: list[tuple[str, dict | None]] = []
    by_time: dict = {}
    owner = None  # index of the last position sentence, until a TPV answers it
    for line in chk_path.read_text().splitlines():
        if line.startswith("$"):
            pairs.append((line, None))
            if line[3:6] in POSITION_SENTENCES:
                owner = len(pairs) - 1
        elif line.startswith("{") and pairs:
            report = json.loads(line)
            if report["class"] == "TPV" and "lat" in report:
                if owner is not None:
                    pairs[owner] = (pairs[owner][0], report)
                    owner = None
                by_time.setdefault(_gpsd_time_ms(report), []).append(
                    (report["lat"], report["lon"]))
    return pairs, by_time


@pytest.mark.parametrize("capture", CAPTURES)
def test_decoder_matches_gpsd_sentence_by_sentence(shared_data, capture):
    """Every GGA/RMC that gpsd answered with a position: same time (ms) and 1e-6 degrees."""
    pairs, _ = _reference(shared_data / "gps_nmea" / "gpsd_testlogs" / f"{capture}.chk")
    decoder = NmeaDecoder()
    compared = 0
    for sentence, tpv in pairs:
        fixes = decoder.feed((sentence + "\r\n").encode())
        if sentence[3:6] not in ("GGA", "RMC") or tpv is None:
            continue
        assert len(fixes) == 1, sentence
        fix = fixes[0]
        assert abs(fix.latitude_deg - tpv["lat"]) < 1e-6, sentence
        assert abs(fix.longitude_deg - tpv["lon"]) < 1e-6, sentence
        assert _our_time_ms(fix.utc_time_s) == _gpsd_time_ms(tpv), sentence
        compared += 1
    # haicom: gpsd printed a position after 67 GGA and 67 RMC; bundg: after all 146 RMC and
    # the 53 GGA it did not hold back for its end-of-cycle report
    assert compared == {"haicom-305N.log": 134, "bundg_zeus_9.log": 199}[capture]
    assert decoder.counters.checksum_errors == 0 and decoder.counters.garbage_bytes == 0


def test_decoder_quality_fields(shared_data):
    decoder = NmeaDecoder()
    path = shared_data / "gps_nmea" / "gpsd_testlogs" / "haicom-305N.log"
    fixes = decoder.feed(path.read_bytes())
    gga = [f for f in fixes if f.sentence == "GGA"]
    first = gga[0]  # $GPGGA,095305.802,...,1,04,21.1,3.0,M,...
    assert (first.status, first.satellites, first.hdop, first.altitude_m) == \
        (FixStatus.FIX, 4, 21.1, 3.0)
    rmc = next(f for f in fixes if f.sentence == "RMC"  # 095305.802: 1.93 kn, 133.96 deg
               and round(f.time_of_day_s, 3) == 9 * 3600 + 53 * 60 + 5.802)
    assert rmc.ground_speed_mps == pytest.approx(1.93 * 1852 / 3600)
    assert rmc.track_deg == pytest.approx(133.96)
    fields = [line.split(",") for line in path.read_text().splitlines()]
    void_rmc = sum(1 for f in fields if f[0] == "$GPRMC" and f[2] == "V")
    no_fix_gga = sum(1 for f in fields if f[0] == "$GPGGA" and (f[6] == "0" or f[7] == "00"))
    # plus the one valid RMC (095304.802) in an epoch whose GGA had no satellites: gpsd
    # reports no position for it either
    assert decoder.counters.no_fix == void_rmc + no_fix_gga + 1
    assert decoder.counters.fixes == len(fixes) == 134  # gpsd's 134 positions


# --------------------------------------------------------------------------- the pty


def _driver(port_name: str, bus: Bus) -> tuple[GpsSerialDriver, list]:
    params = DriversParams(read_timeout_s=0.2, reconnect_interval_s=0.5)
    driver = GpsSerialDriver(params, RobotProfile(), port=port_name)
    driver.bind(bus)
    received = []
    bus.on("gps/fix", received.append)
    return driver, received


def _stream(driver: GpsSerialDriver, master: int, data: bytes, now: float = 0.0,
            chunk: int = 512) -> float:
    """Write ``data`` in chunks, stepping the driver until it has read each one."""
    for start in range(0, len(data), chunk):
        target = driver.port.bytes_read + os.write(master, data[start:start + chunk])
        for _ in range(1000):
            if driver.port.bytes_read >= target:
                break
            driver.step(now)
            now += 0.05
        assert driver.port.bytes_read == target
    return now


@pytest.mark.parametrize("capture", CAPTURES)
def test_driver_through_pty_matches_gpsd(shared_data, pty_port, capture):
    folder = shared_data / "gps_nmea" / "gpsd_testlogs"
    _, by_time = _reference(folder / f"{capture}.chk")
    driver, received = _driver(pty_port.name, Bus())
    _stream(driver, pty_port.master, (folder / capture).read_bytes().replace(b"\n", b"\r\n"))
    driver.close()
    epochs = {"haicom-305N.log": 67, "bundg_zeus_9.log": 148}[capture]
    assert len(received) == epochs  # one fix per receiver epoch, GGA+RMC not doubled
    assert len({f.utc_time_s for f in received}) == epochs
    # the pty path yields exactly the first fix of each epoch of the sentence-level decoder
    offline = NmeaDecoder().feed((folder / capture).read_bytes())
    first = {}
    for fix in offline:
        first.setdefault(fix.time_of_day_s, fix)
    assert [(f.latitude_deg, f.longitude_deg, f.utc_time_s) for f in received] == \
        [(f.latitude_deg, f.longitude_deg, f.utc_time_s) for f in first.values()]
    errors = [min(max(abs(fix.latitude_deg - lat), abs(fix.longitude_deg - lon))
                  for lat, lon in by_time[_our_time_ms(fix.utc_time_s)]) for fix in received]
    matched = sum(e < 1e-6 for e in errors)
    if capture == "haicom-305N.log":
        assert matched == len(received)
    else:
        # the chart plotter's GGA and GLL of one second disagree by up to 3e-5 deg (~3 m);
        # in the 10 epochs where GGA comes first, gpsd reports the GLL's position
        assert matched == len(received) - 10 and max(errors) < 5e-5
    assert all(f.position_variance_m2 > 0 for f in received)
    assert driver.decoder.counters.checksum_errors == 0


def test_driver_counts_and_skips_garbage_and_checksum_errors(shared_data, pty_port):
    path = shared_data / "gps_nmea" / "gpsd_testlogs" / "haicom-305N.log"
    lines = path.read_bytes().splitlines()
    rng = random.Random(7)
    noise = bytes(range(0x80, 0x100)) + b"abcXYZ,*#%"  # no '$', '!' or line ends
    garbage = corrupted = 0
    corrupted_sentences = set()
    out = []
    for line in lines:
        if line.startswith(b"$") and rng.random() < 0.2:
            junk = bytes(rng.choice(noise) for _ in range(rng.randint(1, 40)))
            garbage += len(junk)
            line = junk + line
        elif line.startswith(b"$GPGGA") and rng.random() < 0.3:
            line = line[:-1] + (b"0" if line[-1:] != b"0" else b"1")  # wrong checksum
            corrupted += 1
            corrupted_sentences.add(line.split(b",")[1])
        out.append(line)
    clean_driver, clean = _driver(pty_port.name, Bus())
    _stream(clean_driver, pty_port.master, path.read_bytes())
    clean_driver.close()
    other = Pty()
    try:
        driver, received = _driver(other.name, Bus())
        _stream(driver, other.master, b"\r\n".join(out) + b"\r\n")
        driver.close()
    finally:
        other.close()
    counters = driver.decoder.counters
    assert corrupted > 5 and garbage > 100
    assert counters.garbage_bytes == clean_driver.decoder.counters.garbage_bytes + garbage
    assert counters.checksum_errors == corrupted
    # every epoch still has its RMC: the same positions as the clean stream
    assert [(f.latitude_deg, f.longitude_deg, f.utc_time_s) for f in received] == \
        [(f.latitude_deg, f.longitude_deg, f.utc_time_s) for f in clean]


def test_device_sending_only_garbage(pty_port):
    driver, received = _driver(pty_port.name, Bus())
    noise = random.Random(3).randbytes(20000)
    _stream(driver, pty_port.master, noise)
    counters = driver.decoder.counters
    assert received == [] and counters.fixes == 0
    assert counters.garbage_bytes + counters.checksum_errors + counters.parse_errors + \
        counters.missing_checksum + counters.unsupported > 0
    assert driver.port.connected


def test_reconnects_when_port_goes_away(shared_data, tmp_path):
    """The port is a symlink (as /dev/serial/by-id is); the device vanishes and comes back."""
    path = shared_data / "gps_nmea" / "gpsd_testlogs" / "haicom-305N.log"
    lines = path.read_bytes().splitlines(keepends=True)
    half = len(lines) // 2
    link = tmp_path / "gps0"
    first, second = Pty(), Pty()
    try:
        link.symlink_to(first.name)
        driver, received = _driver(str(link), Bus())
        now = _stream(driver, first.master, b"".join(lines[:half]))
        before = len(received)
        first.close()  # unplugged
        driver.step(now)
        assert not driver.port.connected and driver.port.disconnects == 1
        link.unlink()
        driver.step(now + 0.6)  # the device is not back yet: counted, retried later
        assert driver.port.failed_reopens == 1
        link.symlink_to(second.name)
        driver.step(now + 1.2)
        assert driver.port.connected and driver.port.reconnects == 1
        _stream(driver, second.master, b"".join(lines[half:]), now + 1.3)
        assert before > 20 and len(received) > before + 20
    finally:
        first.close()
        second.close()


def test_missing_port_is_a_user_error(tmp_path):
    with pytest.raises(UserError, match="does not exist"):
        GpsSerialDriver(DriversParams(), RobotProfile(), port=str(tmp_path / "ttyNONE"))


def test_permission_denied_is_a_user_error(monkeypatch):
    def denied(**kwargs):
        raise serial.SerialException(errno.EACCES, "could not open port: [Errno 13] "
                                                   "Permission denied")
    monkeypatch.setattr(serial_port.serial, "Serial", denied)
    with pytest.raises(UserError, match="dialout"):
        GpsSerialDriver(DriversParams(), RobotProfile(), port="/dev/ttyS0")


def test_nmea_log_with_truncated_last_line(shared_data, tmp_path):
    original = shared_data / "gps_nmea" / "leaflet_nmealayer_dashcam" / "test.nmea"
    data = original.read_bytes()
    _, complete = read_nmea(original)
    assert complete.checksum_errors == 0 and complete.fixes == 720  # 360 GGA + 360 RMC
    cut = data.rfind(b"$GPRMC")
    whole, broken = tmp_path / "whole.nmea", tmp_path / "cut.nmea"
    whole.write_bytes(data[:cut])
    broken.write_bytes(data[:cut + 30])  # the last RMC broken off mid-sentence
    whole_fixes, whole_counters = read_nmea(whole)
    fixes, counters = read_nmea(broken)
    assert counters.missing_checksum == whole_counters.missing_checksum + 1
    assert fixes == whole_fixes and len(fixes) > 700
    with pytest.raises(FormatError):
        read_nmea(tmp_path / "missing.nmea")


def test_mutated_sentences_never_escape_the_decoder(shared_data):
    """Real sentences with characters changed, dropped or added and the checksum made to
    fit again: every one is decoded, counted as an error or ignored; none raises."""
    lines = (shared_data / "gps_nmea" / "gpsd_testlogs" / "bundg_zeus_9.log").read_text() \
        .splitlines()
    rng = random.Random(11)
    decoder = NmeaDecoder()
    for _ in range(3000):
        chars = list(rng.choice(lines))
        for _ in range(rng.randint(1, 4)):
            k = rng.randrange(len(chars))
            op = rng.random()
            if op < 0.4:
                chars[k] = rng.choice(",.*$0123456789ABCDEFNSEWAV-")
            elif op < 0.7:
                del chars[k]
            else:
                chars.insert(k, rng.choice(",.0123456789-"))
        text = "".join(chars)
        if text.startswith("$") and "*" in text:
            body = text[1:text.index("*")]
            checksum = 0
            for ch in body:
                checksum ^= ord(ch)
            text = f"${body}*{checksum:02X}"
        for fix in decoder.feed((text + "\r\n").encode()):
            assert abs(fix.latitude_deg) <= 90 and abs(fix.longitude_deg) <= 180
    counters = decoder.counters
    assert counters.parse_errors > 100 and counters.fixes > 50
