"""Simulated LIDAR, sonar, GPS and odometry against known geometry and statistics."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from optctl.app.registry import Config
from optctl.core.bus import Bus
from optctl.core.executors import SimExecutor
from optctl.core.geodesy import enu_to_geodetic, geodetic_to_ecef, geodetic_to_enu
from optctl.core.messages import VelocityCommand
from optctl.core.robot import RobotProfile
from robot_io.sim.params import SimGpsParams, SimLidarParams, SimSonarParams
from robot_io.sim.robot import DiffDriveModel
from robot_io.sim.sensors import SimGps, SimLidar, SimOdometry, SimSonar
from robot_io.sim.simulation import build_simulation
from robot_io.sim.world import load_world

PROFILE = RobotProfile()


def _capture(node):
    bus = Bus()
    node.bind(bus)
    out = []
    bus.on(next(iter(node.outputs)), out.append)
    return out


def _corridor_ranges(ox, oy, angles):
    """Distances to the corridor's inner faces y = 0, y = 2, x = 0, x = 20 (exact)."""
    dx, dy = np.cos(angles), np.sin(angles)
    with np.errstate(divide="ignore"):
        ty = np.where(dy > 0, (2 - oy) / dy, np.where(dy < 0, -oy / dy, np.inf))
        tx = np.where(dx > 0, (20 - ox) / dx, np.where(dx < 0, -ox / dx, np.inf))
    return np.minimum(tx, ty)


def test_lidar_ranges_match_walls_within_noise():
    world = load_world("corridor")
    sigma = 0.01
    model = DiffDriveModel(PROFILE)
    model.reset(5.0, 1.0, 0.2)
    lidar = SimLidar(SimLidarParams(range_noise_m=sigma), PROFILE, world, model,
                     np.random.default_rng(0))
    scans = _capture(lidar)
    for k in range(20):
        lidar.step(k / 75)
    scan = scans[-1]
    assert len(scan.ranges) == 181
    assert scan.angle_max - scan.angle_min == pytest.approx(math.pi)
    mount = PROFILE.lidar_mount
    ox = 5.0 + mount.x * math.cos(0.2)
    oy = 1.0 + mount.x * math.sin(0.2)
    expected = _corridor_ranges(ox, oy, scan.angles() + 0.2)
    errors = np.stack([s.ranges for s in scans]) - expected
    assert np.abs(errors).max() < 4 * sigma + 1e-6  # float32 ranges
    assert errors.std() == pytest.approx(sigma, rel=0.1)
    assert abs(errors.mean()) < 0.1 * sigma


def test_lidar_no_return_beyond_max_range():
    world = load_world("corridor")
    model = DiffDriveModel(PROFILE)
    model.reset(1.0, 1.0, 0.0)
    lidar = SimLidar(SimLidarParams(range_max_m=10.0), PROFILE, world, model,
                     np.random.default_rng(0))
    scans = _capture(lidar)
    lidar.step(0.0)
    scan = scans[0]
    assert math.isinf(scan.ranges[90])  # the far end wall is 18.55 m away
    assert scan.valid().sum() == 181 - np.isinf(scan.ranges).sum()


def test_sonar_reads_nearest_echo_in_its_cone():
    world = load_world("corridor")
    params = SimSonarParams(range_noise_m=0.0)
    model = DiffDriveModel(PROFILE)
    model.reset(5.0, 1.0, 0.0)
    sonar = SimSonar(params, PROFILE, world, model, np.random.default_rng(0))
    pings = _capture(sonar)
    sonar.step(0.0)
    ranges = pings[0].ranges
    assert len(ranges) == len(PROFILE.sonar_mounts) == 8
    assert ranges[0] == pytest.approx(params.range_max_m)  # end wall 14.7 m away: no echo
    assert ranges[2] == pytest.approx(0.7, abs=1e-6)  # looking at the wall y = 2
    # the 45-degree sonar: the cone's edge nearest to the wall's normal is the nearest echo
    mount = PROFILE.sonar_mounts[1]
    gap = 2.0 - (1.0 + mount.y)
    assert ranges[1] == pytest.approx(gap / math.sin(mount.yaw + params.beam_width_rad / 2),
                                      abs=1e-6)


