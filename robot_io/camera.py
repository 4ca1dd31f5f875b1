"""The camera driver node: ``camera/image`` from a device, a video file or a folder of images.

``source`` picks the kind: a number is a device index (``cv2.VideoCapture(index)``), a
folder is read image by image in name order, anything else is a video file. Each step (at
``rate_hz``) publishes one frame stamped with the executor's clock, resized to the camera
section's ``width`` x ``height`` if the device delivers another size (the calibration is
for that size). Several cameras are several nodes, each with its own ``topic``.

Failures are counted, reported on the latched ``<topic>/status`` and never raised:
a device that cannot be opened or stops delivering is released and reopened after a
back-off that doubles from ``reconnect_initial_s`` up to ``reconnect_max_s`` (reset by the
next good frame); an image file that cannot be read is skipped and counted; a video or a
folder that ends stops the stream (or restarts it with ``loop``).
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np

from optctl.core.camera_model import CameraParams
from optctl.core.messages import Image, Status
from optctl.core.node import Node
from optctl.core.robot import RobotProfile

log = logging.getLogger("optctl.camera")

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm", ".ppm")


def _open_capture(source):
    return cv2.VideoCapture(source)


class CameraDriver(Node):
    """Seed node "camera driver"; ``open_capture(source)`` lets tests stand in a device.

    ``profile`` is taken for the same constructor as :class:`robot_io.sim.camera.SimCamera`;
    a real camera needs nothing from it (its mount is the vision mapper's business).
    """

    def __init__(self, params: CameraParams, profile: RobotProfile | None = None, *,
                 topic: str = "camera/image", name: str = "camera",
                 open_capture: Callable | None = None):
        super().__init__(name, rate_hz=params.rate_hz)
        self.params = params
        self.frame_id = name
        self.out = self.advertise(topic, Image)
        self.status_out = self.advertise(topic + "/status", Status, latched=True)
        self._open = open_capture or _open_capture
        self.counters = {"frames": 0, "disconnects": 0, "reconnects": 0, "open_failures": 0,
                         "unreadable": 0}
        self.state = "starting"
        self.backoff_s = params.reconnect_initial_s
        self.retry_at = 0.0
        self.capture = None
        self.files: list[Path] = []
        self.next_file = 0
        source = params.source.strip()
        path = Path(source)
        if source.isdigit():
            self.kind, self.source = "device", int(source)
        elif path.is_dir():
            self.kind, self.source = "folder", path
            self.files = sorted(p for p in path.iterdir()
                                if p.suffix.lower() in IMAGE_SUFFIXES)
        else:
            self.kind, self.source = "video", source

    # -- status ---------------------------------------------------------------------------
    def _report(self, now: float, state: str, detail: str = "") -> None:
        if state == self.state and state == "streaming":
            return
        self.state = state
        self.status_out.publish(Status(now, self.name, state, detail,
                                       tuple(sorted(self.counters.items()))))

    # -- frames ---------------------------------------------------------------------------
    def _shape(self, frame: np.ndarray) -> np.ndarray:
        if frame.ndim == 2:
            frame = cv2.cvtColor(frame, cv2.COLOR_GRAY2BGR)
        elif frame.shape[2] == 4:
            frame = cv2.cvtColor(frame, cv2.COLOR_BGRA2BGR)
        size = (self.params.width, self.params.height)
        if (frame.shape[1], frame.shape[0]) != size:
            frame = cv2.resize(frame, size, interpolation=cv2.INTER_AREA)
        return frame

    def _publish(self, now: float, frame: np.ndarray) -> None:
        self.out.publish(Image(stamp=now, data=self._shape(frame), frame_id=self.frame_id))
        self.counters["frames"] += 1
        self._report(now, "streaming")

    def _from_folder(self, now: float) -> None:
        for _ in range(len(self.files)):
            if self.next_file >= len(self.files):
                if not self.params.loop:
                    break
                self.next_file = 0
            path = self.files[self.next_file]
            self.next_file += 1
            frame = cv2.imread(str(path), cv2.IMREAD_COLOR)
            if frame is None:
                self.counters["unreadable"] += 1
                log.warning("camera %s: cannot read image %s, skipped", self.name, path)
                continue
            self._publish(now, frame)
            return
        if self.state != "ended":
            self._report(now, "ended", f"{len(self.files)} images in {self.source}")

    def _connect(self, now: float) -> bool:
        if now < self.retry_at:
            return False
        capture = self._open(self.source)
        if capture is not None and capture.isOpened():
            if self.counters["disconnects"] or self.counters["open_failures"]:
                self.counters["reconnects"] += 1
            self.capture = capture
            return True
        if capture is not None:
            capture.release()
        self.counters["open_failures"] += 1
        self._wait(now, f"cannot open {self.kind} {self.source!r}")
        return False

    def _wait(self, now: float, why: str) -> None:
        self.retry_at = now + self.backoff_s
        log.warning("camera %s: %s; retry in %.2g s", self.name, why, self.backoff_s)
        self._report(now, "reconnecting", f"{why}; retry in {self.backoff_s:.3g} s")
        self.backoff_s = min(2 * self.backoff_s, self.params.reconnect_max_s)

    def step(self, now: float) -> None:
        if self.kind == "folder":
            self._from_folder(now)
            return
        if self.state == "ended":
            return
        if self.capture is None and not self._connect(now):
            return
        ok, frame = self.capture.read()
        if ok and frame is not None:
            self.backoff_s = self.params.reconnect_initial_s
            self._publish(now, frame)
            return
        if self.kind == "video":
            if self.params.loop and self.counters["frames"]:
                self.capture.release()
                self.capture = None
                return  # reopened from the start on the next step
            self._report(now, "ended", f"end of {self.source}")
            self.close()
            return
        self.counters["disconnects"] += 1
        self.close()
        self._wait(now, f"device {self.source} stopped delivering frames")

    def close(self) -> None:
        if self.capture is not None:
            self.capture.release()
            self.capture = None
