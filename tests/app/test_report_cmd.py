"""``optctl report`` draws the limits the recorded run had, not the shipped defaults."""

from __future__ import annotations

from dataclasses import replace

from optctl.app.commands.report import run_limits
from optctl.app.registry import Config
from optctl.core.config import dump
from robot_io.recording import BagRecorder


def _bag(path, config: Config | None):
    BagRecorder(path, config_yaml=None if config is None else dump(config)).close()
    return str(path)


def test_the_limits_drawn_are_the_recorded_runs_own(tmp_path):
    fast = Config()
    fast = replace(fast, robot=replace(fast.robot, max_speed_mps=2.0, max_wheel_speed_mps=2.0,
                                          max_spin_radps=2.0))
    robot, source = run_limits(_bag(tmp_path / "run", fast), None)
    assert (robot.max_speed_mps, robot.max_spin_radps) == (2.0, 2.0)
    assert source == "the run"


def test_a_config_given_wins_and_a_bag_without_one_says_it_drew_the_defaults(tmp_path):
    given = tmp_path / "slow.yaml"
    given.write_text("robot: {max_speed_mps: 0.4}\n")
    robot, source = run_limits(_bag(tmp_path / "run", Config()), str(given))
    assert robot.max_speed_mps == 0.4 and source == str(given)
    robot, source = run_limits(_bag(tmp_path / "other", None), None)
    assert robot.max_speed_mps == Config().robot.max_speed_mps
    assert source.startswith("defaults")
