"""The LD06-family serial LIDAR on an emulated byte stream through a pseudo-terminal."""

from __future__ import annotations

import math
import os
import random
import struct

import numpy as np
import pytest
from lds2d.crc import crc8 as lds2d_crc8

from optctl.core.bus import Bus
from optctl.core.errors import UserError
from optctl.core.robot import RobotProfile
from robot_io.driver_params import DriversParams
from robot_io.lidar_serial import LdPacketFramer, LidarSerialDriver

STEP_CENTIDEG = 79  # 0.79 deg between points, 12 points a packet
HALF_ROOM_M = 2.0


def crc8_bitwise(data: bytes) -> int:
    """CRC-8, polynomial 0x4D, MSB first, init 0 (the LDROBOT packet check)."""
    crc = 0
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x4D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc


def true_range_m(cw_deg: float) -> float:
    """The emulated world, seen by a clockwise sensor: a 4 m square room, a box on its
    right (clockwise 85..95 deg) 0.5 m away, nothing behind (175..185), too close at 45."""
    if 85 <= cw_deg <= 95:
        return 0.5
    if 175 <= cw_deg <= 185:
        return 0.0
    if 44 <= cw_deg <= 46:
        return 0.01
    theta = math.radians(cw_deg)
    return HALF_ROOM_M / max(abs(math.cos(theta)), abs(math.sin(theta)))


def packet(index: int) -> bytes:
    first = index * 12
    angles = [((first + i) * STEP_CENTIDEG) % 36000 for i in range(12)]
    body = struct.pack("<BBHH", 0x54, 0x2C, 3600, angles[0])
    for a in angles:
        body += struct.pack("<HB", round(true_range_m(a / 100) * 1000), 200)
    body += struct.pack("<HH", angles[-1], index % 30000)
    return body + bytes([crc8_bitwise(body)])


def stream(packets: int) -> list[bytes]:
    return [packet(i) for i in range(packets)]


def test_crc_matches_lds2d():
    data = packet(3)[:-1]
    assert crc8_bitwise(data) == lds2d_crc8(data)


def _run(driver: LidarSerialDriver, master: int, chunks: list[bytes]) -> list:
    scans = []
    driver.bus.on("scan", scans.append)
    now = 0.0
    for chunk in chunks:
        target = driver.port.bytes_read + os.write(master, chunk)
        while driver.port.bytes_read < target:
            driver.step(now)
            now += 0.01
    return scans


def _driver(pty_name: str) -> LidarSerialDriver:
    params = DriversParams(read_timeout_s=0.2, lidar_beams=360, lidar_range_min_m=0.02,
                           lidar_range_max_m=12.0)
    return LidarSerialDriver(params, RobotProfile(), port=pty_name).bind(Bus())


def test_scans_through_pty_are_counter_clockwise_with_rep117_ranges(pty_port):
    packets = stream(12 * 38 * 3 + 5)  # 36 turns at 455.7 points a turn
    driver = _driver(pty_port.name)
    scans = _run(driver, pty_port.master, [b"".join(packets[i:i + 20])
                                          for i in range(0, len(packets), 20)])
    assert driver.framer.packets == len(packets) and driver.framer.crc_errors == 0
    turns = len(packets) * 12 * STEP_CENTIDEG // 36000
    assert len(scans) == turns
    scan = scans[3]
    angles = np.degrees(scan.angles())
    r = scan.ranges

    def at(deg):
        return r[np.argmin(np.abs(angles - deg))]

    # the box is on the sensor's right: clockwise +90 deg is REP-103 -90 deg
    assert at(-90.0) == pytest.approx(0.5, abs=1e-3)
    assert at(90.0) == pytest.approx(HALF_ROOM_M, abs=1e-3)
    assert at(-2.0) == pytest.approx(HALF_ROOM_M / math.cos(math.radians(2)), abs=1e-3)
    assert np.isposinf(at(179.0)) and np.isposinf(at(-179.0))  # no return behind
    assert np.isneginf(at(-45.0))  # too close (10 mm < range_min)
    def wall_only(a):  # the whole bin sees the room's walls
        return all(true_range_m(-(a + d) % 360) > 1.0 for d in (-0.6, 0.0, 0.6))

    walls = np.array([wall_only(a) for a in angles]) & np.isfinite(r)
    assert walls.sum() > 320
    expected = np.array([true_range_m(-a % 360) for a in angles[walls]])
    assert np.abs(r[walls] - expected).max() < 0.08  # within a 1-degree bin's wall slope
    assert np.isnan(r).sum() <= 1  # 0.79-degree points fill the 1-degree bins


