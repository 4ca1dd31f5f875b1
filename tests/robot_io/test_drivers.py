"""Backend selection from the config (robot_io.drivers) and the sample hardware config."""

from __future__ import annotations

import contextlib
import os
import tty
from pathlib import Path

import pytest

from optctl.app.registry import Config, load_config
from optctl.core.config import ConfigError, load_text
from optctl.core.errors import UserError
from optctl.core.executors import SimExecutor
from robot_io.driver_params import DriversParams
from robot_io.drivers import build_drivers, laser_log_format
from robot_io.gps import GpsSerialDriver
from robot_io.lidar_serial import LidarSerialDriver
from robot_io.replay import CarmenReplay, ImageReplay, NmeaReplay, UrgReplay

REPO = Path(__file__).resolve().parents[2]
EXAMPLE = REPO / "configs" / "hardware_example.yaml"


def _config(**drivers) -> Config:
    return Config(drivers=DriversParams(**drivers))


def _drivers(config: Config, world=None, seed: int = 0):
    return build_drivers(config.drivers, config.robot, config.sim, world, seed)


def test_hardware_example_is_valid_and_names_missing_devices():
    config = load_config(EXAMPLE)
    d = config.drivers
    assert (d.lidar, d.gps, d.odometry) == ("hardware",) * 3
    assert d.deadman_s == 0.25 and d.lidar_model == "LDROBOT-LD06"
    with pytest.raises(UserError, match="motor controller port .* does not exist"):
        _drivers(config)  # no RoboClaw on this machine: one clear line, no traceback


def test_drivers_section_is_checked_on_load():
    with pytest.raises(ConfigError, match="drivers.lidar: must be one of"):
        load_text("drivers: {lidar: velodyne}", Config, base=Config())
    with pytest.raises(ConfigError, match="drivers.deadman_s: must be >"):
        load_text("drivers: {deadman_s: 0}", Config, base=Config())


def test_hardware_lidar_and_gps_on_ptys():
    fds = [os.openpty() for _ in range(2)]
    try:
        for master, _ in fds:
            tty.setraw(master)
        names = [os.ttyname(slave) for _, slave in fds]
        config = _config(lidar="hardware", gps="hardware", odometry="none", sonar="none",
                         lidar_port=names[0], gps_port=names[1])
        nodes = _drivers(config)
        assert [type(n) for n in nodes] == [LidarSerialDriver, GpsSerialDriver]
        assert all(n.port.connected for n in nodes)
        for node in nodes:
            node.close()
    finally:
        for pair in fds:
            for fd in pair:
                with contextlib.suppress(OSError):
                    os.close(fd)


def test_urg_replay_from_config(shared_data):
    log = shared_data / "urg04lx" / "exp1.dat"
    config = _config(lidar="replay", odometry="replay", gps="none", sonar="none",
                     replay_log=str(log))
    nodes = _drivers(config)
    assert [type(n) for n in nodes] == [UrgReplay]
    executor = SimExecutor(nodes)
    executor.run_until(2.0)
    assert 19 <= executor.bus.counts["scan"] <= 21  # 10 Hz as recorded
    assert executor.bus.counts["odom_raw"] == executor.bus.counts["scan"]


def test_replay_picks_format_and_topics(shared_data):
    carmen = shared_data / "carmen" / "aces-corrected.log.gz"
    gps = shared_data / "gps_nmea" / "leaflet_nmealayer_dashcam" / "test.nmea"
    config = _config(lidar="replay", odometry="none", gps="replay", sonar="none",
                     camera="replay", replay_log=str(carmen), gps_log=str(gps),
                     camera_log=str(shared_data / "igvc" / "images"))
    nodes = _drivers(config)
    assert [type(n) for n in nodes] == [CarmenReplay, NmeaReplay, ImageReplay]
    assert {topic for _, topic, _ in nodes[0].records} == {"scan"}
    assert laser_log_format("run.clf") == "carmen"
    assert laser_log_format("whatever.txt", "urg04lx") == "urg04lx"
    with pytest.raises(UserError, match="replay_format"):
        laser_log_format("whatever.txt")


def test_kinds_are_not_mixed_and_sim_needs_a_world():
    with pytest.raises(UserError, match="cannot be mixed"):
        _drivers(_config(lidar="sim", odometry="hardware"))
    with pytest.raises(UserError, match="need a world"):
        _drivers(_config())
    assert _drivers(_config(lidar="none", gps="none", odometry="none",
                                 sonar="none")) == []


def test_sim_backends_come_from_the_simulator():
    from robot_io.sim.world import default_world

    nodes = _drivers(_config(gps="none", sonar="none"), default_world(), seed=1)
    names = [type(n).__name__ for n in nodes]
    assert names == ["SimRobot", "SimOdometry", "SimLidar"]