def _gps(**overrides):
    params = SimGpsParams(**overrides)
    model = DiffDriveModel(PROFILE)
    model.reset(10.0, -20.0, 0.0)
    gps = SimGps(params, PROFILE, model, np.random.default_rng(5))
    fixes = _capture(gps)
    for k in range(4000):
        gps.step(float(k))
    fixes = list(fixes)
    e, n, _ = geodetic_to_enu(np.array([f.latitude_deg for f in fixes]),
                              np.array([f.longitude_deg for f in fixes]),
                              *gps.datum,
                              np.array([f.altitude_m for f in fixes]))
    return gps, fixes, np.stack([e - 10.0, n + 20.0], axis=1)


def test_gps_white_noise_statistics():
    _, fixes, err = _gps(noise_m=1.0, bias_m=0.0)
    assert len(fixes) == 4000
    assert err.std(axis=0) == pytest.approx([1.0, 1.0], rel=0.05)
    assert np.abs(err.mean(axis=0)).max() < 0.06
    lag1 = np.corrcoef(err[:-1, 0], err[1:, 0])[0, 1]
    assert abs(lag1) < 0.06


def test_gps_bias_is_gauss_markov():
    tau = 2.0
    _, _, err = _gps(noise_m=0.0, bias_m=0.5, bias_time_constant_s=tau)
    assert err.std(axis=0) == pytest.approx([0.5, 0.5], rel=0.1)
    lag1 = np.corrcoef(err[:-1, 0], err[1:, 0])[0, 1]
    assert lag1 == pytest.approx(math.exp(-1.0 / tau), abs=0.04)


def test_gps_dropouts():
    p, duration = 0.1, 3.0
    gps, fixes, _ = _gps(dropout_probability=p, dropout_duration_s=duration)
    # each outage swallows the fix that started it and the next two (at 1 Hz)
    expected = (1 - p) / ((1 - p) + 3 * p)
    assert len(fixes) / 4000 == pytest.approx(expected, abs=0.03)
    assert gps.dropouts > 0


def test_lat_lon_round_trip_and_scale():
    lat0, lon0 = 41.5045, -81.6087
    e = np.array([0.0, 12.3, -850.0, 25000.0])
    n = np.array([0.0, -4.5, 1200.0, -18000.0])
    lat, lon, alt = enu_to_geodetic(e, n, lat0, lon0, up_m=1.5)
    e2, n2, u2 = geodetic_to_enu(lat, lon, lat0, lon0, alt)
    assert np.abs(e2 - e).max() < 1e-6 and np.abs(n2 - n).max() < 1e-6
    assert np.abs(u2 - 1.5).max() < 1e-6
    # 100 m east at the datum is 100 m along the parallel (prime-vertical radius)
    x, y, _ = geodetic_to_ecef(lat0, lon0)
    parallel_radius = math.hypot(x, y)
    lat1, lon1, _ = enu_to_geodetic(100.0, 0.0, lat0, lon0)
    assert math.radians(lon1 - lon0) * parallel_radius == pytest.approx(100.0, abs=1e-3)


def _drive_odometry(steps: int, speed: float, spin: float, **odometry):
    """The model driven at (``speed``, ``spin``) for ``steps`` of 0.02 s under noiseless
    encoders with ``odometry``'s settings; the model and the last report."""
    odo = dataclasses.replace(Config().sim.odometry, wheel_noise=0.0, **odometry)
    model = DiffDriveModel(PROFILE, lag_s=0.0)
    node = SimOdometry(odo, PROFILE, model, np.random.default_rng(0))
    out = _capture(node)
    for k in range(steps):
        model.step(0.02, speed, spin)
        node.step((k + 1) * 0.02)
    return model, out[-1]


def test_odometry_reports_wheel_travel_and_gyro_bias():
    model, last = _drive_odometry(100, 0.4, 0.2, gyro_noise_radps=0.0, gyro_bias_radps=0.01)
    assert last.left_distance_m == pytest.approx(model.state.left_distance_m, abs=1e-12)
    assert last.right_distance_m == pytest.approx(model.state.right_distance_m, abs=1e-12)
    assert last.gyro_z == pytest.approx(model.state.spin + 0.01, abs=1e-12)


def test_odometry_calibration_errors_make_dead_reckoning_drift_as_a_real_base_does():
    """A 1 % scale error and a 0.5 % wheel difference: driving straight for about 10 m the
    encoders read 1 % more and a turn of 0.005 / track rad per metre, what a base with a
    worn or unequal tyre reports."""
    model, last = _drive_odometry(1000, 0.5, 0.0, scale_error=0.01, wheel_difference=0.005)
    true = model.state.left_distance_m
    assert true == pytest.approx(model.state.right_distance_m) and true > 9.5
    travel = (last.left_distance_m + last.right_distance_m) / 2
    turn = (last.right_distance_m - last.left_distance_m) / PROFILE.track_width_m
    assert travel == pytest.approx(1.01 * true, rel=1e-9)
    assert turn == pytest.approx(0.005 * true / PROFILE.track_width_m, rel=1e-6)
    assert last.right_speed_mps - last.left_speed_mps == pytest.approx(
        0.005 * model.state.left_speed_mps, rel=1e-6)


