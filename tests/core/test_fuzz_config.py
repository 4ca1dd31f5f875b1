"""Fuzzed YAML: the configuration loader and the world scene loader.

Any text either loads into the schema dataclass (and dumps back to the same value) or
raises :class:`~optctl.config.ConfigError`, never a YAML constructor's or Python's own
error. The inputs are random text, YAML built from the schema's own keys with hostile
values (unsafe tags, aliases, NaN, huge numbers, wrong shapes), and mutations of the
shipped default configuration and world files.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from optctl.app.registry import Config
from optctl.core.config import ConfigError, dump, load_text
from robot_io.sim.scene import Scene, parse_scene

FUZZ = settings(max_examples=1000, deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.too_slow])
WORLDS = sorted((Path(__file__).resolve().parents[2] / "robot_io" / "sim" / "worlds")
                .glob("*.yaml"))
DEFAULTS = Config()
DEFAULT = dump(DEFAULTS).splitlines()


def _sections(lines: list[str]) -> list[list[str]]:
    """Top-level blocks (a node's section, a scene's walls): small inputs, fast examples."""
    blocks: list[list[str]] = []
    for line in lines:
        if line and not line[0].isspace() and not line.startswith("#"):
            blocks.append([])
        if blocks:
            blocks[-1].append(line)
    return blocks


CONFIG_SECTIONS = _sections(DEFAULT)
SCENE_SECTIONS = [block for world in WORLDS for block in _sections(world.read_text()
                                                                   .splitlines())]

KEYS = sorted({"robot", "sim", "planner", "transport", "footprint", "max_speed_mps",
               "listen", "mode", "lidar_mount", "x", "y", "yaw", "sonar_mounts",
               "tls_root_ca", "walls", "start", "end", "goals", "psi", "bounds", "name",
               "grid", "file", "dynamic", "disappear_s", "points", "velocity", "tile_size",
               "steering", "speed_profiler", "unknown_key"} | {line.split(":")[0].strip()
                                                               for line in DEFAULT})
VALUES = st.sampled_from([
    "1", "-1", "0", "1e400", "-1e400", ".nan", ".inf", "true", "null", "~", "[]", "{}",
    "[1, 2]", "[[1, 2], [3, 4], [5, 6]]", "!!python/object/apply:os.system [ls]",
    "!!python/name:builtins.eval", "!!int abc", "!!float x", "!!binary '@@'",
    "!!timestamp 2020-13-45", "!foo bar", "&a [*a]", "*undefined", "{? [1]: 2}",
    "{? {a: 1}: 2}", "'x'", "peer", "!!set {a}", "!!omap [a]", "0x1F", "0o17", "1_000",
    "2001-12-14", "{<<: {x: 1}}", "[" * 60 + "]" * 60, "9" * 400, "\"\\x00\"", "!!str 1",
    "|\n  block", "[1, [2, [3]]]", "{x: 1, x: 2}", "-", "? x"])


@st.composite
def schema_yaml(draw):
    """Nested mappings of real schema keys with hostile values."""
    lines = []
    for _ in range(draw(st.integers(1, 5))):
        depth = draw(st.integers(0, 2))
        lines.append("  " * depth + draw(st.sampled_from(KEYS)) + ": " + draw(VALUES))
    return "\n".join(lines)


@st.composite
def mutated(draw, sections: list[list[str]]):
    """A section or two of a shipped file with some lines replaced, dropped, re-indented or
    duplicated."""
    out = [line for block in draw(st.lists(st.sampled_from(sections), min_size=1,
                                           max_size=2)) for line in block]
    for _ in range(draw(st.integers(1, 4))):
        i = draw(st.integers(0, len(out) - 1))
        action = draw(st.sampled_from(["value", "drop", "indent", "dup", "key"]))
        key = out[i].split(":")[0]
        if action == "value":
            out[i] = f"{key}: {draw(VALUES)}"
        elif action == "drop":
            del out[i]
        elif action == "indent":
            out[i] = " " * draw(st.integers(0, 5)) + out[i].lstrip()
        elif action == "dup":
            out.insert(i, out[i])
        else:
            out[i] = out[i].replace(key.strip(), draw(st.sampled_from(KEYS)), 1)
        if not out:
            break
    return "\n".join(out)


TEXT = st.text(alphabet=st.sampled_from(list("ab_:{}[],-!&*?|>'\"#%@ \n\t01.e+")),
               max_size=80)


def _load_config(text: str) -> None:
    try:
        config = load_text(text, Config, "fuzz.yaml", base=DEFAULTS)
    except ConfigError as problem:
        assert problem.key and str(problem).startswith("config error: ")
        return
    assert isinstance(config, Config)
    for field in dataclasses.fields(Config):  # what loads, dumps back the same
        section = getattr(config, field.name)
        if section != getattr(DEFAULTS, field.name):
            assert load_text(dump(section), type(section)) == section


def _load_scene(text: str) -> None:
    try:
        scene = parse_scene(text, "fuzz.yaml")
    except ConfigError as problem:
        assert problem.key
        return
    assert isinstance(scene, Scene)
    assert parse_scene(dump(scene)) == scene


@FUZZ
@given(st.one_of(st.text(max_size=80), TEXT))
def test_config_any_text(text):
    _load_config(text)


@FUZZ
@given(st.one_of(schema_yaml(), mutated(CONFIG_SECTIONS)))
def test_config_structured(text):
    _load_config(text)


@FUZZ
@given(st.one_of(TEXT, schema_yaml()))
def test_scene_any_text(text):
    _load_scene(text)


@FUZZ
@given(mutated(SCENE_SECTIONS))
def test_scene_mutated_worlds(text):
    _load_scene(text)
