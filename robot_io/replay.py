"""Log replay drivers: recorded scans, odometry and GPS on the simulated sensors' topics.

A replay node holds the log's records as (time since the first record, topic, message) and
steps at ``replay_rate_hz``: each step publishes every record that is due, stamped on the
executor's clock (the first step is the log's first record). Under the real-time executor
that is the recorded rate; under the simulated-time executor the log runs as fast as the
stack can take it, with the same timing as recorded. ``done`` turns true after the last
record; ``skipped`` says how many log lines were dropped as malformed (never a crash).

Backends: the URG-04LX logs of BreezySLAM (``scan`` + ``odom_raw`` from the encoders),
CARMEN logs (``scan`` + ``odom_raw`` from ``ODOM`` or the scans' odometry poses; records
whose time goes backwards are counted in ``skipped`` and dropped) and NMEA
text logs (``gps/fix``, one fix per receiver epoch); image folders and videos on
``camera/image`` (:class:`ImageReplay`).
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

import cv2

from optctl.core.errors import UserError
from optctl.core.messages import Image, RawOdometry
from optctl.core.node import Node
from optctl.core.robot import RobotProfile
from robot_io.driver_params import DriversParams
from robot_io.formats import nmea, urg
from robot_io.formats.carmen import CarmenLog, CarmenOdom


class LogReplay(Node):
    """Publishes timed records when they are due; the replay core shared by the backends."""

    def __init__(self, name: str, records: list[tuple[float, str, Any]], rate_hz: float,
                 skipped: int = 0):
        super().__init__(name, rate_hz)
        self.records = sorted(records, key=lambda r: r[0])
        self.skipped = skipped
        self.published = 0
        self._outputs = {topic: self.advertise(topic, object)
                         for topic in {r[1] for r in records}}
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


def urg_records(path: str | Path, scan_topic: str | None = "scan",
                odom_topic: str | None = "odom_raw") -> tuple[list, int]:
    """Records of a URG-04LX log; a topic given as None is left out."""
    log = urg.read_urg(path)
    t0 = log.stamps_s[0]
    records: list[tuple[float, str, Any]] = []
    for i, odom in enumerate(urg.odometry_messages(log)):
        t = float(log.stamps_s[i] - t0)
        if odom_topic is not None:
            records.append((t, odom_topic, odom))
        if scan_topic is not None:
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


def carmen_records(path: str | Path, track_m: float, scan_topic: str | None = "scan",
                   odom_topic: str | None = "odom_raw") -> tuple[list, int]:
    """Records of a CARMEN log; a topic given as None is left out."""
    log = CarmenLog(path)
    scans, odom, scan_poses = [], [], []
    backwards = 0  # e.g. GMapping's corrected-pose ODOM echoes, stamped 0, after each scan
    for record in log:
        if isinstance(record, CarmenOdom):
            if odom and record.stamp <= odom[-1][0]:
                backwards += 1
                continue
            odom.append((record.stamp, record.x, record.y, record.theta))
        else:
            if scans and record.stamp < scans[-1].stamp:
                backwards += 1
                continue
            scans.append(record)
            scan_poses.append((record.stamp, record.odom_x, record.odom_y, record.odom_theta))
    if not scans and not odom:
        raise UserError(f"{path}: no laser or odometry records in this CARMEN log")
    t0 = min(p[0] for p in (odom or scan_poses) + scan_poses)
    poses = [(t - t0, x, y, theta) for t, x, y, theta in (odom or scan_poses)]
    records: list[tuple[float, str, Any]] = [] if odom_topic is None else \
        _pose_odometry(poses, track_m, odom_topic)
    for scan in scans if scan_topic is not None else ():
        t = scan.stamp - t0
        records.append((t, scan_topic, scan.to_message(stamp=t)))
    return records, sum(log.skipped.values()) + backwards


def nmea_records(path: str | Path, uere_m: float, gps_topic: str = "gps/fix") -> tuple[
        list, int]:
    fixes, counters = nmea.read_nmea(path)
    epochs = nmea.EpochFilter()
    records = []
    t_first = None
    day = 0.0
    last_tod = None
    untimed = 0
    for fix in fixes:
        tod = fix.time_of_day_s
        if not math.isfinite(tod):  # a sentence without its time field: cannot be placed
            untimed += 1
            continue
        if not epochs.accept(fix):
            continue
        if last_tod is not None and tod < last_tod - 43200.0:
            day += 86400.0  # past midnight
        last_tod = tod
        t = tod + day
        t_first = t if t_first is None else t_first
        records.append((t - t_first, gps_topic, fix.message(t - t_first, uere_m)))
    skipped = (counters.checksum_errors + counters.parse_errors + counters.missing_checksum
               + counters.overlong_lines + untimed)
    return records, skipped


class UrgReplay(LogReplay):
    """A BreezySLAM URG-04LX log on ``scan`` and ``odom_raw`` (encoders, no gyro)."""

    def __init__(self, params: DriversParams, profile: RobotProfile, *, path=None,
                 scan_topic: str | None = "scan", odom_topic: str | None = "odom_raw"):
        log = _log_path(path, params.replay_log, "URG-04LX")
        records, skipped = urg_records(log, scan_topic, odom_topic)
        super().__init__("urg_replay", records, params.replay_rate_hz, skipped)


class CarmenReplay(LogReplay):
    """A CARMEN log on ``scan`` and ``odom_raw`` (wheel travel on the profile's track)."""

    def __init__(self, params: DriversParams, profile: RobotProfile, *, path=None,
                 scan_topic: str | None = "scan", odom_topic: str | None = "odom_raw"):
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


IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".ppm", ".pgm")


