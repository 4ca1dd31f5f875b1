"""The pose estimator indoors: no GPS, odometry that drifts, scans matched against the
estimator's own map (closed loop in the simulator), and the EKF pieces that carry it."""

from __future__ import annotations

import argparse
import dataclasses
import math

import numpy as np
import pytest

from optctl.app.registry import Config, RunContext, scan_localizer
from optctl.core.errors import UserError
from optctl.core.executors import SimExecutor
from optctl.core.messages import GroundTruth, LaserScan, PoseEstimate, VelocityCommand
from optctl.core.node import Node
from perception.pose_estimator import (
    PoseEKF,
    PoseEstimatorNode,
    PoseEstimatorParams,
    without_prior,
)
from perception.scan_localizer import ScanLocalizer, localization_mapper, prior_localization_mapper
from robot_io.formats.map_server import MapImage, write_map_yaml
from robot_io.sim.scene import Box, Pose2D, Wall
from robot_io.sim.simulation import build_simulation
from robot_io.sim.world import World

#: an uncalibrated base: encoders 1 % long, the right one 0.4 % longer than the left
DRIFT = {"scale_error": 0.01, "wheel_difference": 0.004}


class Square(Node):
    """A full turn on the spot (a map's first sweep), then laps of a 7 m square: straight
    legs, where unequal wheels pull the heading and the gyro bias the filter learns, and
    quarter turns on the spot. Turns and legs end by the simulator's truth (the base lags
    its commands: timed, the first turn would end 0.7 rad short and the laps cross the
    room's box)."""

    LEG_M, FIRST_TURN, TURN = 7.0, 2 * math.pi, math.pi / 2

    def __init__(self):
        super().__init__("square", rate_hz=20.0)
        self.out = self.advertise("cmd_vel", VelocityCommand)
        self.truth_in = self.subscribe("sim/ground_truth", GroundTruth, depth=1)
        self.turning, self.leg_from = True, None
        self.turned = self.last_psi = None  # radians turned since the start, unwrapped
        self.turns = 0  # quarter turns done after the first full one

    def step(self, now):
        for truth in self.truth_in.take():
            self.turned = 0.0 if self.last_psi is None else \
                self.turned + math.remainder(truth.psi - self.last_psi, 2 * math.pi)
            self.last_psi, self.position = truth.psi, (truth.x, truth.y)
        if self.turned is None:
            return
        if self.turning:
            left = self.FIRST_TURN + self.TURN * self.turns - self.turned
            if left <= 0.01:
                self.turning, self.leg_from = False, self.position
                speed, spin = 0.0, 0.0
            else:
                speed, spin = 0.0, min(1.0, 2.0 * left + 0.1)
        elif math.dist(self.position, self.leg_from) >= self.LEG_M:
            self.turns += 1
            self.turning = True
            speed, spin = 0.0, 0.0
        else:
            speed, spin = 0.8, 0.0
        self.out.publish(VelocityCommand(now, speed, spin))


def room() -> World:
    corners = [(-7, -3), (7, -3), (7, 9), (-7, 9)]
    walls = [Wall(start=a, end=b, thickness_m=0.2)
             for a, b in zip(corners, corners[1:] + corners[:1], strict=True)]
    boxes = [Box(x=0.0, y=3.0, size=(1.5, 1.5)), Box(x=6.0, y=2.0, size=(0.8, 0.8)),
             Box(x=-2.0, y=8.2, size=(1.2, 0.6), yaw=0.5)]
    return World(name="room", walls=walls, boxes=boxes, start=Pose2D(-4.0, -1.0, 0.0),
                 bounds=(-8.0, -4.0, 8.0, 10.0))


class Blindfold(Node):
    """Relays scans, every beam reading "no return" from ``start_s`` to ``end_s``."""

    def __init__(self, start_s: float, end_s: float):
        super().__init__("blindfold")
        self.inp = self.subscribe("scan", LaserScan, depth=10)
        self.out = self.advertise("scan/used", LaserScan)
        self.window = (start_s, end_s)

    def step(self, now):
        for scan in self.inp.take():
            if self.window[0] <= scan.stamp < self.window[1]:
                scan = dataclasses.replace(scan, ranges=np.full_like(scan.ranges, np.inf))
            self.out.publish(scan)


def own_map_localizer(config: Config) -> ScanLocalizer:
    return ScanLocalizer(localization_mapper(config.lidar_mapper, config.robot, (-4.0, -1.0)),
                         config.pose_estimator.scan_matcher)


