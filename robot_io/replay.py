"""Log replay drivers: recorded scans, odometry and GPS on the simulated sensors' topics.

A replay node holds the log's records as (time since the first record, topic, message) and
steps at ``replay_rate_hz``: each step publishes every record that is due, stamped on the
executor's clock (the first step is the log's first record). Under the real-time executor
that is the recorded rate; under the simulated-time executor the log runs as fast as the
stack can take it, with the same timing as recorded. ``done`` turns true after the last
record; ``skipped`` says how many log lines were dropped as malformed (never a crash).

Backends: the URG-04LX logs of BreezySLAM (``scan`` + ``odom_raw`` from the encoders),
CARMEN logs (``scan`` + ``odom_raw`` from ``ODOM`` or the scans' odometry poses) and NMEA
text logs (``gps/fix``, one fix per receiver epoch).
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

from optctl.errors import UserError
from optctl.messages import RawOdometry
from optctl.node import Node
from optctl.params import DriversParams, RobotProfile
from robot_io.formats import nmea, urg


class LogReplay(Node):
    """Publishes timed records when they are due; the replay core shared by the backends."""

    def __init__(self, name: str, records: list[tuple[float, str, Any]], rate_hz: float,
                 skipped: int = 0):
        super().__init__(name, rate_hz)
        self.records = sorted(records, key=lambda r: r[0])
        self.skipped = skipped
        self.published = 0
        self._outputs = {topic: self.advertise(topic) for topic in {r[1] for r in records}}
        self._start: float | None = None

    @property
    def done(self) -> bool:
        return self.published >= len(self.records)

    @property
    def duration_s(self) -> float:
        return self.records[-1][0] if self.records else 0.0

    def step(self, now: float) -> None:
        if self._start is None:
            self._start = now
        elapsed = now - self._start + 1e-9
        records = self.records
        while self.published < len(records) and records[self.published][0] <= elapsed:
            t, topic, message = records[self.published]
            stamp = self._start + t
            if message.stamp != stamp:
                message = dataclasses.replace(message, stamp=stamp)
            self._outputs[topic].publish(message)
            self.published += 1


def _log_path(path: str | Path | None, default: str, what: str) -> Path:
    chosen = path if path is not None else default
    if not chosen:
        raise UserError(f"the {what} replay backend needs a log: set drivers.replay_log "
                        "(or drivers.gps_log for GPS)")
    return Path(chosen)


def urg_records(path: str | Path, scan_topic: str = "scan",
                odom_topic: str = "odom_raw") -> tuple[list, int]:
    log = urg.read_urg(path)
    t0 = log.stamps_s[0]
    records: list[tuple[float, str, Any]] = []
    for i, odom in enumerate(urg.odometry_messages(log)):
        t = float(log.stamps_s[i] - t0)
        records.append((t, odom_topic, odom))
        records.append((t, scan_topic, urg.scan_message(log.ranges_mm[i], t)))
    return records, len(log.skipped_lines)


def _pose_odometry(poses: list[tuple[float, float, float, float]], track_m: float,
                   topic: str) -> list[tuple[float, str, RawOdometry]]:
    """Wheel travel that reproduces logged odometry poses (t, x, y, theta) on this track."""
    records = []
    left = right = 0.0
    previous = None
    for t, x, y, theta in poses:
        v_left = v_right = 0.0
        if previous is not None:
            pt, px, py, ptheta = previous
            d_theta = math.remainder(theta - ptheta, 2 * math.pi)
            mid = ptheta + 0.5 * d_theta
            d_s = (x - px) * math.cos(mid) + (y - py) * math.sin(mid)
            d_left, d_right = d_s - d_theta * track_m / 2, d_s + d_theta * track_m / 2
            left, right = left + d_left, right + d_right
            if t > pt:
                v_left, v_right = d_left / (t - pt), d_right / (t - pt)
        records.append((t, topic, RawOdometry(stamp=t, left_distance_m=left,
                                              right_distance_m=right, left_speed_mps=v_left,
                                              right_speed_mps=v_right, gyro_z=math.nan)))
        previous = (t, x, y, theta)
    return records


def carmen_records(path: str | Path, track_m: float, scan_topic: str = "scan",
                   odom_topic: str = "odom_raw") -> tuple[list, int]:
    from robot_io.formats.carmen import CarmenLog, CarmenOdom

    log = CarmenLog(path)
    scans, odom, scan_poses = [], [], []
    for record in log:
        if isinstance(record, CarmenOdom):
            odom.append((record.stamp, record.x, record.y, record.theta))
        else:
            scans.append(record)
            scan_poses.append((record.stamp, record.odom_x, record.odom_y, record.odom_theta))
    if not scans and not odom:
        raise UserError(f"{path}: no laser or odometry records in this CARMEN log")
    t0 = min(p[0] for p in (odom or scan_poses) + scan_poses)
    poses = [(t - t0, x, y, theta) for t, x, y, theta in (odom or scan_poses)]
    records: list[tuple[float, str, Any]] = _pose_odometry(poses, track_m, odom_topic)
    for scan in scans:
        t = scan.stamp - t0
        records.append((t, scan_topic, scan.to_message(stamp=t)))
    return records, sum(log.skipped.values())


def nmea_records(path: str | Path, uere_m: float, gps_topic: str = "gps/fix") -> tuple[
        list, int]:
    fixes, counters = nmea.read_nmea(path)
    epochs = nmea.EpochFilter()
    records = []
    t_first = None
    day = 0.0
    last_tod = None
    for fix in fixes:
        if not epochs.accept(fix):
            continue
        tod = fix.time_of_day_s
        if last_tod is not None and tod < last_tod - 43200.0:
            day += 86400.0  # past midnight
        last_tod = tod
        t = tod + day
        t_first = t if t_first is None else t_first
        records.append((t - t_first, gps_topic, fix.message(t - t_first, uere_m)))
    skipped = (counters.checksum_errors + counters.parse_errors + counters.missing_checksum
               + counters.overlong_lines)
    return records, skipped


class UrgReplay(LogReplay):
    """A BreezySLAM URG-04LX log on ``scan`` and ``odom_raw`` (encoders, no gyro)."""

    def __init__(self, params: DriversParams, profile: RobotProfile, *, path=None,
                 scan_topic: str = "scan", odom_topic: str = "odom_raw"):
        log = _log_path(path, params.replay_log, "URG-04LX")
        records, skipped = urg_records(log, scan_topic, odom_topic)
        super().__init__("urg_replay", records, params.replay_rate_hz, skipped)


class CarmenReplay(LogReplay):
    """A CARMEN log on ``scan`` and ``odom_raw`` (wheel travel on the profile's track)."""

    def __init__(self, params: DriversParams, profile: RobotProfile, *, path=None,
                 scan_topic: str = "scan", odom_topic: str = "odom_raw"):
        log = _log_path(path, params.replay_log, "CARMEN")
        records, skipped = carmen_records(log, profile.track_width_m, scan_topic, odom_topic)
        super().__init__("carmen_replay", records, params.replay_rate_hz, skipped)


class NmeaReplay(LogReplay):
    """An NMEA-0183 text log on ``gps/fix``, timed by the receiver's clock."""

    def __init__(self, params: DriversParams, profile: RobotProfile, *, path=None,
                 gps_topic: str = "gps/fix"):
        log = _log_path(path, params.gps_log, "GPS")
        records, skipped = nmea_records(log, params.gps_uere_m, gps_topic)
        super().__init__("nmea_replay", records, params.replay_rate_hz, skipped)

