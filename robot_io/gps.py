"""GPS receiver on a serial port (pyserial), NMEA-0183 decoded by pynmea2 -> ``gps/fix``.

A missing port or one the user may not open is a :class:`UserError` when the driver is
built, so ``optctl run`` stops with one clear line. Once running, the driver never raises
for the device: a port that goes away (USB unplugged, pty closed) is closed and reopened
every ``reconnect_interval_s``; garbage bytes, checksum errors and unparsable sentences are
counted in ``decoder.counters`` and skipped. One fix is published per receiver epoch.
"""

from __future__ import annotations

import contextlib
import errno
from collections.abc import Callable

import serial

from optctl.errors import UserError
from optctl.node import Node
from optctl.params import DriversParams, RobotProfile
from robot_io.formats.nmea import EpochFilter, NmeaDecoder


def open_serial(port: str, baud: int, timeout_s: float, what: str) -> serial.Serial:
    """Open ``port`` or raise a UserError that says what to do about it."""
    try:
        return serial.Serial(port=port, baudrate=baud, timeout=timeout_s)
    except (serial.SerialException, OSError) as problem:
        code = getattr(problem, "errno", None)
        if code == errno.ENOENT:
            raise UserError(f"{what} port {port} does not exist (is the device plugged in? "
                            "see ls /dev/serial/by-id)") from None
        if code == errno.EACCES:
            raise UserError(f"permission denied on {what} port {port} (add the user to "
                            "the 'dialout' group, then log in again)") from None
        raise UserError(f"cannot open {what} port {port}: {problem}") from None


class GpsSerialDriver(Node):
    """Reads NMEA from a serial port and publishes ``GpsFix`` on ``gps/fix``."""

    blocking = True  # real time: a thread waits on the port; simulated time: polled
    MAX_READ_BYTES = 4096

    def __init__(self, params: DriversParams, profile: RobotProfile, *,
                 gps_topic: str = "gps/fix", port: str | None = None,
                 opener: Callable[[str, int, float, str], object] = open_serial,
                 rate_hz: float = 20.0):
        super().__init__("gps_driver", rate_hz)
        self.params = params
        self.profile = profile
        self.port_name = port or params.gps_port
        self._opener = opener
        self.out = self.advertise(gps_topic)
        self.decoder = NmeaDecoder()
        self.epochs = EpochFilter()
        self.bytes_read = 0
        self.disconnects = 0
        self.reconnects = 0
        self.failed_reopens = 0
        self._next_retry_s = 0.0
        self._port = self._open()

    def _open(self):
        return self._opener(self.port_name, self.params.gps_baud, self.params.read_timeout_s,
                            "GPS")

    @property
    def connected(self) -> bool:
        return self._port is not None

    def step(self, now: float) -> None:
        if self._port is None:
            if now < self._next_retry_s:
                return
            try:
                self._port = self._open()
                self.reconnects += 1
            except UserError:
                self.failed_reopens += 1
                self._next_retry_s = now + self.params.reconnect_interval_s
                return
        try:  # wait up to read_timeout_s for a byte, then take what has arrived
            data = self._port.read(max(1, self._port.in_waiting))
            while data and len(data) < self.MAX_READ_BYTES and self._port.in_waiting:
                data += self._port.read(self._port.in_waiting)
        except (serial.SerialException, OSError):
            self._lost(now)
            return
        self.bytes_read += len(data)
        for fix in self.decoder.feed(data):
            if self.epochs.accept(fix):
                self.out.publish(fix.message(now, self.params.gps_uere_m))

    def _lost(self, now: float) -> None:
        self.disconnects += 1
        self.close()
        self._next_retry_s = now + self.params.reconnect_interval_s

    def close(self) -> None:
        if self._port is not None:
            with contextlib.suppress(serial.SerialException, OSError):  # already gone
                self._port.close()
            self._port = None