class ImageReplay(Node):
    """A folder of images (name order, at ``camera_fps``) or a video on ``camera/image``.

    Frames are decoded when due, not up front; a file OpenCV cannot decode is counted in
    ``skipped`` and passed over.
    """

    def __init__(self, params: DriversParams, profile: RobotProfile, *, path=None,
                 image_topic: str = "camera/image"):
        super().__init__("camera_replay", params.replay_rate_hz)

        self._cv2 = cv2
        source = _log_path(path, params.camera_log, "camera")
        self.out = self.advertise(image_topic, Image)
        self.skipped = 0
        self.published = 0
        self._video = None
        if source.is_dir():
            self.frames = sorted(f for f in source.iterdir()
                                 if f.suffix.lower() in IMAGE_SUFFIXES)
            if not self.frames:
                raise UserError(f"{source}: no images ({', '.join(IMAGE_SUFFIXES)})")
            self.period_s = 1.0 / params.camera_fps
            self.count = len(self.frames)
        elif source.is_file():
            self._video = cv2.VideoCapture(str(source))
            if not self._video.isOpened():
                raise UserError(f"{source}: not a video OpenCV can open")
            fps = self._video.get(cv2.CAP_PROP_FPS)
            self.period_s = 1.0 / (fps if fps and fps > 0 else params.camera_fps)
            self.count = int(self._video.get(cv2.CAP_PROP_FRAME_COUNT)) or 1 << 62
        else:
            raise UserError(f"camera log {source} does not exist")
        self._start: float | None = None
        self._index = 0

    @property
    def done(self) -> bool:
        return self._index >= self.count

    def _frame(self, index: int):
        if self._video is None:
            return self._cv2.imread(str(self.frames[index]), self._cv2.IMREAD_COLOR)
        ok, frame = self._video.read()
        if not ok:
            self.count = index  # the video ended before its header said
        return frame if ok else None

    def step(self, now: float) -> None:
        if self._start is None:
            self._start = now
        while not self.done and self._index * self.period_s <= now - self._start + 1e-9:
            index = self._index
            frame = self._frame(index)
            self._index += 1
            if frame is None:
                self.skipped += self._video is None
                continue
            self.out.publish(Image(stamp=self._start + index * self.period_s, data=frame))
            self.published += 1

    def close(self) -> None:
        if self._video is not None:
            self._video.release()
