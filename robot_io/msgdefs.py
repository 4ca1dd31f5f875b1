"""``optctl_msgs`` from one source: the message dataclasses of :mod:`optctl.core.messages`.

Each custom ROS 2 message is derived from its dataclass's fields and type hints:

- a field ``stamp`` becomes ``std_msgs/Header header`` (frame id per message, below);
- ``float`` is float64, ``int`` int32, ``bool`` bool, ``str`` string; the wire widths of
  :mod:`optctl.core.messages` (``UInt32``, ``Float32``, ``Float32Array``) say otherwise;
- an ``IntEnum`` is uint8, with its members as constants;
- ``X | None`` is the value (0 when None) followed by a ``bool`` presence flag;
- ``tuple[X, ...]`` is a sequence ``X[]``; a nested message dataclass is
  ``optctl_msgs/X`` (or its standard type, for :data:`STANDARD` ones);
- two float fields may travel as one ``geometry_msgs/Point`` (``MsgSpec.points``).

:func:`msg_text` gives the ``.msg`` definition, :func:`wire_fields` the layout that
:mod:`robot_io.ros` converts by; the ``.msg`` files in ``robot_io/msg`` are written from
here for users' ROS tools (``python -m robot_io.msgdefs`` regenerates them, ``--check``
fails when one has drifted) and a test keeps them in step.
"""

from __future__ import annotations

import argparse
import dataclasses
import enum
import sys
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from optctl.core import messages as m

PACKAGE = "optctl_msgs"
MSG_DIR = Path(__file__).with_name("msg")

#: nested message classes that travel as a standard ROS type (their hand-written
#: conversion in :mod:`robot_io.ros`)
STANDARD: dict[type, str] = {m.CSpaceTile: "map_msgs/msg/OccupancyGridUpdate"}

_SCALARS = {float: "float64", int: "int32", bool: "bool", str: "string"}
_DTYPES = {"float32": np.float32, "float64": np.float64, "int8": np.int8, "uint8": np.uint8,
           "int32": np.int32, "uint32": np.uint32}


@dataclass(frozen=True)
class MsgSpec:
    """What a dataclass does not say about its ROS form: the header's frame, fields that
    travel together as a point, presence flags' names and comments for ROS users."""

    cls: type
    frame_id: str = "map"
    points: dict[str, tuple[str, str]] = field(default_factory=dict)
    flags: dict[str, str] = field(default_factory=dict)  # optional field -> flag name
    notes: dict[str, str] = field(default_factory=dict)  # field -> comment line above it

    @property
    def name(self) -> str:
        return self.cls.__name__

    @property
    def ros_type(self) -> str:
        return f"{PACKAGE}/msg/{self.name}"


_ALONG = "metres along lines and arcs, radians on spins"
SPECS: tuple[MsgSpec, ...] = (
    MsgSpec(m.PathSegment, points={"ref_point": ("ref_x", "ref_y")}, notes={
        "ref_point": "LINE, REVERSE_LINE: start point; ARC: circle centre; SPIN_IN_PLACE: "
                     "pivot (map frame, metres)",
        "init_tan_angle": "heading at the segment's start, rad, counter-clockwise from +x "
                          "(REVERSE_LINE: the body's, which moves the opposite way)",
        "length": _ALONG,
        "curvature": "1/radius on arcs (> 0 turns left), 0 on lines, +1/-1 direction on "
                     "spins"}),
    MsgSpec(m.PathList),
    MsgSpec(m.CrawlerState, notes={"lseg_des": _ALONG}),
    MsgSpec(m.SpeedNominal, notes={
        "speed": "m/s along lines and arcs, rad/s on spins",
        "preview": "the speed ahead, one sample every preview_dt_s from now"}),
    MsgSpec(m.Goal, flags={"psi": "has_heading"},
            notes={"psi": "heading in rad; ignored unless has_heading"}),
    MsgSpec(m.PoseGoal),
    MsgSpec(m.RawOdometry, frame_id="base_link"),
    MsgSpec(m.SonarPings, frame_id="base_link"),
    MsgSpec(m.GridTiles, notes={"reset": "the grid was resized or moved; cells outside the "
                                         "tiles are unknown (-1)"}),
)
SPEC_OF: dict[type, MsgSpec] = {s.cls: s for s in SPECS}


@dataclass(frozen=True)
class WireField:
    """One field of a custom message on the wire.

    ``kind``: header | point | optional | enum | scalar | array | seq | nested.
    ``names``: the dataclass fields it carries (two for a point, none for the flag).
    ``ros``: the ROS field type as a ``.msg`` writes it; ``item``: the element (or nested)
    class of a seq/nested field, the enum class of an enum, the dtype of an array.
    """

    kind: str
    ros_name: str
    ros: str
    names: tuple[str, ...]
    item: object = None
    flag: str = ""


def _msg_ref(cls: type) -> str:
    """``pkg/Name`` of a nested class as a ``.msg`` file refers to it."""
    full = STANDARD.get(cls) or SPEC_OF[cls].ros_type
    return full.replace("/msg/", "/")