def drive_indoors(localizer: ScanLocalizer | None, duration_s: float = 100.0, seed: int = 3,
                  initial: dict | None = None, blind: tuple[float, float] | None = None):
    """The square driven without GPS on drifting odometry; the estimate's errors (m) at 50
    Hz and the estimator. ``initial``: pose_estimator keys of a start given wrong;
    ``blind``: the LIDAR sees nothing from, to (s)."""
    config = Config()
    sim_params = dataclasses.replace(config.sim, odometry=dataclasses.replace(
        config.sim.odometry, **DRIFT), gps=dataclasses.replace(config.sim.gps, enabled=False))
    world = room()
    sim = build_simulation(world, config.robot, sim_params, seed=seed,
                           sensors=("odometry", "lidar"))
    params = dataclasses.replace(config.pose_estimator, **(initial or {}))
    relay = [] if blind is None else [Blindfold(*blind)]
    pso = PoseEstimatorNode(params, config.robot, start=(-4.0, -1.0, 0.0),
                            localizer=localizer, scan_topic="scan/used" if relay else "scan")
    ex = SimExecutor([*sim.nodes, *relay, Square(), pso], raise_errors=True)
    errors = []
    statuses = []
    ex.bus.on("pose_estimator/status", statuses.append)
    pso.statuses = statuses

    def record(pose: PoseEstimate):
        s = sim.robot.state
        errors.append(math.hypot(pose.x - s.x, pose.y - s.y))

    ex.bus.on("pose_actual", record)
    ex.run_until(duration_s)
    return np.array(errors), pso


def test_without_gps_scan_matching_holds_the_estimate_where_odometry_drifts():
    off, _ = drive_indoors(None)
    on, pso = drive_indoors(own_map_localizer(Config()))
    rms = {name: float(np.sqrt(np.mean(e ** 2))) for name, e in (("off", off), ("on", on))}
    figures = pso.localizer.figures()
    print(f"100 s, a turn and 3 laps of a 7 m square, 1 % scale and 0.4 % wheel difference: "
          f"odometry only max {off.max():.3f} m RMS {rms['off']:.3f} m; scan matching max "
          f"{on.max():.3f} m RMS {rms['on']:.3f} m ({pso.ekf.pose_updates} poses fused, "
          f"{figures['matches_rejected']} of {figures['matches']} matches rejected)")
    assert off.max() > 0.15  # the drift the matching must take out: past the bar
    assert on.max() <= 0.15 and rms["on"] <= 0.05 and on.max() < 0.4 * off.max()
    assert pso.ekf.pose_updates >= 0.9 * 100 * pso.params.scan_match_rate_hz


def test_the_map_takes_a_scan_per_0_2_m_or_0_9_rad_not_each_scan_of_a_turn():
    """Mapped at every scan, each scan of a turn on the spot writes the walls again at the
    heading error it was matched with, and the map turns with the error; every 0.2 m or
    0.9 rad (the default) the map holds, and so does the estimate."""
    every, every_pso = drive_indoors(own_map_localizer(Config()),
                                     initial={"map_update_m": 0.0, "map_update_rad": 0.0})
    spaced, pso = drive_indoors(own_map_localizer(Config()))
    rms = {name: float(np.sqrt(np.mean(e ** 2))) for name, e in (("every", every),
                                                                  ("spaced", spaced))}
    print(f"every scan: {every_pso.localizer.mapper.scans} scans mapped, max "
          f"{every.max():.3f} m RMS {rms['every']:.3f} m; every 0.2 m or 0.9 rad: "
          f"{pso.localizer.mapper.scans} mapped, max {spaced.max():.3f} m RMS "
          f"{rms['spaced']:.3f} m")
    assert pso.localizer.mapper.scans < 0.3 * every_pso.localizer.mapper.scans
    assert rms["spaced"] < 0.7 * rms["every"] and spaced.max() < every.max()


def known_room_localizer(config: Config) -> ScanLocalizer:
    """The room's walls as map_server would give them, the localizer's prior map."""
    truth = room().occupancy(config.lidar_mapper.grid.resolution_m)
    prior = MapImage(np.where(truth.cells == 100, 100, 0).astype(np.int8),
                     truth.resolution_m, truth.origin_x, truth.origin_y)
    return ScanLocalizer(prior_localization_mapper(config.lidar_mapper, config.robot, prior),
                         config.pose_estimator.scan_matcher, prior=True)


