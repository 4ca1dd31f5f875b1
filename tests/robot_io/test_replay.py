"""Log replay drivers: the recorded timing, the records' content, bad logs."""

from __future__ import annotations

import math

import numpy as np
import pytest

from optctl.core.errors import FormatError, UserError
from optctl.core.executors import RealTimeExecutor, SimExecutor
from optctl.core.robot import RobotProfile
from robot_io.driver_params import DriversParams
from robot_io.formats import urg
from robot_io.formats.carmen import CarmenLog
from robot_io.replay import CarmenReplay, NmeaReplay, UrgReplay

PARAMS = DriversParams(replay_rate_hz=100.0)
PROFILE = RobotProfile()


def _record(executor, topic):
    got = []
    executor.bus.on(topic, lambda m: got.append((executor.now, m)))
    return got


def test_urg_replay_in_simulated_time_keeps_recorded_timing(shared_data):
    path = shared_data / "urg04lx" / "exp1.dat"
    node = UrgReplay(PARAMS, PROFILE, path=path)
    executor = SimExecutor([node])
    scans, odom = _record(executor, "scan"), _record(executor, "odom_raw")
    executor.run_until(node.duration_s + 0.1)
    assert node.done and len(scans) == len(odom) == 756
    stamps = np.array([m.stamp for _, m in scans])
    log_times = [int(line.split()[0]) * 1e-6 for line in path.read_text().splitlines()]
    np.testing.assert_allclose(stamps, np.array(log_times) - log_times[0], atol=1e-9)
    lateness = np.array([now - m.stamp for now, m in scans])
    assert lateness.min() >= -1e-9 and lateness.max() < 1 / PARAMS.replay_rate_hz
    first_scan = scans[0][1]
    assert len(first_scan.ranges) == 682
    assert first_scan.angle_increment == pytest.approx(2 * math.pi / 1024)
    # REP-117: 0 mm -> +inf (nothing in range), error codes 1..19 -> NaN
    raw = np.array(path.read_text().splitlines()[0].split()[24:706], dtype=float)
    assert np.isposinf(first_scan.ranges[raw == 0]).all()
    assert np.isnan(first_scan.ranges[(raw > 0) & (raw < 20)]).all()
    assert first_scan.ranges[raw >= 20] == pytest.approx(raw[raw >= 20] / 1000, rel=1e-6)
    # encoder counts: 2000 per turn of a 77 mm wheel
    tokens = path.read_text().splitlines()[-1].split()
    last = odom[-1][1]
    assert last.left_distance_m == pytest.approx((int(tokens[2]) - 29221) * 2 * math.pi
                                                 * 0.077 / 2000)
    assert last.right_distance_m == pytest.approx((int(tokens[3]) - 25178) * 2 * math.pi
                                                  * 0.077 / 2000)


def test_urg_replay_at_recorded_rate_in_real_time(shared_data):
    node = UrgReplay(PARAMS, PROFILE, path=shared_data / "urg04lx" / "exp1.dat")
    executor = RealTimeExecutor([node])
    count = []
    executor.bus.on("scan", count.append)
    try:
        executor.run_for(0.6)
    finally:
        executor.close()
    expected = sum(1 for t, topic, _ in node.records if topic == "scan" and t <= 0.6)
    assert abs(len(count) - expected) <= 2  # ~10 Hz as recorded, not as fast as possible


def test_urg_log_with_truncated_last_line(shared_data, tmp_path):
    text = (shared_data / "urg04lx" / "exp1.dat").read_text()
    cut = tmp_path / "cut.dat"
    cut.write_text(text[:len(text) - 1500])
    node = UrgReplay(PARAMS, PROFILE, path=cut)
    assert node.skipped == 1 and len(node.records) == 2 * 755
    with pytest.raises(FormatError, match="file not found"):
        UrgReplay(PARAMS, PROFILE, path=tmp_path / "none.dat")
    (tmp_path / "junk.dat").write_text("hello world\n")
    with pytest.raises(FormatError, match="no URG-04LX"):
        UrgReplay(PARAMS, PROFILE, path=tmp_path / "junk.dat")
    with pytest.raises(UserError, match="needs a log"):
        UrgReplay(DriversParams(), PROFILE)


