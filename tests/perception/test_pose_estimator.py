"""PSO pose estimator: the EKF in simulation (accuracy, outage, jump), bad input, and on
real data (Victoria Park wheel speed + GPS; CSAIL raw odometry against SLAM poses)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from optctl.app.registry import Config
from optctl.core.bus import Bus
from optctl.core.executors import SimExecutor
from optctl.core.geodesy import enu_to_geodetic
from optctl.core.messages import FixStatus, GpsFix, PoseEstimate, RawOdometry, VelocityCommand
from optctl.core.node import Node
from optctl.core.robot import RobotProfile
from perception.pose_estimator import PoseEKF, PoseEstimatorNode, PoseEstimatorParams
from robot_io.formats.carmen import CarmenLog
from robot_io.sim.scene import Pose2D
from robot_io.sim.simulation import build_simulation
from robot_io.sim.world import World


class Wander(Node):
    """A scripted drive: steady speed, slowly varying turn, a stop now and then."""

    def __init__(self):
        super().__init__("wander", rate_hz=20.0)
        self.out = self.advertise("cmd_vel", VelocityCommand)

    def step(self, now):
        stopped = (now % 60.0) > 55.0
        speed = 0.0 if stopped else 0.8
        spin = 0.0 if stopped else 0.35 * math.sin(2 * math.pi * now / 40.0)
        self.out.publish(VelocityCommand(now, speed, spin))


class GpsTamper(Node):
    """Relays fixes, dropping those in an outage window and moving one 20 m east."""

    def __init__(self, outage=(math.inf, math.inf), jump_at=math.inf):
        super().__init__("gps_tamper")
        self.inp = self.subscribe("gps/fix", GpsFix, depth=10)
        self.out = self.advertise("gps/used", GpsFix)
        self.outage = outage
        self.jump_at = jump_at
        self.jumped = 0

    def step(self, now):
        for fix in self.inp.take():
            if self.outage[0] <= fix.stamp < self.outage[1]:
                continue
            if fix.stamp >= self.jump_at and not self.jumped:
                self.jumped += 1
                lat, lon, _ = enu_to_geodetic(20.0, 0.0, fix.latitude_deg, fix.longitude_deg)
                fix = dataclasses.replace(fix, latitude_deg=float(lat),
                                          longitude_deg=float(lon))
            self.out.publish(fix)


def drive(duration_s, outage=(math.inf, math.inf), jump_at=math.inf, seed=11,
          psi_error=0.0):
    config = Config()
    gps = dataclasses.replace(config.sim.gps, noise_m=1.0, bias_m=0.0, rate_hz=1.0)
    config = dataclasses.replace(config, sim=dataclasses.replace(config.sim, gps=gps))
    world = World(name="open", start=Pose2D(0.0, 0.0, 0.3))
    sim = build_simulation(world, config.robot, config.sim, seed=seed, sensors=("odometry", "gps"))
    params = dataclasses.replace(config.pose_estimator, initial_psi_rad=0.3 + psi_error)
    pso = PoseEstimatorNode(params, config.robot, datum=sim.datum, gps_topic="gps/used")
    tamper = GpsTamper(outage, jump_at)
    ex = SimExecutor([*sim.nodes, Wander(), tamper, pso], raise_errors=True)
    log = []

    def record(pose: PoseEstimate):
        s = sim.robot.state
        log.append((pose.stamp, pose.x - s.x, pose.y - s.y, pose.covariance[0, 0]
                    + pose.covariance[1, 1]))

    ex.bus.on("pose_actual", record)
    ex.run_until(duration_s)
    return np.array(log), pso, tamper


def test_gps_at_1hz_gives_submetre_rms_over_five_minutes():
    log, pso, _ = drive(300.0)
    err = np.hypot(log[:, 1], log[:, 2])
    rms = float(np.sqrt(np.mean(err ** 2)))
    print(f"5 min, GPS sigma 1 m at 1 Hz: position RMS {rms:.3f} m, max {err.max():.3f} m, "
          f"{pso.ekf.accepted} fixes used, {pso.ekf.gated} gated, gyro bias "
          f"{pso.ekf.gyro_bias:.4f} rad/s (true 0.002)")
    assert len(log) > 0.99 * 300 * 50
    assert rms <= 0.3
    assert pso.ekf.accepted >= 290 and pso.ekf.gated <= 3
    assert pso.ekf.gyro_bias == pytest.approx(0.002, abs=0.001)


def test_outage_grows_smoothly_recovers_and_a_jump_is_gated():
    log, pso, tamper = drive(240.0, outage=(100.0, 130.0), jump_at=180.0)
    t = log[:, 0]
    err = np.hypot(log[:, 1], log[:, 2])
    before = err[(t > 80) & (t < 100)]
    during = (t >= 100) & (t < 130)
    step = np.hypot(np.diff(log[:, 1]), np.diff(log[:, 2]))
    var = log[:, 3]
    after = err[(t > 150) & (t < 180)]
    at_jump = err[(t >= 180) & (t < 183)]
    print(f"outage: error {before.mean():.2f} m before, {err[during].max():.2f} m at most in "
          f"30 s, {after.mean():.2f} m 20-50 s after; largest 20 ms step in the outage "
          f"{step[during[1:]].max() * 100:.1f} cm; jump: {pso.ekf.gated} gated, error "
          f"{at_jump.max():.2f} m after it")
    assert tamper.jumped == 1
    assert err[during].max() < 3.0
    # without GPS the position covariance grows, smoothly (the wheels' speed updates may
    # trim it a little where it is correlated with speed, as at a stop), and covers the
    # error it has (3x in the 30 s, to 0.46 m 1-sigma against 0.08 m of error)
    assert var[during][-1] > 2 * var[during][0]
    assert (err[during] ** 2 < var[during]).all()
    assert np.abs(np.diff(var[during])).max() < 1e-3
    assert step[during[1:]].max() < 0.03  # no jumps while dead reckoning (0.8 m/s: 1.6 cm)
    assert after.mean() < 0.4
    assert pso.ekf.gated >= 1 and at_jump.max() < 0.8


def test_a_wrong_initial_heading_is_recovered():
    log, pso, _ = drive(90.0, psi_error=1.5)
    t, err = log[:, 0], np.hypot(log[:, 1], log[:, 2])
    print(f"initial heading 1.5 rad off: error {err[t < 20].max():.2f} m at most in the first "
          f"20 s, {err[t > 60].max():.2f} m after 60 s ({pso.ekf.resets} re-anchors)")
    assert pso.ekf.resets >= 1 and err[t > 60].max() < 0.6


def test_bad_input_is_counted_and_skipped():
    node = PoseEstimatorNode(PoseEstimatorParams(), RobotProfile(), datum=(41.5, -81.6))
    bus = Bus()
    node.bind(bus)
    out = []
    bus.on("pose_actual", out.append)
    bus.publish("odom_raw", RawOdometry(0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
    bus.publish("odom_raw", RawOdometry(0.1, 0.05, 0.05, 0.5, 0.5, 0.0))
    node.step(0.1)
    good = node.ekf.x.copy()
    bus.publish("odom_raw", RawOdometry(0.2, math.nan, 0.1, 0.5, 0.5, 0.0))
    bus.publish("odom_raw", RawOdometry(0.05, 0.1, 0.1, 0.5, 0.5, 0.0))  # backwards
    bus.publish("gps/fix", GpsFix(0.1, math.nan, -81.6))
    bus.publish("gps/fix", GpsFix(0.1, 41.5, -81.6, status=FixStatus.NO_FIX))
    bus.publish("gps/fix", GpsFix(0.1, 95.0, -81.6))
    node.step(0.2)
    assert node.rejected == {"bad_odometry": 1, "odom_time_backwards": 1, "no_fix": 1,
                             "bad_fix": 2}
    np.testing.assert_allclose(node.ekf.x, good)
    assert out[-1].is_finite and out[-1].x == pytest.approx(0.05, abs=0.02)


def test_datum_from_first_fix():
    node = PoseEstimatorNode(PoseEstimatorParams(), RobotProfile())
    bus = Bus()
    node.bind(bus)
    bus.publish("odom_raw", RawOdometry(0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
    lat, lon, _ = enu_to_geodetic(0.5, 0.0, 41.5, -81.6)
    bus.publish("gps/fix", GpsFix(0.01, 41.5, -81.6))
    bus.publish("gps/fix", GpsFix(0.02, float(lat), float(lon)))
    node.step(0.02)
    assert node.datum == (41.5, -81.6)
    assert node.ekf.accepted == 2 and 0.0 < node.ekf.x[0] < 0.5


# --------------------------------------------------------------------------- real data


def victoria_odometry(dr):
    """Rear-left encoder speed and steering -> centre speed and yaw rate (ACFR's model)."""
    L, H = 2.83, 0.76
    ve, steer = dr["speed"].ravel(), dr["steering"].ravel()
    v = ve / (1.0 - np.tan(steer) * H / L)
    return dr["time"].ravel() / 1000.0, v, v * np.tan(steer) / L


def test_victoria_park_end_to_end(shared_data):
    from scipy.io import loadmat

    folder = shared_data / "victoria_park"
    dr, gps = loadmat(folder / "aa3_dr.mat"), loadmat(folder / "aa3_gpsx.mat")
    t_odo, v, w = victoria_odometry(dr)
    t_gps = gps["timeGps"].ravel() / 1000.0
    east, north = gps["Lo_m"].ravel(), gps["La_m"].ravel()
    # heading at the start: the first 10 m the GPS moved (the log gives none)
    far = np.nonzero(np.hypot(east - east[0], north - north[0]) > 10.0)[0][0]
    psi0 = math.atan2(north[far] - north[0], east[far] - east[0])
    params = PoseEstimatorParams(initial_x_m=float(east[0]), initial_y_m=float(north[0]),
                                 initial_psi_rad=psi0, initial_position_sigma_m=3.0,
                                 initial_psi_sigma_rad=0.3, gps_sigma_m=1.5,
                                 wheel_speed_sigma_mps=0.1, wheel_spin_sigma_radps=0.02,
                                 accel_sigma_mps2=3.0)
    ekf = PoseEKF(params, RobotProfile())
    events = sorted([(t, 0, i) for i, t in enumerate(t_odo)]
                    + [(t, 1, i) for i, t in enumerate(t_gps)])
    innovations, gaps = [], 0
    last_fix = t_gps[0]
    for t, kind, i in events:
        if kind == 0:
            ekf.update_odometry(t, v[i], w[i])
        else:
            gaps += (t - last_fix) > 5.0
            last_fix = t
            if ekf.update_position(t, east[i], north[i]) is None:
                innovations.append(math.hypot(*ekf.last_innovation))
    innovations = np.array(innovations)
    pose = ekf.pose()
    print(f"Victoria Park: {len(t_odo)} odometry samples, {len(t_gps)} fixes over "
          f"{t_odo[-1] - t_odo[0]:.0f} s ({gaps} gaps > 5 s): {ekf.accepted} used, "
          f"{ekf.gated} gated, {ekf.resets} re-anchors; innovation of used fixes median "
          f"{np.median(innovations):.2f} m, 95% {np.percentile(innovations, 95):.2f} m; "
          f"rejected {ekf.rejected}")
    assert pose.is_finite and np.all(np.isfinite(ekf.P))
    assert ekf.accepted + ekf.gated == len(t_gps)
    assert ekf.gated > 0  # the log has real jumps
    assert ekf.accepted > 0.8 * len(t_gps)
    assert np.median(innovations) < 2.5 and np.percentile(innovations, 95) < 6.0


def test_csail_raw_odometry_drift(shared_data):
    folder = shared_data / "carmen" / "csail_raw_odometry"
    raw = list(CarmenLog(folder / "csail.corrected.gfs", kinds=("LASER_READING",)).scans())
    fixed = list(CarmenLog(folder / "csail.corrected.log", kinds=("FLASER",)).scans())
    assert len(raw) == len(fixed) == 406
    odo = np.array([(s.x, s.y, s.theta) for s in raw])
    ref = np.array([(s.x, s.y, s.theta) for s in fixed])
    # express odometry in the corrected frame, anchored at the first scan
    rot = ref[0, 2] - odo[0, 2]
    c, s = math.cos(rot), math.sin(rot)
    d = odo[:, :2] - odo[0, :2]
    aligned = ref[0, :2] + d @ np.array([[c, s], [-s, c]])
    err = np.hypot(*(aligned - ref[:, :2]).T)
    heading = np.abs(np.remainder(odo[:, 2] + rot - ref[:, 2] + math.pi, 2 * math.pi) - math.pi)
    path = float(np.sum(np.hypot(*np.diff(ref[:, :2], axis=0).T)))

    # the filter on dead reckoning alone reproduces raw odometry from the ODOM stream
    odom = list(CarmenLog(folder / "csail.corrected.gfs", kinds=("ODOM",)).odometry())
    o = np.array([(m.stamp, m.x, m.y, m.theta) for m in odom])
    keep = np.concatenate(([True], np.diff(o[:, 0]) > 0))
    o = o[keep]
    dt = np.diff(o[:, 0])
    ds = np.hypot(np.diff(o[:, 1]), np.diff(o[:, 2]))
    fwd = np.cos(np.arctan2(np.diff(o[:, 2]), np.diff(o[:, 1])) - o[:-1, 3])
    v = np.sign(fwd) * ds / dt
    w = np.remainder(np.diff(o[:, 3]) + math.pi, 2 * math.pi) - math.pi
    params = PoseEstimatorParams(initial_x_m=o[0, 1], initial_y_m=o[0, 2],
                                 initial_psi_rad=o[0, 3], max_odom_gap_s=10.0)
    ekf = PoseEKF(params, RobotProfile())
    track = []
    for k in range(len(dt)):
        # each ODOM interval: its mean speed and turn rate, applied over the interval
        ekf.update_odometry(o[k, 0] + 1e-6, v[k], w[k] / dt[k], w[k] / dt[k])
        ekf.predict(o[k + 1, 0])
        track.append((ekf.x[0], ekf.x[1]))
    track = np.array(track)
    dr_vs_raw = np.hypot(*(track - o[1:, 1:3]).T)
    print(f"CSAIL: {path:.0f} m driven; raw odometry vs corrected: final {err[-1]:.2f} m, "
          f"max {err.max():.2f} m ({100 * err[-1] / path:.1f}% of distance), heading "
          f"final {math.degrees(heading[-1]):.1f} deg, max {math.degrees(heading.max()):.1f} "
          f"deg; EKF dead reckoning vs raw odometry: max {dr_vs_raw.max():.3f} m")
    assert path > 50
    assert 0.1 < err[-1] < 0.2 * path and err.max() < 0.3 * path
    assert dr_vs_raw.max() < 0.05 * path


def test_a_biased_receiver_does_not_drag_a_well_known_pose():
    """A receiver off by a steady (1.0, -0.6) m, jittering 0.5 m: the filter, started at a
    surveyed pose, puts the offset in its GPS-error state and keeps the pose on the wheels'
    track; without that state the pose follows the receiver's offset."""
    from perception.pose_estimator import PoseEKF

    rng = np.random.default_rng(3)

    def run(bias_sigma_m):
        params = dataclasses.replace(Config().pose_estimator, gps_sigma_m=0.5,
                                     gps_bias_sigma_m=bias_sigma_m)
        ekf = PoseEKF(params, Config().robot)
        errors = []
        for k in range(60 * 50):
            t = k * 0.02
            ekf.update_odometry(t, 0.8, 0.0, 0.0)
            if k % 50 == 0 and k:
                x, y = 0.8 * t, 0.0
                ekf.update_position(t, x + 1.0 + rng.normal(0, 0.5),
                                    y - 0.6 + rng.normal(0, 0.5))
            errors.append(math.hypot(ekf.x[0] - 0.8 * t, ekf.x[1]))
        return np.array(errors)

    modelled, ignored = run(0.5), run(0.0)
    print(f"pose error after 60 s: {modelled[-1]:.2f} m with the GPS-error state, "
          f"{ignored[-1]:.2f} m without")
    # the offset is told apart from drift as the fixes accumulate (worst 0.62 m at 30 s)
    assert modelled[-1] < 0.15 and modelled.max() < 0.7
    assert ignored[-1] > 0.8


def feed_odometry(node: PoseEstimatorNode, duration_s: float, speed_of, spin_of,
                  wheel_difference: float = 0.0, gyro_bias_radps: float = 0.0,
                  rate_hz: float = 50.0) -> np.ndarray:
    """Drive ``node`` with the odometry of a robot whose speed (m/s) and spin (rad/s) are
    functions of time: encoders integrated exactly (the right one reading
    ``wheel_difference`` more), a gyro that reads the spin at its stamp plus a bias, as
    the simulator's and a real IMU's do. Returns the heading error (rad) at each reading."""
    track = node.ekf.track_m
    dt = 1.0 / rate_hz
    left = right = heading = 0.0
    errors = []
    for k in range(int(duration_s * rate_hz) + 1):
        t = k * dt
        if k:
            steps = 20  # the wheels' travel and the heading integrated finely
            for j in range(steps):
                tj = t - dt + (j + 0.5) * dt / steps
                v, w = speed_of(tj), spin_of(tj)
                left += (v - w * track / 2) * dt / steps * (1 - wheel_difference / 2)
                right += (v + w * track / 2) * dt / steps * (1 + wheel_difference / 2)
                heading += w * dt / steps
        v, w = speed_of(t), spin_of(t)
        node.on_odometry(RawOdometry(t, left, right, v - w * track / 2, v + w * track / 2,
                                     w + gyro_bias_radps))
        errors.append(math.remainder(float(node.ekf.x[2]) - heading, 2 * math.pi))
    return np.array(errors)


def test_the_gyro_is_integrated_between_readings_so_a_turn_leaves_no_heading_error():
    """A gyro reads the spin at its stamp. Taking that as the interval's mean (the end's
    rate over the whole interval) lets the heading lead by half the interval times the
    spin through a turn: 0.012 rad at 1.2 rad/s and 50 Hz, which a scan matched then
    writes into the map. Integrated between two readings, it is exact."""
    node = PoseEstimatorNode(PoseEstimatorParams(), RobotProfile())

    def spin(t):  # on the spot: up to 1.2 rad/s in 0.5 s, held 2 s, down in 0.5 s
        return 1.2 * min(max(t - 0.5, 0.0) / 0.5, 1.0, max(3.5 - t, 0.0) / 0.5)

    errors = feed_odometry(node, 5.0, lambda t: 0.0, spin)
    print(f"heading error through a 3 rad turn: {np.abs(errors).max():.4f} rad at most, "
          f"{errors[-1]:+.4f} rad after it")
    assert np.abs(errors).max() < 0.002


def test_unequal_wheels_do_not_teach_the_gyro_bias_their_drift():
    """Straight at 0.5 m/s for 60 s on wheels one 0.4 % larger than the other (0.012 rad
    per metre for this track), a gyro biased 0.002 rad/s, its bias learned in 2 s at rest.
    Fused beside the gyro while driving, the wheels' steady yaw rate teaches the bias their
    error and the heading drifts as the wheels do (0.21 rad in the minute); the gyro
    alone, its bias learned where the wheels stand still, keeps it within 0.002 rad."""
    node = PoseEstimatorNode(PoseEstimatorParams(), RobotProfile())
    errors = feed_odometry(node, 62.0, lambda t: 0.5 if t > 2.0 else 0.0, lambda t: 0.0,
                           wheel_difference=0.004, gyro_bias_radps=0.002)
    print(f"heading error after 30 m on unequal wheels: {errors[-1]:+.4f} rad (max "
          f"{np.abs(errors).max():.4f}); gyro bias {node.ekf.gyro_bias:.4f} rad/s (true "
          f"0.002)")
    assert np.abs(errors).max() < 0.005
    assert node.ekf.gyro_bias == pytest.approx(0.002, abs=0.0002)