def test_in_a_known_map_a_start_a_metre_and_0_3_rad_off_converges():
    """AMCL's job: the prior map (here the room as map_server would give it) is matched
    from a start given 1 m and 0.3 rad wrong with that uncertainty said (the first match
    searches the 3-sigma window); a map of its own, begun at the wrong pose, keeps the
    wrong frame."""
    config = Config()
    known = known_room_localizer(config)
    wrong = {"initial_x_m": -4.0 + 0.8, "initial_y_m": -1.0 - 0.6, "initial_psi_rad": 0.3,
             "initial_position_sigma_m": 1.0, "initial_psi_sigma_rad": 0.3}
    errors, pso = drive_indoors(known, duration_s=40.0, initial=wrong)
    own, _ = drive_indoors(own_map_localizer(config), duration_s=40.0, initial=wrong)
    settled = errors[5 * 50:]  # after 5 s
    print(f"start 1.0 m and 0.3 rad off: in the known map {errors.max():.3f} m at most, "
          f"{settled.max():.3f} m after 5 s ({known.figures()['matches_rejected']} of "
          f"{known.figures()['matches']} matches rejected); its own map keeps the wrong frame: "
          f"up to {own[5 * 50:].max():.2f} m after 5 s")
    assert settled.max() <= 0.1
    assert own[5 * 50:].max() > 0.5


def test_in_a_known_map_a_start_told_far_wrong_is_found_by_searching_the_whole_map():
    """The kidnapped robot: told it starts 7 m away and facing the other way, sure of it
    (0.1 m, 0.05 rad), the estimator's matches fail, it says lost, searches the whole
    prior map for the scan, tracks what it found while the scans keep fitting, and restarts
    there; without relocalization it stays lost."""
    wrong = {"initial_x_m": 3.0, "initial_y_m": 5.0, "initial_psi_rad": 2.5,
             "initial_position_sigma_m": 0.1, "initial_psi_sigma_rad": 0.05}
    errors, pso = drive_indoors(known_room_localizer(Config()), duration_s=20.0,
                                initial=wrong)
    states = [(round(s.stamp, 2), s.state, s.detail) for s in pso.statuses]
    print(f"start told 7.8 m and 2.5 rad off: {states}; "
          f"{pso.localizer.relocalize_s:.2f} s searching; error {errors[-1]:.3f} m at 20 s")
    assert [state for _, state, _ in states] == ["matching", "lost", "matching"]
    assert "relocalized" in states[2][2] and pso.relocalizations == 1
    # lost after 3 s, searched every 2 s (the first search, in the corner where the room
    # looks alike turned half round, may be refused as ambiguous), restarted after 0.5 rad
    # of the turn confirmed it
    assert states[2][0] <= 8.0
    assert errors[int(states[2][0] * 50) + 50:].max() < 0.1  # from a second after on
    stuck, unaided = drive_indoors(known_room_localizer(Config()), duration_s=20.0,
                                   initial={**wrong, "relocalize": False})
    assert stuck[-1] > 3.0 and unaided.relocalizations == 0


def test_a_lidar_that_sees_nothing_for_a_while_is_reported_lost_then_matching_again():
    errors, pso = drive_indoors(own_map_localizer(Config()), duration_s=40.0,
                                blind=(20.0, 30.0))
    states = [(round(s.stamp, 2), s.state) for s in pso.statuses]
    lost = [s for s in pso.statuses if s.state == "lost"]
    print(f"blind 20-30 s: {states}; {lost[0].detail}; error {errors[-1]:.3f} m at 40 s")
    assert [state for _, state in states] == ["matching", "lost", "matching"]
    assert states[1][0] == pytest.approx(23.0, abs=0.1)  # scan_lost_after_s after 20 s
    assert states[2][0] == pytest.approx(30.0, abs=0.15)
    assert "too_few_returns" in lost[0].detail and errors[-1] < 0.15


def test_a_corridor_match_moves_the_estimate_across_it_not_along_it():
    ekf = PoseEKF(PoseEstimatorParams(), Config().robot, (0.0, 0.0, 0.0))
    ekf.update_odometry(0.0, 0.0, 0.0)
    before = ekf.P[:3, :3].copy()
    # walls either side along x: y and the heading are seen, x is not
    information = np.diag([0.0, 1.0 / 0.02 ** 2, 1.0 / 0.005 ** 2])
    ekf.update_pose((0.5, 0.05, 0.01), information, np.zeros((3, 3)))
    assert ekf.x[0] == pytest.approx(0.0, abs=1e-9)  # along the corridor: unchanged
    assert ekf.P[0, 0] == pytest.approx(before[0, 0], rel=1e-6)
    assert ekf.x[1] == pytest.approx(0.05, abs=0.01) and ekf.P[1, 1] < 0.2 * before[1, 1]
    assert ekf.x[2] == pytest.approx(0.01, abs=0.002)
    assert ekf.update_pose((0.0, 0.0, 0.0), np.zeros((3, 3)), np.zeros((3, 3))) == \
        "pose_unobserved"
    assert ekf.update_pose((math.nan, 0.0, 0.0), information, np.zeros((3, 3))) == \
        "bad_pose_measurement"