def test_garbage_and_crc_errors_are_counted_and_skipped(pty_port):
    rng = random.Random(5)
    packets = stream(12 * 38 + 40)
    chunks, corrupted, garbage = [], 0, 0
    for i, p in enumerate(packets):
        if i % 25 == 7:
            p = p[:10] + bytes([p[10] ^ 0x5A]) + p[11:]  # a bit error: CRC fails
            corrupted += 1
        if i % 30 == 11:
            junk = bytes(rng.choice(range(0x60, 0x7F)) for _ in range(13))  # no 0x54 0x2C
            chunks.append(junk)
            garbage += len(junk)
        chunks.append(p)
    driver = _driver(pty_port.name)
    scans = _run(driver, pty_port.master, chunks)
    framer = driver.framer
    assert framer.crc_errors >= corrupted
    assert framer.packets == len(packets) - corrupted
    assert framer.garbage_bytes >= garbage + corrupted * 46
    assert len(scans) >= 3


def test_framer_survives_random_bytes():
    framer = LdPacketFramer()
    out = framer.feed(random.Random(1).randbytes(50000))
    assert framer.garbage_bytes > 49000 and len(out) == framer.packets


def test_missing_lidar_port_is_a_user_error(tmp_path):
    with pytest.raises(UserError, match="does not exist"):
        LidarSerialDriver(DriversParams(), RobotProfile(), port=str(tmp_path / "ttyUSB7"))


# --------------------------------------------------------------------------- RPLIDAR

RPLIDAR_DESCRIPTOR_FOR_TEST = bytes([0xA5, 0x5A, 0x05, 0x00, 0x00, 0x40, 0x81])


def rplidar_node(angle_deg: float, dist_mm: float, start: bool, quality: int = 40) -> bytes:
    """One 5-byte measurement node as the RPLIDAR protocol document lays it out."""
    angle_q6 = round(angle_deg * 64)
    b0 = (quality << 2) | (0b01 if start else 0b10)
    b1 = ((angle_q6 & 0x7F) << 1) | 1
    return bytes([b0, b1, angle_q6 >> 7]) + struct.pack("<H", round(dist_mm * 4))


def rplidar_turn(points: int = 400) -> bytes:
    step = 360.0 / points
    return b"".join(rplidar_node(i * step, true_range_m(i * step) * 1000, i == 0)
                    for i in range(points))


def test_rplidar_is_started_and_decoded_through_pty(pty_port):
    params = DriversParams(lidar_model="RPLIDAR-A1", read_timeout_s=0.2, lidar_beams=360)
    driver = LidarSerialDriver(params, RobotProfile(), port=pty_port.name).bind(Bus())
    assert driver.port.baud == 115200
    assert os.read(pty_port.master, 16) == b"\xa5\x25\xa5\x20"  # STOP, then SCAN
    turns = 4
    data = b"\x00\x17junk" + RPLIDAR_DESCRIPTOR_FOR_TEST + rplidar_turn() * turns \
        + rplidar_node(0.0, 2000.0, True)  # the first node of the next turn ends the last
    broken = bytearray(data)
    broken[len(data) // 2] &= 0xFE  # clear a check bit: that node is dropped
    scans = _run(driver, pty_port.master, [bytes(broken[i:i + 700])
                                          for i in range(0, len(broken), 700)])
    framer = driver.framer
    assert framer.started and framer.garbage_bytes >= 6
    assert framer.crc_errors >= 1 and framer.packets >= turns * 400 - 2
    assert len(scans) == turns
    scan = scans[1]
    angles = np.degrees(scan.angles())

    def at(deg):
        return scan.ranges[np.argmin(np.abs(angles - deg))]

    assert at(-90.0) == pytest.approx(0.5, abs=1e-3)  # the box on the right, clockwise 90
    assert at(90.0) == pytest.approx(HALF_ROOM_M, abs=1e-3)
    assert np.isposinf(at(180.0)) and np.isneginf(at(-45.0))