def test_a_simulation_with_gps_disabled_has_no_receiver():
    config = Config()
    indoor = dataclasses.replace(config.sim, gps=dataclasses.replace(config.sim.gps,
                                                                     enabled=False))
    sim = build_simulation(load_world("igvc"), config.robot, indoor, seed=0)
    assert sim.gps is None
    assert not any(type(node).__name__ == "SimGps" for node in sim.nodes)
    assert build_simulation(load_world("igvc"), config.robot, config.sim).gps is not None


def _scan_log(seed):
    sim = build_simulation(load_world("igvc"), Config().robot, Config().sim, seed=seed)
    executor = SimExecutor(sim.nodes)
    log = []
    executor.bus.on("scan", log.append)
    for k in range(20):
        executor.bus.publish("cmd_vel", VelocityCommand(executor.now, 0.7, 0.2 * (k % 3 - 1)))
        executor.run_for(0.1)
    return np.stack([s.ranges for s in log]), sim.ground_truth()


def test_same_seed_gives_identical_scans():
    a, truth_a = _scan_log(11)
    b, truth_b = _scan_log(11)
    c, _ = _scan_log(12)
    assert a.shape == (150, 181)
    assert np.array_equal(a, b) and truth_a == truth_b
    assert not np.array_equal(a, c)


def test_sonar_echo_from_barrel_off_axis_inside_the_cone():
    from robot_io.sim.world import world_from_text

    # a barrel 0.17 rad off the front sonar's axis, nearer than the wall straight ahead
    world = world_from_text("""
walls: [{start: [4.0, -3.0], end: [4.0, 3.0], thickness_m: 0.0}]
circles: [{x: 2.0, y: 0.3, radius_m: 0.2}]
""")
    params = SimSonarParams(range_noise_m=0.0, rays_per_cone=41)
    model = DiffDriveModel(PROFILE)
    sonar = SimSonar(params, PROFILE, world, model, np.random.default_rng(0))
    front = PROFILE.sonar_mounts[0]  # at (0.3, 0) looking along +x
    nearest = math.hypot(2.0 - front.x, 0.3) - 0.2  # to the barrel's nearest point
    assert math.atan2(0.3, 2.0 - front.x) < params.beam_width_rad / 2
    reading = sonar.measure(0.0)[0]
    assert nearest <= reading < nearest + 0.01  # the cone's rays sample the barrel finely
    assert reading < 4.0 - front.x


def test_a_device_sampling_while_the_physics_thread_is_late_gets_the_state_of_its_stamp():
    """On the wall clock the physics thread can be descheduled (CI's run: 94 ms late); a
    device stepping meanwhile must not stamp the pose of the last physics step with the
    present time, which put the estimate 0.2 s behind the robot in a turn. In simulated
    time (every step on time) nothing changes."""
    sim = build_simulation(load_world("corridor"), Config().robot, Config().sim, seed=3,
                           sensors=("odometry",))
    bus = Bus()
    for node in sim.nodes:
        node.bind(bus)
    odometry = []
    bus.on("odom_raw", odometry.append)
    for k in range(100):  # cruising at 1 m/s, physics and encoders on time
        bus.publish("cmd_vel", VelocityCommand(k * 0.01, 1.0, 0.0))
        sim.robot_node.step(k * 0.01)
        if k % 2 == 0:
            sim.odometry.step(k * 0.01)
    on_time = sim.robot.state
    sim.odometry.step(0.99)  # physics stepped at 0.99: the encoders see just that
    assert sim.robot.state == on_time
    bus.publish("cmd_vel", VelocityCommand(1.0, 1.0, 0.0))
    sim.odometry.step(1.19)  # the physics thread is 0.2 s late
    travelled = sim.robot.state.x - on_time.x
    assert travelled == pytest.approx(0.2, abs=0.02)
    assert odometry[-1].stamp == 1.19
    assert odometry[-1].left_distance_m - odometry[-2].left_distance_m == pytest.approx(
        travelled, abs=0.02)
    sim.robot_node.step(1.0)  # the late step: the physics is already at 1.19
    assert sim.robot.state.x - on_time.x == travelled
    assert sim.robot_node.rejected["time_backwards"] == 0