def test_a_match_refined_with_the_prediction_counts_the_prediction_once():
    """The matcher's pose is the posterior of the prediction and the scan; the filter takes
    what the scan alone says, so fusing it with its own prediction gives that posterior,
    not one pulled back towards the odometry (whose drift would then leak in)."""
    def filter_with_a_gyro_held_heading():
        ekf = PoseEKF(PoseEstimatorParams(), Config().robot, (0.0, 0.0, 0.0))
        ekf.update_odometry(0.0, 0.0, 0.0)
        ekf.P[2, 2] = 0.01 ** 2  # as sure of the heading as the scan is
        return ekf

    ekf = filter_with_a_gyro_held_heading()
    prior = ekf.P[:3, :3].copy()
    predicted = (0.0, 0.0, 0.0)
    # a corridor along x: y and the heading seen, x not
    scan_information = np.diag([0.0, 1.0 / 0.03 ** 2, 1.0 / 0.01 ** 2])
    scan_says = np.array([0.0, 0.12, 0.04])
    prior_information = np.linalg.inv(prior)
    posterior = np.linalg.solve(prior_information + scan_information,
                                scan_information @ scan_says)
    measured, information = without_prior(tuple(posterior), predicted, scan_information,
                                          prior)
    np.testing.assert_allclose(information, scan_information)
    assert measured[1:] == pytest.approx(tuple(scan_says[1:]), abs=1e-9)
    assert measured[0] == pytest.approx(posterior[0], abs=1e-12)  # unobserved: untouched
    ekf.update_pose(measured, information, np.zeros((3, 3)))
    np.testing.assert_allclose(ekf.x[:3], posterior, atol=1e-6)
    # a direction the scan hardly knows (1e-4 of the prediction's information) is left out,
    # not amplified ten thousand times
    faint = np.diag([0.0, 1e-4 / prior[1, 1], 1.0 / 0.01 ** 2])
    measured, information = without_prior((0.0, 0.001, 0.02), predicted, faint, prior)
    assert information[1, 1] == 0.0 and measured[1] == pytest.approx(0.001)
    # the posterior fused as if it were the scan's own lags it by the prediction's share
    lagging = filter_with_a_gyro_held_heading()
    lagging.update_pose(tuple(posterior), scan_information, np.zeros((3, 3)))
    assert abs(lagging.x[2] - posterior[2]) > 0.3 * abs(posterior[2])


def test_spinning_on_the_spot_the_heading_does_not_lag_the_wheels():
    """Odometry speeds are an interval's means: they carry the filter across it (a heading
    a tick behind, 0.01 rad at 1 rad/s and 100 Hz, rotates what a scan matcher maps).
    The robot stood a second first, as it does once switched on: the gyro's bias is then
    known, and the turn's start is not taken for it."""
    ekf = PoseEKF(PoseEstimatorParams(), Config().robot, (0.0, 0.0, 0.0))
    dt, heading = 0.01, 0.0
    for k in range(100):
        ekf.update_odometry(k * dt - 1.0, 0.0, 0.0, 0.0)
    for k in range(201):  # 2 s at 100 Hz, spinning up at 4 rad/s^2 to 1 rad/s
        t0, t1 = max(0.0, (k - 1) * dt), k * dt
        turned = (min(t1, 0.25) ** 2 - min(t0, 0.25) ** 2) * 2.0 + max(0.0, t1 - max(t0, 0.25))
        heading += turned
        spin = turned / dt if k else 0.0  # the interval's mean, as cumulative travel gives
        ekf.update_odometry(t1, 0.0, spin, spin)
    assert heading == pytest.approx(1.875)
    assert ekf.x[2] == pytest.approx(heading, abs=2e-3)


@pytest.mark.parametrize("mode, lidar, matching", [
    ("auto", "sim", True), ("auto", "none", False), ("off", "sim", False), ("on", "sim", True)])
