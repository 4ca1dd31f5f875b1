"""One YAML file, a section per node (as Nav2 does), validated on load against dataclasses.

Every value is checked against the schema in :mod:`optctl.params`: an unknown key, a wrong
type or an out-of-range value raises :class:`ConfigError` naming the key, the file and the
line, which the CLI prints as one line before it exits with status 2. Only YAML's safe
loader is used (:class:`SafeLoader`, which also reads YAML 1.2 numbers such as ``1e-4``).
Keys left out keep the shipped defaults (DESIGN.md §7).
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import re
import types
import typing
from pathlib import Path
from typing import Any

import yaml

from optctl.core.errors import UserError

#: keys that have moved: old dotted key -> its new dotted key. A file that still sets an old
#: key is refused with a message naming the new place (rather than "unknown key"); any
#: change that moves a key adds its line here.
MOVED_KEYS: dict[str, str] = {
    "planner.lethal_cost": "footprint.lethal_cost",
    "planner.unknown_is_free": "footprint.unknown_cost",
    "speed_profiler.blocked_cost": "footprint.lethal_cost",
    "speed_profiler.unknown_cost": "footprint.unknown_cost",
    # every physical fact once: the robot profile and the map frame's datum
    "sim.actuator_lag_s": "robot.actuator_lag_s",
    "steering.actuator_lag_s": "robot.actuator_lag_s",
    "collision_guard.actuator_lag_s": "robot.actuator_lag_s",
    "speed_profiler.authority_fraction": "robot.authority_fraction",
    "speed_profiler.max_following_error_m": "robot.max_following_error_m",
    "planner.behind_replan_m": "robot.max_following_error_m",
    "sim.gps.datum_latitude_deg": "datum.latitude_deg",
    "sim.gps.datum_longitude_deg": "datum.longitude_deg",
    "pose_estimator.datum_latitude_deg": "datum.latitude_deg",
    "pose_estimator.datum_longitude_deg": "datum.longitude_deg",
    "goal_publisher.datum_latitude_deg": "datum.latitude_deg",
    "goal_publisher.datum_longitude_deg": "datum.longitude_deg",
}


class SafeLoader(yaml.SafeLoader):
    """``yaml.SafeLoader`` (no tags beyond the safe ones) that also reads YAML 1.2 floats.

    PyYAML follows YAML 1.1, whose floats need a dot and a signed exponent, so ``1e-4``,
    ``1e9`` and ``2.5e3`` would be strings ("expected a number"). Every float YAML 1.1
    reads is read the same way; integers stay integers."""


#: YAML 1.2 floats that YAML 1.1's rule misses: an exponent without a dot or without a sign
#: (``1e-4``, ``1e9``, ``2.5e3``, ``1.E5``); checked after the 1.1 rule, never matches an int
_FLOAT_12 = re.compile(r"^[-+]?(?:[0-9][0-9_]*(?:\.[0-9_]*)?|\.[0-9_]+)[eE][-+]?[0-9]+$")
SafeLoader.add_implicit_resolver("tag:yaml.org,2002:float", _FLOAT_12,
                                 list("-+.0123456789"))

#: words YAML 1.1 reads as booleans and YAML 1.2 as strings (``scan_matching: off``)
YAML_11_BOOLEAN_WORDS = frozenset({"on", "off", "yes", "no", "y", "n"})


class ConfigError(UserError):
    """A configuration value the schema does not accept."""

    def __init__(self, key: str, message: str, file: str | None = None,
                 line: int | None = None):
        self.key = key
        self.file = file
        self.line = line
        where = ""
        if file is not None:
            where = f" ({file}" + (f", line {line}" if line is not None else "") + ")"
        super().__init__(f"config error: {key}: {message}{where}")


def param(default: Any = dataclasses.MISSING, *, lo: float | None = None,
          hi: float | None = None, choices: tuple | None = None, doc: str = "",
          open_lo: bool = False, default_factory: Any = dataclasses.MISSING) -> Any:
    """A schema field with its bounds; ``open_lo`` makes ``lo`` exclusive (a rate > 0)."""
    metadata = {"lo": lo, "hi": hi, "choices": choices, "doc": doc, "open_lo": open_lo}
    if default_factory is not dataclasses.MISSING:
        return dataclasses.field(default_factory=default_factory, metadata=metadata)
    if isinstance(default, list | dict):
        raise TypeError("use default_factory for mutable defaults")
    return dataclasses.field(default=default, metadata=metadata)


def _scalar(node: yaml.ScalarNode) -> Any:
    """The value of one scalar (safe tags only); a fresh constructor, so nothing is kept."""
    return yaml.constructor.SafeConstructor().construct_object(node, deep=True)


class _Reader:
    def __init__(self, file: str | None):
        self.file = file

    def scalar(self, node: yaml.Node, key: str) -> Any:
        """A scalar's value; a tag YAML's safe loader refuses (``!!python/...``, ``!foo``)
        or one that does not fit its text (``!!float x``) is a ConfigError."""
        if not isinstance(node, yaml.ScalarNode):
            raise self.error(key, "expected a single value, not a list or mapping", node)
        try:
            return _scalar(node)
        except (yaml.YAMLError, ValueError, TypeError, OverflowError) as problem:
            reason = getattr(problem, "problem", None) or str(problem)
            raise self.error(key, f"cannot read the value: {reason}", node) from None

    def error(self, key: str, message: str, node: yaml.Node | None) -> ConfigError:
        line = node.start_mark.line + 1 if node is not None else None
        return ConfigError(key, message, self.file, line)

    def build(self, cls: type, node: yaml.Node | None, key: str, base: Any = None) -> Any:
        """An instance of dataclass ``cls`` from a mapping node, on top of ``base``."""
        if node is not None and not isinstance(node, yaml.MappingNode):
            raise self.error(key or "<top>", "expected a mapping of keys to values", node)
        hints = typing.get_type_hints(cls)
        fields = {f.name: f for f in dataclasses.fields(cls)}
        values: dict[str, Any] = {}
        seen: set[str] = set()
        for key_node, value_node in (node.value if node is not None else []):
            name = self.scalar(key_node, key or "<top>")
            full = f"{key}.{name}" if key else str(name)
            if name not in fields:
                if full in MOVED_KEYS:
                    raise self.error(full, f"this key has moved to {MOVED_KEYS[full]}",
                                     key_node)
                raise self.error(full, _unknown_key(str(name), key, fields), key_node)
            if name in seen:
                raise self.error(full, "key given twice", key_node)
            seen.add(name)
            field = fields[name]
            current = getattr(base, name) if base is not None else None
            value = self.value(hints[name], value_node, full, current)
            self.check_bounds(field, value, full, value_node)
            values[name] = value
        try:
            if base is not None:
                return dataclasses.replace(base, **values)
            return cls(**values)
        except (ValueError, TypeError) as problem:  # cross-field checks in __post_init__
            raise self.error(key or "<top>", str(problem), node) from None

    def value(self, hint: Any, node: yaml.Node, key: str, current: Any) -> Any:
        origin = typing.get_origin(hint)
        args = typing.get_args(hint)
        if origin in (typing.Union, types.UnionType):
            if isinstance(node, yaml.ScalarNode) and self.scalar(node, key) is None \
                    and type(None) in args:
                return None
            inner = [a for a in args if a is not type(None)]
            return self.value(inner[0], node, key, current)
        if dataclasses.is_dataclass(hint):
            return self.build(hint, node, key, current)
        if origin is tuple:
            if not isinstance(node, yaml.SequenceNode):
                raise self.error(key, "expected a list", node)
            if len(args) == 2 and args[1] is Ellipsis:
                item_hints = [args[0]] * len(node.value)
            else:
                if len(node.value) != len(args):
                    raise self.error(key, f"expected a list of {len(args)} values, "
                                          f"got {len(node.value)}", node)
                item_hints = list(args)
            return tuple(self.value(h, n, f"{key}[{i}]", None)
                         for i, (h, n) in enumerate(zip(item_hints, node.value, strict=True)))
        if not isinstance(node, yaml.ScalarNode):
            raise self.error(key, f"expected a single {hint.__name__}", node)
        raw = self.scalar(node, key)
        if hint is bool:
            if not isinstance(raw, bool):
                raise self.error(key, f"expected true or false, got {raw!r}", node)
            return raw
        if hint is int:
            if isinstance(raw, bool) or not isinstance(raw, int):
                raise self.error(key, f"expected an integer, got {raw!r}", node)
            return raw
        if hint is float:
            if isinstance(raw, bool) or not isinstance(raw, int | float):
                raise self.error(key, f"expected a number, got {raw!r}", node)
            if not math.isfinite(raw):
                raise self.error(key, f"expected a finite number, got {raw!r}", node)
            return float(raw)
        if hint is str:
            if isinstance(raw, bool) and isinstance(node, yaml.ScalarNode) and \
                    node.value.lower() in YAML_11_BOOLEAN_WORDS:
                return node.value  # YAML 1.2: ``off`` is the string it reads as
            if not isinstance(raw, str):
                raise self.error(key, f"expected a string, got {raw!r}", node)
            return raw
        raise TypeError(f"schema type {hint!r} of {key} is not supported")  # a schema bug

    def check_bounds(self, field: dataclasses.Field, value: Any, key: str,
                     node: yaml.Node) -> None:
        meta = field.metadata
        items = value if isinstance(value, tuple) else (value,)
        for item in items:
            if isinstance(item, tuple):
                self.check_bounds(field, item, key, node)
                continue
            if meta.get("choices") is not None and item not in meta["choices"]:
                choices = ", ".join(map(str, meta["choices"]))
                raise self.error(key, f"must be one of {choices}, got {item!r}", node)
            if not isinstance(item, int | float) or isinstance(item, bool):
                continue
            lo, hi = meta.get("lo"), meta.get("hi")
            if lo is not None and (item <= lo if meta.get("open_lo") else item < lo):
                sign = ">" if meta.get("open_lo") else ">="
                raise self.error(key, f"must be {sign} {lo:g}, got {item:g}", node)
            if hi is not None and item > hi:
                raise self.error(key, f"must be <= {hi:g}, got {item:g}", node)


def _unknown_key(name: str, section: str, fields) -> str:
    """"unknown key", with the closest real key when one is near (a typo) or else them all."""
    close = difflib.get_close_matches(name, list(fields), n=1, cutoff=0.75)
    if close:
        return f"unknown key; did you mean {section + '.' if section else ''}{close[0]}?"
    return f"unknown key (known keys: {', '.join(sorted(fields))})"


def load_text(text: str, schema: type, file: str | None = None, base: Any = None) -> Any:
    """Validate YAML ``text`` against dataclass ``schema``; ``base`` supplies the defaults."""
    try:
        root = yaml.compose(text, Loader=SafeLoader)
    except yaml.YAMLError as problem:
        mark = getattr(problem, "problem_mark", None)
        line = mark.line + 1 if mark is not None else None
        reason = getattr(problem, "problem", None) or str(problem)
        raise ConfigError("<yaml>", f"not valid YAML: {reason}", file, line) from None
    except RecursionError:  # PyYAML's composer recurses once per nesting level
        raise ConfigError("<yaml>", "nested too deeply", file) from None
    reader = _Reader(file)
    if root is None or (isinstance(root, yaml.ScalarNode) and reader.scalar(root, "<top>")
                        is None):
        return base if base is not None else schema()
    return reader.build(schema, root, "", base)


def load_file(path: str | Path, schema: type, base: Any = None) -> Any:
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError("<file>", "file not found", str(path)) from None
    except (OSError, UnicodeDecodeError) as problem:
        raise ConfigError("<file>", f"cannot read: {problem}", str(path)) from None
    return load_text(text, schema, str(path), base)


def to_plain(value: Any) -> Any:
    """Dataclasses to dicts and tuples to lists, for ``yaml.safe_dump`` and ``--json``."""
    if dataclasses.is_dataclass(value):
        return {f.name: to_plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, tuple | list):
        return [to_plain(v) for v in value]
    return value


def dump(value: Any) -> str:
    return yaml.safe_dump(to_plain(value), sort_keys=False, default_flow_style=None)
