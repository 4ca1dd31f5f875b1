"""Configuration: every bad value is reported with key, file and line; exit status 2."""

from __future__ import annotations

import subprocess
import sys

import pytest

from optctl.app.cli import main
from optctl.app.registry import Config, load_config
from optctl.core.config import ConfigError, dump, load_text

BAD = [
    ("robot:\n  max_speed_mps: -1\n", "robot.max_speed_mps", 2, "must be > 0"),
    ("robot:\n  wheel_count: 4\n", "robot.wheel_count", 2, "unknown key"),
    ("sim:\n  lidar:\n    beams: many\n", "sim.lidar.beams", 3, "expected an integer"),
    ("steering:\n  controller: lqr\n", "steering.controller", 2, "must be one of"),
    ("lidar_mapper:\n  grid:\n    resolution_m: 50\n", "lidar_mapper.grid.resolution_m", 3,
     "must be <= 5"),
    ("robot:\n  max_speed_mps: .nan\n", "robot.max_speed_mps", 2, "finite"),
    ("planner: [1, 2]\n", "planner", 1, "expected a mapping"),
    ("robot:\n  footprint: [[0, 0], [1, 0]]\n", "robot", 2, "at least 3 corners"),
    ("robot:\n  max_speed_mps: 2.0\n  max_wheel_speed_mps: 1.0\n", "robot", 2,
     "max_wheel_speed_mps"),
    ("crawler:\n  rate_hz: 50\n  rate_hz: 60\n", "crawler.rate_hz", 3, "given twice"),
    ("robot: {\n", "<yaml>", 2, "not valid YAML"),
]


@pytest.mark.parametrize("text,key,line,words", BAD)
def test_bad_values_name_key_file_and_line(text, key, line, words):
    with pytest.raises(ConfigError) as caught:
        load_text(text, Config, "robot.yaml", base=Config())
    error = caught.value
    assert error.key == key
    assert error.line == line
    assert words in str(error)
    assert "robot.yaml" in str(error)


def test_defaults_round_trip_through_yaml():
    config = Config()
    assert load_text(dump(config), Config, "defaults.yaml", base=Config()) == config


