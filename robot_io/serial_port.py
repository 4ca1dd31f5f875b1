"""A serial port that a driver can lose and get back: clear open errors, counted reconnects.

Opening a port that does not exist or that the user may not open raises a
:class:`UserError` saying what to do, so a run fails with one clear line at start-up. Once a
driver runs, :meth:`ReconnectingPort.read` never raises for the device: when the port goes
away (USB unplugged, pty closed) it is closed and reopened every ``reconnect_interval_s``
of the caller's clock, and each event is counted.
"""

from __future__ import annotations

import contextlib
import errno
import time
from collections.abc import Callable

import serial

from optctl.core.errors import UserError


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


class ReconnectingPort:
    """Reads whatever has arrived (waiting up to ``timeout_s`` for the first byte)."""

    MAX_READ_BYTES = 4096

    def __init__(self, name: str, baud: int, timeout_s: float, what: str,
                 reconnect_interval_s: float,
                 opener: Callable[[str, int, float, str], serial.Serial] = open_serial,
                 on_open: Callable[[serial.Serial], None] | None = None):
        self.name, self.baud, self.timeout_s, self.what = name, baud, timeout_s, what
        self._on_open = on_open
        self.reconnect_interval_s = reconnect_interval_s
        self._opener = opener
        self.bytes_read = 0
        self.disconnects = 0
        self.reconnects = 0
        self.failed_reopens = 0
        self._next_retry_s = 0.0
        self._port = self._open()

    def _open(self) -> serial.Serial:
        """Open, then let the driver start the device (``on_open``: send a start command)."""
        port = self._opener(self.name, self.baud, self.timeout_s, self.what)
        if self._on_open is not None:
            try:
                self._on_open(port)
            except (serial.SerialException, OSError) as problem:
                with contextlib.suppress(serial.SerialException, OSError):
                    port.close()
                raise UserError(f"{self.what} on {self.name} does not start: "
                                f"{problem}") from None
        return port

    @property
    def connected(self) -> bool:
        return self._port is not None

    def read(self, now: float) -> bytes:
        if self._port is None:
            if now < self._next_retry_s:
                time.sleep(self.timeout_s)  # as a read would: a driver thread must not spin
                return b""
            try:
                self._port = self._open()
                self.reconnects += 1
            except UserError:
                self.failed_reopens += 1
                self._next_retry_s = now + self.reconnect_interval_s
                return b""
        try:
            data = self._port.read(max(1, self._port.in_waiting))
            while data and len(data) < self.MAX_READ_BYTES and self._port.in_waiting:
                data += self._port.read(self._port.in_waiting)
        except (serial.SerialException, OSError):
            self.disconnects += 1
            self.close()
            self._next_retry_s = now + self.reconnect_interval_s
            return b""
        self.bytes_read += len(data)
        return data

    def close(self) -> None:
        if self._port is not None:
            with contextlib.suppress(serial.SerialException, OSError):  # already gone
                self._port.close()
            self._port = None
