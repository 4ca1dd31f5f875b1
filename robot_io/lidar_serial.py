"""Low-cost serial LIDARs -> ``scan``: LDROBOT LD06 / LD19 / LD14P / STL19P, RPLIDAR A1 / C1.

Packet formats and checks come from ``lds2d`` (Apache-2.0, a maintained Python port of the
kaiaai/LDS driver collection; pyserial only). Of the PyPI options, ``rplidar`` and
``rplidar-roboticia`` were last released in 2017, ``adafruit-circuitpython-rplidar`` pulls in
Adafruit-Blinka, and ``lds2d``'s own iterators spin forever on a read timeout and drop CRC
failures silently, so this driver does the framing itself (count, skip, never block past the
read timeout) and uses lds2d's packet functions for the bytes:

- LD series (``ldrobot_ld14p.parse_packet``, ``crc.crc8``): a free-running stream of
  47-byte packets, ``0x54 0x2C``, speed, start angle, 12 x (distance mm, intensity), end
  angle, timestamp, CRC-8;
- RPLIDAR (``rplidar.node_ok``, ``parse_node``, ``build_scan_command``): on every
  (re)connect the driver sends STOP and SCAN and turns the A1's motor on (DTR low on its
  USB adapter); the device answers with a 7-byte descriptor, then streams 5-byte nodes.

Both turn clockwise (angles grow clockwise, 0 deg ahead); the scan is published
counter-clockwise (REP-103) from -pi in ``lidar_beams`` bins, the nearest return per bin.
REP-117 ranges: a return closer than ``range_min`` is -inf, distance 0 (no return) or beyond
``range_max`` is +inf, a bin no measurement fell in is NaN. A revolution ends when the angle
wraps; it is stamped with the executor's time when its last packet arrived.
"""

from __future__ import annotations

import contextlib
import math

import numpy as np
import serial
from lds2d.crc import crc8
from lds2d.drivers import rplidar
from lds2d.drivers.ldrobot_ld14p import parse_packet

from optctl.core.messages import LaserScan
from optctl.core.node import Node
from optctl.core.robot import RobotProfile
from robot_io.driver_params import DriversParams
from robot_io.serial_port import ReconnectingPort, open_serial

HEADER = b"\x54\x2c"
PACKET_BYTES = 47
#: model -> (protocol family, its baud rate)
MODELS = {"LDROBOT-LD06": ("ld", 230400), "LDROBOT-LD19": ("ld", 230400),
          "LDROBOT-LD14P": ("ld", 230400), "LDROBOT-STL19P": ("ld", 230400),
          "RPLIDAR-A1": ("rplidar", 115200), "RPLIDAR-C1": ("rplidar", 460800)}
#: the answer to SCAN: sync A5 5A, 5-byte nodes, multiple responses (0x40), type 0x81
RPLIDAR_DESCRIPTOR = b"\xa5\x5a\x05\x00\x00\x40\x81"
RPLIDAR_STOP = b"\xa5\x25"


class LdPacketFramer:
    """Bytes -> parsed packets; resynchronises on the header, counts what it drops."""

    def __init__(self):
        self._buffer = bytearray()
        self.packets = 0
        self.crc_errors = 0
        self.garbage_bytes = 0

    def feed(self, data: bytes) -> list[tuple[float, list]]:
        buffer = self._buffer
        buffer += data
        out = []
        while True:
            start = buffer.find(HEADER)
            if start < 0:
                keep = 1 if buffer[-1:] == HEADER[:1] else 0
                self.garbage_bytes += len(buffer) - keep
                del buffer[:len(buffer) - keep]
                return out
            if start:
                self.garbage_bytes += start
                del buffer[:start]
            if len(buffer) < PACKET_BYTES:
                return out
            packet = bytes(buffer[:PACKET_BYTES])
            if crc8(packet[:-1]) != packet[-1]:
                self.crc_errors += 1
                self.garbage_bytes += 1
                del buffer[:1]  # a false header or a damaged packet: look further on
                continue
            del buffer[:PACKET_BYTES]
            self.packets += 1
            out.append(parse_packet(packet))