def test_partial_file_overrides_only_its_keys(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text("robot:\n  max_speed_mps: 0.7\nsim:\n  lidar:\n    beams: 361\n")
    config = load_config(path)
    assert config.robot.max_speed_mps == 0.7
    assert config.sim.lidar.beams == 361
    assert config.robot.track_width_m == Config().robot.track_width_m
    assert config.sim.lidar.rate_hz == 75.0


def test_shipped_defaults_follow_design():
    """DESIGN.md §7: 0.565 m track, SICK LMS291 (181 beams, 180°, 75 Hz, 80 m), 0.05 m grid."""
    config = Config()
    assert config.robot.track_width_m == 0.565
    assert (config.sim.lidar.beams, config.sim.lidar.rate_hz, config.sim.lidar.range_max_m) \
        == (181, 75.0, 80.0)
    assert config.lidar_mapper.grid.resolution_m == 0.05
    assert config.robot.inscribed_radius_m == pytest.approx(0.3)


@pytest.mark.parametrize("text,key,line,words", BAD[:4])
def test_cli_exits_2_with_one_line_naming_the_key(tmp_path, capsys, text, key, line, words):
    path = tmp_path / "robot.yaml"
    path.write_text(text)
    assert main(["run", "--config", str(path), "--duration", "1"]) == 2
    err = capsys.readouterr().err
    assert key in err and f"line {line}" in err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1


def test_missing_config_file_is_a_user_error(tmp_path, capsys):
    assert main(["config", str(tmp_path / "absent.yaml")]) == 2
    assert "file not found" in capsys.readouterr().err


def test_console_script_prints_no_traceback(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text("goal_publisher:\n  tolerance_m: -3\n")
    done = subprocess.run([sys.executable, "-m", "optctl", "run", "--config", str(path)],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 2
    assert "goal_publisher.tolerance_m" in done.stderr and "Traceback" not in done.stderr


#: keys merged into one physical fact each, and where they live now
MERGED = [
    ("sim:\n  actuator_lag_s: 0.2\n", "sim.actuator_lag_s", "robot.actuator_lag_s"),
    ("collision_guard:\n  actuator_lag_s: 0.2\n", "collision_guard.actuator_lag_s",
     "robot.actuator_lag_s"),
    ("speed_profiler:\n  authority_fraction: 0.8\n", "speed_profiler.authority_fraction",
     "robot.authority_fraction"),
    ("speed_profiler:\n  max_following_error_m: 2\n", "speed_profiler.max_following_error_m",
     "robot.max_following_error_m"),
    ("planner:\n  behind_replan_m: 2\n", "planner.behind_replan_m",
     "robot.max_following_error_m"),
    ("sim:\n  gps:\n    datum_latitude_deg: 41\n", "sim.gps.datum_latitude_deg",
     "datum.latitude_deg"),
    ("pose_estimator:\n  datum_longitude_deg: -81\n", "pose_estimator.datum_longitude_deg",
     "datum.longitude_deg"),
    ("goal_publisher:\n  datum_latitude_deg: 41\n", "goal_publisher.datum_latitude_deg",
     "datum.latitude_deg"),
]


@pytest.mark.parametrize("text,old,new", MERGED)
def test_a_merged_key_names_its_new_place(text, old, new):
    with pytest.raises(ConfigError) as caught:
        load_text(text, Config, "robot.yaml", base=Config())
    assert caught.value.key == old and new in str(caught.value)


def test_steering_actuator_lag_names_the_robot_key_with_file_and_line(tmp_path, capsys):
    path = tmp_path / "old.yaml"
    path.write_text("steering:\n  rate_hz: 50\n  actuator_lag_s: 0.15\n")
    with pytest.raises(ConfigError) as caught:
        load_config(path)
    error = caught.value
    assert (error.key, error.file, error.line) == ("steering.actuator_lag_s", str(path), 3)
    assert "robot.actuator_lag_s" in str(error)
    assert main(["config", str(path)]) == 2
    err = capsys.readouterr().err
    assert "steering.actuator_lag_s" in err and "robot.actuator_lag_s" in err
    assert str(path) in err and "line 3" in err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1


def test_the_merged_keys_are_read_from_their_one_place(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text("robot:\n  actuator_lag_s: 0.2\n  max_following_error_m: 1.5\n"
                    "datum: {latitude_deg: 41.5, longitude_deg: -81.6}\n")
    config = load_config(path)
    assert config.robot.actuator_lag_s == 0.2 and config.robot.max_following_error_m == 1.5
    assert config.datum.point == (41.5, -81.6)
    assert Config().datum.point is None  # a real robot: the first fix


def test_a_datum_needs_both_coordinates():
    with pytest.raises(ConfigError) as caught:
        load_text("datum:\n  latitude_deg: 41.5\n", Config, "d.yaml", base=Config())
    assert caught.value.key == "datum" and "longitude_deg" in str(caught.value)


@pytest.mark.parametrize("text,value", [("1e-4", 1e-4), ("1E1", 10.0), ("2.5e0", 2.5),
                                        (".5", 0.5), ("+1e+0", 1.0), ("1.0e-1", 0.1)])
def test_yaml_1_2_numbers_are_numbers(text, value):
    config = load_text(f"robot:\n  max_accel_mps2: {text}\n", Config, base=Config())
    assert config.robot.max_accel_mps2 == value


def test_integers_stay_integers_and_words_stay_words():
    assert load_text("sim:\n  lidar:\n    beams: 361\n", Config, base=Config()).sim.lidar.beams \
        == 361
    with pytest.raises(ConfigError, match="expected a number, got '1e'"):
        load_text("robot:\n  max_accel_mps2: 1e\n", Config, base=Config())


@pytest.mark.parametrize("text", ["off", "on"])
def test_yaml_1_1_boolean_words_are_the_strings_yaml_1_2_reads(text):
    config = load_text(f"pose_estimator:\n  scan_matching: {text}\n", Config, base=Config())
    assert config.pose_estimator.scan_matching == text
    with pytest.raises(ConfigError, match="must be one of auto, on, off, got 'Off'"):
        load_text("pose_estimator:\n  scan_matching: Off\n", Config, base=Config())
    with pytest.raises(ConfigError, match="expected a string, got True"):
        load_text("pose_estimator:\n  scan_matching: true\n", Config, base=Config())


def test_unknown_key_near_a_real_one_says_did_you_mean():
    with pytest.raises(ConfigError) as caught:
        load_text("robot:\n  max_sped_mps: 1.0\n", Config, "r.yaml", base=Config())
    assert "robot.max_sped_mps: unknown key; did you mean robot.max_speed_mps?" \
        in str(caught.value)
    assert caught.value.line == 2


def test_a_moved_key_still_names_its_new_place():
    with pytest.raises(ConfigError, match="planner.lethal_cost: this key has moved to "
                                          "footprint.lethal_cost"):
        load_text("planner:\n  lethal_cost: 90\n", Config, base=Config())
