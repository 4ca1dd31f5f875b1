"""``optctl profile PATH [--plot FILE] [--json]``: time-optimal speed profile of a path.

PATH is a YAML segment list or a rosbag2 bag (its last ``/path_list`` message). Limits come
from the configuration (``--config``). Prints the traversal time of our profile, of toppra
alone and of the seed's simple ramp, where each limit is active, and how far the ramp breaks
the lateral-acceleration, spin and wheel limits. The YAML format is ``SEGMENT_FORMAT``
(``optctl profile --help`` prints it).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import yaml

from optctl.app.registry import load_config
from optctl.control.speed_plan import Limits, limit_violations, plan, ramp_plan, toppra_time_s
from optctl.core.config import SafeLoader
from optctl.core.errors import FormatError, UserError
from optctl.core.messages import SegType
from optctl.core.output import FIGURE_SUFFIXES, emit, output_file, table
from planning import segments as sg
from robot_io.recording import read_bag

LIMIT_KEYS = ("max_speed", "max_spin", "max_accel", "max_decel")
SEGMENT_FORMAT = """\
A segment list is a YAML file (lengths in metres, angles in radians):

    start: {x: 0.0, y: 0.0, psi: 0.0}          # optional, default the origin
    segments:                                  # each may add max_speed, max_spin,
      - {type: line, length: 3.0}              # max_accel, max_decel (else the robot's)
      - {type: arc, radius: 1.5, angle: 1.57}  # angle > 0 turns left (radians)
      - {type: spin, angle: -1.57}             # > 0 counter-clockwise
      - {type: reverse, length: 0.5}           # backwards, the heading kept