def test_scan_matching_auto_is_on_exactly_when_there_is_a_lidar(mode, lidar, matching):
    config = Config()
    config = dataclasses.replace(
        config, drivers=dataclasses.replace(config.drivers, lidar=lidar),
        pose_estimator=dataclasses.replace(config.pose_estimator, scan_matching=mode))
    assert (scan_localizer(config, RunContext()) is not None) == matching


def test_with_a_prior_map_the_estimator_matches_its_walls_and_never_writes_them(tmp_path):
    cells = np.zeros((40, 60), dtype=np.int8)
    cells[0, :] = cells[-1, :] = 100  # two walls, 1.95 m apart at 0.05 m
    cells[10:20, 30] = -1  # unknown: a wall too, as the static map takes it
    write_map_yaml(tmp_path / "m.yaml", cells, 0.05, -1.0, -1.0)
    config = Config()
    config = dataclasses.replace(config, static_map=dataclasses.replace(
        config.static_map, file=str(tmp_path / "m.yaml")))
    localizer = scan_localizer(config, RunContext())
    assert localizer.prior and localizer.field.has_walls
    grid = localizer.mapper.grid
    assert int(grid.occupied().sum()) == 2 * 60 + 10
    col, row = grid.to_cells(np.array([-1.0 + 0.025, 0.5 + 0.025]),
                             np.array([-1.0 + 0.025, -0.5 + 0.025]))
    assert grid.occupied()[int(row[0]), int(col[0])]  # the bottom wall's first cell
    assert grid.occupied()[int(row[1]), int(col[1])]  # the unknown block's first cell


def test_a_prior_map_is_never_written():
    config = Config()
    cells = np.zeros((40, 60), dtype=np.int8)
    cells[0, :] = 100
    prior = MapImage(cells, 0.05, -1.0, -1.0)
    localizer = ScanLocalizer(prior_localization_mapper(config.lidar_mapper, config.robot,
                                                        prior), prior=True)
    walls = localizer.mapper.grid.logodds.copy()
    scan = LaserScan(0.0, -1.5, 0.01, np.full(301, 1.5, dtype=np.float32), 0.1, 30.0)
    assert localizer.integrate(scan, (0.0, 0.0, 0.0)) == "prior_map"
    assert localizer.mapper.scans == 0
    assert np.array_equal(localizer.mapper.grid.logodds, walls)


def test_scan_matching_on_without_a_lidar_is_a_user_error():
    config = Config()
    config = dataclasses.replace(
        config, drivers=dataclasses.replace(config.drivers, lidar="none"),
        pose_estimator=dataclasses.replace(config.pose_estimator, scan_matching="on"))
    with pytest.raises(UserError, match="scan_matching is on but drivers.lidar is none"):
        scan_localizer(config, RunContext())


def test_relocalizing_real_scans_in_a_real_building(shared_data, tmp_path):
    """The Intel lab's map (as ``optctl map`` draws it from its log) and twenty of the
    log's scans spread along it, each searched for over the whole map from nothing: most
    are found where the log has them, and a scan that fits elsewhere at least as well is
    rare (the estimator still tracks an answer over the next scans before it restarts
    there)."""
    from optctl.app.commands import map_cmd
    from robot_io.formats.map_server import read_map_yaml

    log = shared_data / "carmen" / "intel-corrected.log.gz"
    scans = list(map_cmd.carmen_scans(str(log), argparse.Namespace(max_range=None), []))
    map_cmd.write_map_server(map_cmd.build_map(scans, 0.05).mapper, str(tmp_path / "intel.yaml"))
    config = Config()
    robot = dataclasses.replace(config.robot, lidar_mount=dataclasses.replace(
        config.robot.lidar_mount, x=0.0, y=0.0, yaw=0.0))  # the log gives the laser's poses
    localizer = ScanLocalizer(prior_localization_mapper(
        config.lidar_mapper, robot, read_map_yaml(tmp_path / "intel.yaml")),
        config.pose_estimator.scan_matcher, prior=True)
    right = wrong = 0
    for i in np.linspace(5, len(scans) - 5, 20).astype(int):
        scan, (x, y, theta) = scans[i]
        found = localizer.relocalize(scan)
        if found is not None:
            close = math.hypot(found.pose[0] - x, found.pose[1] - y) < 0.3 and \
                abs(math.remainder(found.pose[2] - theta, 2 * math.pi)) < 0.1
            right, wrong = right + close, wrong + (not close)
    print(f"Intel, 20 scans: {right} found right, {wrong} wrong, {20 - right - wrong} no "
          f"answer; {localizer.relocalize_s / 20:.2f} s a search")
    assert right >= 8 and wrong <= 1
