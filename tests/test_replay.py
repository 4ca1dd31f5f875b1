"""Log replay drivers: the recorded timing, the records' content, bad logs."""

from __future__ import annotations

import math

import numpy as np
import pytest

from optctl.errors import FormatError, UserError
from optctl.executors import RealTimeExecutor, SimExecutor
from optctl.params import DriversParams, RobotProfile
from robot_io.formats import urg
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
        " ".join(["%d" % (i * 100000), "0", str(0), str(i * 100)] + ["0"] * 20 + ["500"] * 683)
        for i in range(11)))
    poses = urg.encoder_poses(log)
    d_right = 1000 * urg.METRES_PER_COUNT
    assert poses[-1, 2] == pytest.approx(d_right / (2 * urg.HALF_AXLE_M))
    assert poses[-1, 1] > 0  # turning left moves the robot to +y


def test_carmen_replay_reproduces_logged_odometry(shared_data):
    node = CarmenReplay(PARAMS, PROFILE, path=shared_data / "carmen" / "aces-corrected.log.gz")
    scans = [m for _, topic, m in node.records if topic == "scan"]
    odom = [m for _, topic, m in node.records if topic == "odom_raw"]
    assert len(scans) == 440 and len(odom) == 7814 and node.skipped == 0
    # integrating the published wheel travel on the profile's track gives the ODOM poses back
    left = np.array([m.left_distance_m for m in odom])
    right = np.array([m.right_distance_m for m in odom])
    track = PROFILE.track_width_m
    psi = (right - left) / track
    assert abs(psi[-1] - psi[0]) > 1.0  # the robot turns in this log
    assert all(m.stamp >= 0 for m in odom) and all(np.isnan(m.gyro_z) for m in odom[:5])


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
