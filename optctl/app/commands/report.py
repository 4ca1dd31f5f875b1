"""``optctl report BAG [--out PNG] [--config FILE] [--json]``: a picture of a recorded run.

Left: the last C-space map (the LIDAR's where recorded: its last full grid with every tile
recorded after it patched in), every planned path (lines green, arcs orange, spins as red
circles at their pivot), the driven trajectory (ground truth where recorded, else the
pose estimate) and the goals. Right: speed and spin against time with the profile's limits.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from optctl.app.registry import Config, load_config
from optctl.core import messages as m
from optctl.core.config import load_text
from optctl.core.messages import SegType
from optctl.core.output import FIGURE_SUFFIXES, emit, output_file, table
from planning.segments import sample
from robot_io.recording import UPDATES_SUFFIX, MapReplica, live_messages, recorded_config


def add_arguments(parser) -> None:
    parser.add_argument("bag", help="a rosbag2 folder written by `optctl run --record`")
    parser.add_argument("--out", help="PNG (or .svg, .pdf) to write (default: "
                        "BAG/report.png)")
    parser.add_argument("--config", help="YAML configuration whose limits to draw (default: "
                        "the configuration the run recorded in the bag)")
    parser.add_argument("--json", action="store_true")


def collect(bag: str) -> dict:
    """What the report draws, read once from the bag."""
    data: dict = {"grid": None, "paths": {}, "truth": [], "pose": [], "cmd": [], "goals": {},
                  "counts": {}}
    maps: dict[str, MapReplica] = {}  # the last full grid of each map, its tiles patched in
    for topic, stamp, message in live_messages(bag):
        data["counts"][topic] = data["counts"].get(topic, 0) + 1
        if isinstance(message, m.CSpaceGrid | m.CSpaceTile) and topic.startswith("cspace/"):
            maps.setdefault(topic.removesuffix(UPDATES_SUFFIX), MapReplica()).apply(message)
        elif isinstance(message, m.PathList):
            data["paths"][message.path_id] = message
        elif isinstance(message, m.GroundTruth):
            data["truth"].append((message.stamp, message.x, message.y))
        elif isinstance(message, m.PoseEstimate):
            data["pose"].append((message.stamp, message.x, message.y))
        elif isinstance(message, m.VelocityCommand) and topic == "cmd_vel":
            data["cmd"].append((stamp, message.speed, message.spin))
        elif isinstance(message, m.PoseGoal):
            data["goals"][message.goal_id] = message
    grids = {topic: replica.grid() for topic, replica in maps.items()
             if replica.base is not None}
    data["grid"] = grids["cspace/lidar"] if "cspace/lidar" in grids else next(
        iter(grids.values()), None)
    return data


def _frame(ax, data: dict, grid) -> None:
    """Zoom to what the run saw and drove (the map's known cells, the track, the goals)."""
    xs, ys = [], []
    if grid is not None and (grid.cells >= 0).any():
        rows, cols = np.nonzero(grid.cells >= 0)
        x, y = grid.cell_center(cols, rows)
        xs += [x.min(), x.max()]
        ys += [y.min(), y.max()]
    for _, x, y in data["truth"] or data["pose"]:
        xs.append(x)
        ys.append(y)
    for goal in data["goals"].values():
        xs += [g.x for g in goal.alternatives]
        ys += [g.y for g in goal.alternatives]
    if xs:
        ax.set_xlim(min(xs) - 2.0, max(xs) + 2.0)
        ax.set_ylim(min(ys) - 2.0, max(ys) + 2.0)


def draw(data: dict, profile, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(15, 7.5), constrained_layout=True)
    grid_spec = fig.add_gridspec(2, 2, width_ratios=(1.5, 1))
    ax = fig.add_subplot(grid_spec[:, 0])
    grid = data["grid"]
    if grid is not None:
        shown = np.where(grid.cells < 0, np.nan, grid.cells.astype(float))
        extent = (grid.origin_x, grid.origin_x + grid.width * grid.resolution_m,
                  grid.origin_y, grid.origin_y + grid.height * grid.resolution_m)
        ax.imshow(shown, origin="lower", extent=extent, cmap="Greys", vmin=0, vmax=100,
                  interpolation="nearest")
    drawn = set()
    for path in data["paths"].values():
        for seg in path.segments:
            kind = SegType(int(seg.seg_type))
            if kind == SegType.SPIN_IN_PLACE:
                ax.plot(seg.ref_x, seg.ref_y, "o", mfc="none", mec="red", ms=9,
                        label=None if "spin" in drawn else "spin in place")
                drawn.add("spin")
                continue
            pts = sample(seg, 0.05)
            name, color, style = {SegType.LINE: ("line", "tab:green", "-"),
                                  SegType.REVERSE_LINE: ("reverse line", "tab:purple", "--"),
                                  }.get(kind, ("arc", "tab:orange", "-"))
            ax.plot(pts[:, 0], pts[:, 1], style, lw=1.5, color=color,
                    label=None if name in drawn else f"planned {name}s")
            drawn.add(name)
    track = data["truth"] or data["pose"]
    if track:
        xy = np.array(track)
        ax.plot(xy[:, 1], xy[:, 2], "-", color="tab:blue", lw=1,
                label="driven (ground truth)" if data["truth"] else "driven (estimate)")
    for goal in data["goals"].values():
        for g in goal.alternatives:
            ax.plot(g.x, g.y, "*", color="gold", mec="k", ms=14,
                    label=None if "goal" in drawn else "goals")
            drawn.add("goal")
    _frame(ax, data, grid)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m] (east)")
    ax.set_ylabel("y [m] (north)")
    ax.set_title(f"{len(data['paths'])} plans, map "
                 f"{'from ' + (grid.source or 'C-space') if grid is not None else 'absent'}")
    ax.legend(loc="upper right", fontsize=8)
    ax_speed = fig.add_subplot(grid_spec[0, 1])
    ax_spin = fig.add_subplot(grid_spec[1, 1], sharex=ax_speed)
    if data["cmd"]:
        cmd = np.array(data["cmd"])
        ax_speed.plot(cmd[:, 0], cmd[:, 1], lw=1, label="speed command")
        ax_spin.plot(cmd[:, 0], cmd[:, 2], lw=1, color="tab:purple", label="spin command")
    for sign in (1, -1):
        ax_speed.axhline(sign * profile.max_speed_mps, color="r", ls="--", lw=0.8)
        ax_spin.axhline(sign * profile.max_spin_radps, color="r", ls="--", lw=0.8)
    ax_speed.set_ylabel("speed [m/s]")
    ax_spin.set_ylabel("spin [rad/s]")
    ax_spin.set_xlabel("time [s]")
    ax_speed.set_title("commands and limits (dashed)")
    for a in (ax_speed, ax_spin):
        a.grid(alpha=0.3)
        a.legend(loc="upper right", fontsize=8)
    fig.savefig(out, dpi=110)
    plt.close(fig)