class RplidarFramer:
    """Bytes after a SCAN request -> nodes; a node failing its check bits is resynchronised
    over byte by byte and counted."""

    def __init__(self):
        self._buffer = bytearray()
        self.started = False
        self.packets = 0  # nodes
        self.crc_errors = 0  # nodes whose check bits fail
        self.garbage_bytes = 0

    def restart(self) -> None:
        """A new SCAN request was sent: wait for its descriptor again."""
        self._buffer.clear()
        self.started = False

    def feed(self, data: bytes) -> list[tuple[float, list]]:
        buffer = self._buffer
        buffer += data
        if not self.started:
            start = buffer.find(RPLIDAR_DESCRIPTOR)
            if start < 0:
                keep = min(len(buffer), len(RPLIDAR_DESCRIPTOR) - 1)
                self.garbage_bytes += len(buffer) - keep
                del buffer[:len(buffer) - keep]
                return []
            self.garbage_bytes += start
            del buffer[:start + len(RPLIDAR_DESCRIPTOR)]
            self.started = True
        points = []
        while len(buffer) >= 5:
            node = bytes(buffer[:5])
            if not rplidar.node_ok(node):
                self.crc_errors += 1
                self.garbage_bytes += 1
                del buffer[:1]
                continue
            points.append(rplidar.parse_node(node)[0])
            del buffer[:5]
            self.packets += 1
        return [(0.0, points)] if points else []


class ScanAssembler:
    """Points of one revolution -> a counter-clockwise ``LaserScan`` of fixed bins."""

    def __init__(self, beams: int, range_min_m: float, range_max_m: float):
        self.beams = beams
        self.range_min_m = range_min_m
        self.range_max_m = range_max_m
        self.increment = 2 * math.pi / beams
        self._angles: list[float] = []
        self._distances: list[int] = []
        self._previous_deg: float | None = None

    def add(self, points, now: float) -> LaserScan | None:
        """Add one packet's points; the finished scan when this packet starts a new turn."""
        scan = None
        for point in points:
            if self._previous_deg is not None and point.angle_deg + 180.0 < self._previous_deg:
                scan = self._finish(now)
            self._previous_deg = point.angle_deg
            self._angles.append(point.angle_deg)
            self._distances.append(point.dist_mm)
        return scan

    def _finish(self, now: float) -> LaserScan:
        ccw = -np.radians(np.asarray(self._angles))  # clockwise sensor -> REP-103
        bins = np.round((np.remainder(ccw + math.pi, 2 * math.pi)) / self.increment)
        bins = bins.astype(np.int64) % self.beams
        metres = np.asarray(self._distances, dtype=np.float64) * 1e-3
        ranges = np.full(self.beams, np.nan)
        no_return = (metres == 0) | (metres > self.range_max_m)
        too_close = ~no_return & (metres < self.range_min_m)
        valid = ~no_return & ~too_close
        ranges[bins[no_return]] = np.inf
        ranges[bins[too_close]] = -np.inf
        nearest = np.full(self.beams, np.inf)
        np.minimum.at(nearest, bins[valid], metres[valid])
        hit = np.isfinite(nearest)
        ranges[hit] = nearest[hit]  # a real return wins over "none" in the same bin
        self._angles, self._distances = [], []
        return LaserScan(stamp=now, angle_min=-math.pi, angle_increment=self.increment,
                         ranges=ranges, range_min=self.range_min_m,
                         range_max=self.range_max_m, frame_id="laser")


class LidarSerialDriver(Node):
    """A serial LIDAR (``drivers.lidar_model``) published on ``scan``."""

    blocking = True

    def __init__(self, params: DriversParams, profile: RobotProfile, *,
                 scan_topic: str = "scan", port: str | None = None, opener=open_serial,
                 rate_hz: float = 50.0):
        super().__init__("lidar_driver", rate_hz)
        self.params = params
        self.out = self.advertise(scan_topic, LaserScan)
        family, baud = MODELS[params.lidar_model]
        on_open = None
        if family == "ld":
            self.framer = LdPacketFramer()
        else:
            self.framer = RplidarFramer()
            on_open = self._start_rplidar
        self.assembler = ScanAssembler(params.lidar_beams, params.lidar_range_min_m,
                                       params.lidar_range_max_m)
        self.port = ReconnectingPort(port or params.lidar_port, params.lidar_baud or baud,
                                     params.read_timeout_s, "LIDAR",
                                     params.reconnect_interval_s, opener, on_open)

    def _start_rplidar(self, port) -> None:
        with contextlib.suppress(OSError, ValueError, serial.SerialException):  # pty, C1
            port.dtr = False  # the A1 adapter's motor enable is active low
        port.write(RPLIDAR_STOP)
        port.write(rplidar.build_scan_command())
        self.framer.restart()

    def step(self, now: float) -> None:
        for _rate_hz, points in self.framer.feed(self.port.read(now)):
            scan = self.assembler.add(points, now)
            if scan is not None:
                self.out.publish(scan)

    def close(self) -> None:
        self.port.close()