"""


def add_arguments(parser) -> None:
    parser.epilog = SEGMENT_FORMAT
    parser.formatter_class = argparse.RawDescriptionHelpFormatter  # keep the example's lines
    parser.add_argument("path", help="a YAML segment list (format below) or a rosbag2 bag "
                        "with /path_list")
    parser.add_argument("--config", help="a YAML configuration (robot limits)")
    parser.add_argument("--plot", metavar="FILE", help="write speed and spin plots (PNG, "
                        ".svg or .pdf); spin is signed, > 0 counter-clockwise")
    parser.add_argument("--json", action="store_true", help="print figures as JSON last")


def load_segments(path: str, robot):
    """Segments from a YAML list or the last path list in a bag."""
    p = Path(path)
    if p.is_dir() or p.suffix in (".mcap", ".db3"):
        last = None
        for _, _, message in read_bag(p if p.is_dir() else p.parent, topics=["path_list"]):
            last = message
        if last is None or not last.segments:
            raise UserError(f"{path}: no non-empty /path_list message in the bag")
        return tuple(last.segments)
    return _from_yaml(p, robot)


def _from_yaml(path: Path, robot):
    try:
        doc = yaml.load(path.read_text(encoding="utf-8"), Loader=SafeLoader)
    except FileNotFoundError:
        raise UserError(f"{path}: file not found") from None
    except yaml.YAMLError as problem:
        raise FormatError(f"not valid YAML: {problem}", str(path)) from None
    if not isinstance(doc, dict) or not isinstance(doc.get("segments"), list) \
            or not doc["segments"]:
        raise FormatError("expected a mapping with a non-empty 'segments' list", str(path))
    start = doc.get("start") or {}
    try:
        x, y, psi = (float(start.get(k, 0.0)) for k in ("x", "y", "psi"))
    except (TypeError, ValueError, AttributeError):
        raise FormatError("start needs numbers x, y, psi", str(path)) from None
    base = sg.SegmentLimits.from_profile(robot)
    out = []
    for i, item in enumerate(doc["segments"]):
        where = f"segment {i}"
        if not isinstance(item, dict) or item.get("type") not in ("line", "arc", "spin",
                                                                  "reverse"):
            raise FormatError(f"{where}: needs type line, arc, spin or reverse", str(path))
        try:
            lim = sg.SegmentLimits(*(float(item.get(k, getattr(base, k))) for k in LIMIT_KEYS))
            kind = item["type"]
            if kind == "line":
                seg = sg.line(x, y, psi, float(item["length"]), lim)
            elif kind == "reverse":
                seg = sg.reverse_line(x, y, psi, float(item["length"]), lim)
            elif kind == "arc":
                radius, angle = float(item["radius"]), float(item["angle"])
                if radius <= 0:
                    raise ValueError("radius must be > 0")
                seg = sg.arc(x, y, psi, (1 if angle >= 0 else -1) / radius,
                             abs(angle) * radius, lim)
            else:
                seg = sg.spin(x, y, psi, float(item["angle"]), lim)
        except KeyError as missing:
            raise FormatError(f"{where}: missing key {missing}", str(path)) from None
        except (TypeError, ValueError) as problem:
            raise FormatError(f"{where}: {problem}", str(path)) from None
        out.append(seg)
        x, y, psi = sg.end_pose(seg)
    return sg.validate(out)


def main(args) -> int:
    if args.plot:
        output_file(args.plot, "--plot", FIGURE_SUFFIXES)
    robot = load_config(args.config).robot
    segments = load_segments(args.path, robot)
    limits = Limits.from_robot(robot)
    ours = plan(segments, limits)
    ramp = ramp_plan(segments, limits)
    violations = limit_violations(segments, ramp, limits)
    figures = {
        "segments": len(segments),
        "time_s": ours.time_s(),
        "toppra_time_s": toppra_time_s(segments, limits),
        "ramp_time_s": ramp.time_s(),
        # fraction by which the simple ramp exceeds each limit (0: within it)
        "limit_violations_ramp": {k.removesuffix("_ratio"): max(v - 1.0, 0.0)
                                  for k, v in violations.items()},
    }
    lines = [table({k: v for k, v in figures.items() if k != "limit_violations_ramp"},
                   "speed profile")]
    lines.append("simple ramp exceeds (fraction over the limit): " + ", ".join(
        f"{k} {v:.3g}" for k, v in
        figures["limit_violations_ramp"].items()))
    lines.append("active limits (motion: from..to what):")
    for k, m in enumerate(ours.motions):
        unit = "rad" if m.is_spin else "m"
        spans = ", ".join(f"{a:.2f}..{b:.2f} {name}" for a, b, name in m.phases())
        lines.append(f"  {k} ({unit}, segments {m.first_segment}.."
                     f"{m.first_segment + m.segment_count - 1}): {spans}")
    if args.plot:
        _plot(args.plot, segments, ours, ramp, limits)
        lines.append(f"plot written to {args.plot}")
    emit(figures, args.json, text="\n".join(lines))
    return 0


def _plot(path: str, segments, ours, ramp, limits) -> None:
    """Speed and spin against path position (with their limits and the simple ramp) and
    against time. Spin is signed (> 0 counter-clockwise, REP-103): on lines and arcs it is
    curvature x speed, on spins the profile with the spin's direction; the spin limit is
    drawn on both sides."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_v, ax_w, ax_t) = plt.subplots(3, 1, figsize=(10, 9))
    offset, t0 = 0.0, 0.0
    first = True
    for m, r in zip(ours.motions, ramp.motions, strict=True):
        s = np.linspace(0.0, m.length, max(2, int(m.length / 0.005)))
        j = np.clip(np.searchsorted(m.knots, s, side="right") - 1, 0, m.segment_count - 1)
        segs = [segments[m.first_segment + k] for k in j]
        v, vr = m.speed_at(s), r.speed_at(s)
        x = offset + s
        if m.is_spin:
            turn = np.array([1.0 if g.curvature >= 0 else -1.0 for g in segs])
            spin, spin_r, speed, speed_r = turn * v, turn * vr, 0 * v, 0 * v
        else:
            kappa = np.array([g.curvature if g.seg_type == SegType.ARC else 0.0
                              for g in segs])
            spin, spin_r, speed, speed_r = kappa * v, kappa * vr, v, vr
            ax_v.plot(x, m.cap[j], ":", color="gray", label="speed cap" if first else None)
        spin_cap = np.array([min(g.max_spin, limits.max_spin_radps) for g in segs])
        ax_v.plot(x, speed, color="C0", label="ours" if first else None)
        ax_v.plot(x, speed_r, "--", color="C1", label="simple ramp" if first else None)
        ax_w.plot(x, spin, color="C0", label="ours" if first else None)
        ax_w.plot(x, spin_r, "--", color="C1", label="simple ramp" if first else None)
        ax_w.plot(x, spin_cap, ":", color="gray", label="spin limit" if first else None)
        ax_w.plot(x, -spin_cap, ":", color="gray")
        dt = np.diff(s) * 2 / np.maximum(v[1:] + v[:-1], 1e-9)
        t = t0 + np.concatenate([[0.0], np.cumsum(dt)])
        ax_t.plot(t, speed, color="C0", label="speed (m/s)" if first else None)
        ax_t.plot(t, spin, color="C2", label="spin (rad/s)" if first else None)
        offset += m.length
        t0 = float(t[-1])
        first = False
    ax_v.set_ylabel("speed (m/s)")
    ax_w.set_ylabel("spin (rad/s, > 0 left)")
    ax_w.set_xlabel("path position (m; radians on spins)")
    ax_t.set_xlabel("time (s)")
    ax_t.set_ylabel("speed, spin")
    for ax in (ax_v, ax_w, ax_t):
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