def test_encoder_poses_turn_counter_clockwise_with_the_right_wheel():
    log = urg.parse_urg("\n".join(
        " ".join([str(i * 100000), "0", "0", str(i * 100)] + ["0"] * 20 + ["500"] * 683)
        for i in range(11)))
    poses = urg.encoder_poses(log)
    d_right = 1000 * urg.METRES_PER_COUNT
    assert poses[-1, 2] == pytest.approx(d_right / (2 * urg.HALF_AXLE_M))
    assert poses[-1, 1] > 0  # turning left moves the robot to +y


def test_carmen_replay_reproduces_logged_odometry(shared_data):
    path = shared_data / "carmen" / "aces-corrected.log.gz"
    node = CarmenReplay(PARAMS, PROFILE, path=path)
    scans = [m for _, topic, m in node.records if topic == "scan"]
    odom = [m for _, topic, m in node.records if topic == "odom_raw"]
    # 7814 ODOM lines, of which 440 are GMapping's stamp-0 echoes after each FLASER
    assert len(scans) == 440 and len(odom) == 7814 - 440 and node.skipped == 440
    reference = []
    for record in CarmenLog(path, kinds=("ODOM",)):
        if not reference or record.stamp > reference[-1][0]:
            reference.append((record.stamp, record.x, record.y, record.theta))
    ref = np.array(reference)[:, 1:]
    # integrating the published wheel travel on the profile's track gives the poses back
    left = np.array([m.left_distance_m for m in odom])
    right = np.array([m.right_distance_m for m in odom])
    d_s = np.diff(left + right) / 2
    d_psi = np.diff(right - left) / PROFILE.track_width_m
    psi = ref[0, 2] + np.concatenate(([0.0], np.cumsum(d_psi)))
    mid = psi[:-1] + d_psi / 2
    x = ref[0, 0] + np.concatenate(([0.0], np.cumsum(d_s * np.cos(mid))))
    y = ref[0, 1] + np.concatenate(([0.0], np.cumsum(d_s * np.sin(mid))))
    heading_error = np.abs(np.remainder(psi - ref[:, 2] + np.pi, 2 * np.pi) - np.pi)
    path_length = np.hypot(np.diff(ref[:, 0]), np.diff(ref[:, 1])).sum()
    assert heading_error.max() < 1e-9
    assert np.hypot(x - ref[:, 0], y - ref[:, 1]).max() < 0.005 * path_length  # 335 m
    assert all(np.isnan(m.gyro_z) for m in odom[:5])


def test_nmea_replay_one_fix_per_second(shared_data):
    path = shared_data / "gps_nmea" / "leaflet_nmealayer_dashcam" / "test.nmea"
    node = NmeaReplay(PARAMS, PROFILE, path=path)
    executor = SimExecutor([node])
    fixes = _record(executor, "gps/fix")
    executor.run_until(node.duration_s + 0.1)
    assert len(fixes) == 360  # 14:19:17-14:25:16 UTC at 1 Hz
    stamps = np.array([m.stamp for _, m in fixes])
    np.testing.assert_allclose(np.diff(stamps), 1.0)
    assert abs(fixes[0][1].latitude_deg - 60.02) < 0.01
    assert abs(fixes[0][1].longitude_deg - 30.23) < 0.01


def test_image_folder_and_video_replay(shared_data, tmp_path):
    import cv2

    from robot_io.replay import ImageReplay

    folder = shared_data / "igvc" / "images"
    node = ImageReplay(DriversParams(camera_fps=5.0), PROFILE, path=folder)
    executor = SimExecutor([node])
    frames = _record(executor, "camera/image")
    executor.run_until(node.count / 5.0 + 0.05)
    assert node.done and len(frames) == node.count == 9
    np.testing.assert_allclose([m.stamp for _, m in frames], np.arange(9) / 5.0)
    assert frames[0][1].data.shape == (768, 1024, 3)
    video = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 4.0, (320, 240))
    for path in node.frames[:6]:
        writer.write(cv2.resize(cv2.imread(str(path)), (320, 240)))
    writer.release()
    clip = ImageReplay(DriversParams(), PROFILE, path=video)
    executor = SimExecutor([clip])
    frames = _record(executor, "camera/image")
    executor.run_until(2.0)
    assert len(frames) == 6 and frames[1][1].stamp == pytest.approx(0.25)  # the video's 4 fps
    with pytest.raises(UserError, match="does not exist"):
        ImageReplay(DriversParams(), PROFILE, path=tmp_path / "none")
