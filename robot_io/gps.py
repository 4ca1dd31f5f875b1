"""GPS receiver on a serial port (pyserial), NMEA-0183 decoded by pynmea2 -> ``gps/fix``.

A missing port or one the user may not open is a :class:`UserError` when the driver is
built, so ``optctl run`` stops with one clear line. Once running, the driver never raises
for the device: a port that goes away is reopened every ``reconnect_interval_s``
(:class:`~robot_io.serial_port.ReconnectingPort`); garbage bytes, checksum errors and
unparsable sentences are counted in ``decoder.counters`` and skipped. One fix is published
per receiver epoch (GGA and RMC of one second are one measurement).
"""

from __future__ import annotations

from optctl.core.messages import GpsFix
from optctl.core.node import Node
from optctl.core.robot import RobotProfile
from robot_io.driver_params import DriversParams
from robot_io.formats.nmea import EpochFilter, NmeaDecoder
from robot_io.serial_port import ReconnectingPort, open_serial


class GpsSerialDriver(Node):
    """Reads NMEA from a serial port and publishes ``GpsFix`` on ``gps/fix``."""

    blocking = True  # real time: a thread waits on the port; simulated time: polled

    def __init__(self, params: DriversParams, profile: RobotProfile, *,
                 gps_topic: str = "gps/fix", port: str | None = None, opener=open_serial,
                 rate_hz: float = 20.0):
        super().__init__("gps_driver", rate_hz)
        self.params = params
        self.out = self.advertise(gps_topic, GpsFix)
        self.decoder = NmeaDecoder()
        self.epochs = EpochFilter()
        self.port = ReconnectingPort(port or params.gps_port, params.gps_baud,
                                     params.read_timeout_s, "GPS",
                                     params.reconnect_interval_s, opener)

    def step(self, now: float) -> None:
        for fix in self.decoder.feed(self.port.read(now)):
            if self.epochs.accept(fix):
                self.out.publish(fix.message(now, self.params.gps_uere_m))

    def close(self) -> None:
        self.port.close()
