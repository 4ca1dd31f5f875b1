"""The camera driver (folder, video, device with reconnects) and the simulated camera."""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest

from optctl.core.bus import Bus
from optctl.core.camera_model import CameraParams
from optctl.core.messages import Image, Status
from optctl.core.robot import RobotProfile
from robot_io.camera import CameraDriver
from robot_io.sim.camera import SimCamera
from robot_io.sim.robot import DiffDriveModel
from robot_io.sim.world import default_world


def _frames(bus: Bus, topic: str) -> list:
    got: list = []
    bus.on(topic, got.append)
    return got


class FakeDevice:
    """A camera that delivers ``good`` frames, then fails; opening fails ``refusals`` times."""

    def __init__(self, script):
        self.script = script  # list of "opens" outcomes: int frames to deliver, or None

    def open(self, source):
        outcome = self.script.pop(0) if self.script else None
        return _Capture(outcome)


class _Capture:
    def __init__(self, frames):
        self.frames = frames

    def isOpened(self):  # noqa: N802 - OpenCV's name
        return self.frames is not None

    def read(self):
        if self.frames:
            self.frames -= 1
            return True, np.full((240, 320, 3), 80, np.uint8)
        return False, None

    def release(self):
        self.frames = None


def test_folder_source_publishes_at_rate_and_counts_unreadable(tmp_path):
    for k in range(3):
        cv2.imwrite(str(tmp_path / f"f{k}.png"), np.full((48, 64, 3), 40 * k, np.uint8))
    (tmp_path / "f1b.png").write_bytes(b"garbage")
    params = CameraParams(source=str(tmp_path), width=64, height=48, rate_hz=10.0)
    bus = Bus()
    driver = CameraDriver(params, RobotProfile(), topic="front/image").bind(bus)
    frames = _frames(bus, "front/image")
    status = _frames(bus, "front/image/status")
    for k in range(5):
        driver.step(0.1 * k)
    assert [f.stamp for f in frames] == [0.0, 0.1, 0.2]
    assert [int(f.data[0, 0, 0]) for f in frames] == [0, 40, 80]
    assert all(isinstance(f, Image) and f.data.shape == (48, 64, 3) for f in frames)
    assert driver.counters["unreadable"] == 1 and driver.state == "ended"
    assert status[-1].state == "ended" and ("unreadable", 1) in status[-1].counters


def test_two_cameras_have_their_own_topics(tmp_path):
    cv2.imwrite(str(tmp_path / "a.png"), np.zeros((48, 64, 3), np.uint8))
    params = CameraParams(source=str(tmp_path), width=32, height=24, loop=True)
    bus = Bus()
    left = CameraDriver(params, topic="camera/left/image", name="left").bind(bus)
    right = CameraDriver(params, topic="camera/right/image", name="right").bind(bus)
    got_left, got_right = _frames(bus, "camera/left/image"), _frames(bus, "camera/right/image")
    for k in range(3):
        left.step(k / 15)
        right.step(k / 15)
    assert len(got_left) == len(got_right) == 3  # the folder loops
    assert got_left[0].frame_id == "left" and got_right[0].frame_id == "right"
    assert got_left[0].data.shape == (24, 32, 3)  # resized to the calibrated size


def test_device_that_disappears_is_reopened_with_back_off():
    # opens: 3 frames, then two refusals, then 2 frames, then it is gone for good
    device = FakeDevice([3, None, None, 2])
    params = CameraParams(source="0", width=320, height=240, rate_hz=10.0,
                          reconnect_initial_s=0.5, reconnect_max_s=2.0)
    bus = Bus()
    driver = CameraDriver(params, topic="camera/image", open_capture=device.open).bind(bus)
    frames = _frames(bus, "camera/image")
    status: list[Status] = _frames(bus, "camera/image/status")
    retries = []
    for k in range(100):  # 10 s at 10 Hz
        now = 0.1 * k
        driver.step(now)
        if driver.state == "reconnecting" and (not retries or retries[-1][0] != driver.retry_at):
            retries.append((driver.retry_at, now))
    assert len(frames) == 5
    c = driver.counters
    assert c["disconnects"] == 2 and c["reconnects"] == 1 and c["open_failures"] >= 3
    gaps = [round(at - now, 3) for at, now in retries]
    # 0.5 s after the drop, then doubling (1, 2) up to the 2 s cap; reset after a good frame
    assert gaps[:3] == [0.5, 1.0, 2.0] and gaps[3] == 0.5 and max(gaps) == 2.0
    assert any(s.state == "reconnecting" and "retry in" in s.detail for s in status)
    assert driver.state == "reconnecting"  # still trying, never raised


def test_video_file_plays_to_its_end(tmp_path):
    path = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10, (64, 48))
    if not writer.isOpened():
        pytest.skip("this OpenCV build cannot write MJPG video")
    for k in range(4):
        writer.write(np.full((48, 64, 3), 60 * k, np.uint8))
    writer.release()
    bus = Bus()
    driver = CameraDriver(CameraParams(source=str(path), width=64, height=48)).bind(bus)
    frames = _frames(bus, "camera/image")
    for k in range(6):
        driver.step(k / 15)
    assert len(frames) == 4 and driver.state == "ended"
    assert abs(int(frames[2].data.mean()) - 120) < 8


def test_sim_camera_renders_the_true_pose():
    world = default_world()
    profile = RobotProfile()
    model = DiffDriveModel(profile)
    model.reset(world.start.x, world.start.y, world.start.psi)
    params = dataclasses.replace(CameraParams(), rate_hz=10.0)
    bus = Bus()
    cam = SimCamera(params, profile, world, model).bind(bus)
    frames = _frames(bus, "camera/image")
    cam.step(0.0)
    model.reset(world.start.x, world.start.y, world.start.psi + 1.0)
    cam.step(0.1)
    assert len(frames) == 2 and frames[0].data.shape == (480, 640, 3)
    assert cam.rate_hz == 10.0 and frames[1].stamp == 0.1
    # turning the robot changes what the camera sees
    assert np.abs(frames[0].data.astype(int) - frames[1].data.astype(int)).mean() > 5