def _split(hint):
    """(base type, wire annotation or None) of a type hint."""
    if typing.get_origin(hint) is typing.Annotated:
        base, *extra = typing.get_args(hint)
        return base, extra[0]
    return hint, None


def wire_fields(cls: type) -> tuple[WireField, ...]:
    """The wire layout of the custom message ``cls``, in field order."""
    spec = SPEC_OF[cls]
    hints = typing.get_type_hints(cls, include_extras=True)
    grouped = {f: point for point, pair in spec.points.items() for f in pair}
    out: list[WireField] = []
    for f in dataclasses.fields(cls):
        name = f.name
        base, wire = _split(hints[name])
        if name == "stamp":
            out.append(WireField("header", "header", "std_msgs/Header", (name,)))
            continue
        if name in grouped:
            point = grouped[name]
            if spec.points[point][0] == name:
                out.append(WireField("point", point, "geometry_msgs/Point",
                                     spec.points[point]))
            continue
        args = typing.get_args(base)
        origin = typing.get_origin(base)
        if origin in (typing.Union, types.UnionType) and type(None) in args:
            (inner,) = [a for a in args if a is not type(None)]
            inner, wire = _split(inner)
            out.append(WireField("optional", name, wire or _SCALARS[inner], (name,), inner,
                                 spec.flags.get(name, f"has_{name}")))
        elif isinstance(base, type) and issubclass(base, enum.IntEnum):
            out.append(WireField("enum", name, "uint8", (name,), base))
        elif origin is tuple:
            item, _ = _split(args[0])
            ros = _SCALARS.get(item) or _msg_ref(item)
            out.append(WireField("seq", name, ros + "[]", (name,), item))
        elif base is np.ndarray:
            if wire is None or not wire.endswith("[]"):
                raise TypeError(f"{cls.__name__}.{name}: an array needs a wire annotation")
            out.append(WireField("array", name, wire, (name,), _DTYPES[wire[:-2]]))
        elif dataclasses.is_dataclass(base):
            out.append(WireField("nested", name, _msg_ref(base), (name,), base))
        elif base in _SCALARS:
            out.append(WireField("scalar", name, wire or _SCALARS[base], (name,), base))
        else:
            raise TypeError(f"{cls.__name__}.{name}: no ROS field type for {base!r}")
    return tuple(out)


def _comment(text: str, width: int = 90) -> list[str]:
    words = text.replace("``", "").split()
    lines, line = [], "#"
    for word in words:
        if len(line) + 1 + len(word) > width and line != "#":
            lines.append(line)
            line = "#"
        line += " " + word
    if line != "#":
        lines.append(line)
    return lines


def msg_text(cls: type) -> str:
    """The ``.msg`` definition of the custom message ``cls``."""
    spec = SPEC_OF[cls]
    doc = (cls.__doc__ or "").strip().split("\n\n")[0]
    lines = _comment(doc)
    for wf in wire_fields(cls):
        if wf.kind == "enum":
            lines += [f"uint8 {member.name}={member.value}" for member in wf.item]
        note = spec.notes.get(wf.ros_name)
        if note:
            lines += _comment(note)
        lines.append(f"{wf.ros} {wf.ros_name}")
        if wf.kind == "optional":
            lines.append(f"bool {wf.flag}")
    return "\n".join(lines) + "\n"


def definitions() -> dict[str, str]:
    """``.msg`` file name -> text, for every custom message."""
    return {f"{spec.name}.msg": msg_text(spec.cls) for spec in SPECS}


def drift(directory: Path = MSG_DIR) -> list[str]:
    """The ``.msg`` files in ``directory`` that differ from (or lack) their generated text,
    and files there that no dataclass generates."""
    wanted = definitions()
    out = [name for name, text in wanted.items()
           if not (directory / name).is_file() or (directory / name).read_text() != text]
    out += sorted(p.name for p in directory.glob("*.msg") if p.name not in wanted)
    return out


def write(directory: Path = MSG_DIR) -> list[str]:
    """Write every generated ``.msg`` into ``directory``; the names written."""
    directory.mkdir(parents=True, exist_ok=True)
    written = []
    for name, text in definitions().items():
        path = directory / name
        if not path.is_file() or path.read_text() != text:
            path.write_text(text)
            written.append(name)
    return written


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m robot_io.msgdefs",
        description="Write robot_io/msg/*.msg from optctl's message dataclasses.")
    parser.add_argument("--check", action="store_true",
                        help="only report .msg files that differ (exit 1 if any)")
    parser.add_argument("--dir", type=Path, default=MSG_DIR)
    args = parser.parse_args(argv)
    if args.check:
        stale = drift(args.dir)
        for name in stale:
            print(f"{args.dir / name}: differs from its dataclass", file=sys.stderr)
        return 1 if stale else 0
    for name in write(args.dir):
        print(f"wrote {args.dir / name}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