def report_text(figures: dict) -> str:
    """The figures as a table, the message counts one ``topic  count`` line each (bus
    names, as ``optctl bag info`` lists them)."""
    text = table({k: v for k, v in figures.items() if k not in ("messages", "outputs")},
                 "optctl report")
    counts = figures["messages"]
    width = max((len(topic) for topic in counts), default=0)
    lines = [f"  {topic:<{width}}  {count}" for topic, count in sorted(counts.items())]
    text += f"\nmessages ({sum(counts.values())} on {len(counts)} topics):\n" + "\n".join(lines)
    return text + "\nwrote: " + ", ".join(figures["outputs"])


def run_limits(bag: str, config_file: str | None):
    """The robot whose limits to draw and where they come from: ``--config``, else the
    configuration the run recorded, else the defaults (a bag that records none)."""
    if config_file:
        return load_config(config_file).robot, config_file
    text = recorded_config(bag)
    if text is None:
        return Config().robot, "defaults (the bag records no configuration)"
    return load_text(text, Config, f"{bag} (recorded configuration)").robot, "the run"


def main(args) -> int:
    out = output_file(args.out, "--out", FIGURE_SUFFIXES) if args.out else \
        Path(args.bag) / "report.png"
    profile, limits_from = run_limits(args.bag, args.config)
    data = collect(args.bag)
    draw(data, profile, out)
    figures = {"bag": str(args.bag), "limits_from": limits_from, "plans": len(data["paths"]),
               "trajectory_points": len(data["truth"] or data["pose"]),
               "commands": len(data["cmd"]), "messages": data["counts"], "outputs": [str(out)]}
    emit(figures, args.json, text=report_text(figures))
    return 0
