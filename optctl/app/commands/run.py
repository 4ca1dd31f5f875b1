"""``optctl run``: the whole node graph on a simulated world (or a robot), to completion.

Progress goes to stderr (a live line on a terminal, a line every 10 simulated seconds
otherwise); the summary and, with ``--json``, one JSON object go to stdout.
"""

from __future__ import annotations

import argparse
import math
import signal
import sys
import threading
from dataclasses import replace

from optctl.app.distributed import run_distributed
from optctl.app.kernels import announce_compilation
from optctl.app.registry import load_config
from optctl.app.stack import RunInterrupted, StackOptions, run_stack, summary_text
from optctl.core.errors import UserError
from optctl.core.messages import Goal
from optctl.core.output import emit
from robot_io.formats.movingai import read_scen
from robot_io.recording import interrupt_handler
from robot_io.sim.world import load_world


def _floats(text: str, name: str, counts: tuple[int, ...]) -> tuple[float, ...]:
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise UserError(f"{name} {text!r}: expected numbers separated by commas") from None
    if len(values) not in counts or not all(math.isfinite(v) for v in values):
        shape = " or ".join({2: "x,y", 3: "x,y,psi"}[c] for c in counts)
        raise UserError(f"{name} {text!r}: expected {shape} with finite numbers")
    return values


#: exit status of ``optctl run`` per summary ``result`` (2 is a user's mistake, 130 Ctrl-C)
EXIT_STATUS = {"reached": 0, "unreachable": 3, "timeout": 3, "collision": 4}

EXIT_HELP = """\
exit status (the summary's "result" and "reason" say which):
  0    every goal reached, no collision (result: reached)
  2    a mistake in the command or its files: one line on stderr, nothing run (a goal
       or start outside the simulated world or inside an obstacle is one)
  3    a goal not reached: unreachable (the planner found no way, or reported the goal
       off its map or blocked for planner.give_up_s) or timeout (--duration passed)
  4    the robot touched an obstacle (result: collision), whether or not it arrived
  130  interrupted (Ctrl-C, SIGTERM): the summary so far is printed all the same"""


def add_arguments(parser) -> None:
    parser.epilog = EXIT_HELP
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.add_argument("--world", help="a world: .yaml scene, MovingAI .map, PNG/PGM "
                        "occupancy image, or a shipped world's name (default: igvc). A "
                        ".map or image needs --resolution; its row 0 (the top) is north "
                        "(max y), column 0 is west, the bottom-left corner is at (0, 0); "
                        "image pixels darker than 128 (of 255) are occupied, as is every .map "
                        "cell but . G S")
    parser.add_argument("--map", metavar="FILE.yaml",
                        help="a prior map (map_server YAML, e.g. from `optctl map --out`): "
                        "planner, profiler and guard see its walls beside the live maps "
                        "(config: static_map.file)")
    parser.add_argument("--resolution", type=float,
                        help="metres per cell of a .map or image (not for a .yaml scene, "
                        "whose grid sets its own)")
    parser.add_argument("--goal", action="append", metavar="X,Y[,PSI]",
                        help="a goal (repeatable: a sequence); default: the world's goals")
    parser.add_argument("--start", metavar="X,Y,PSI", help="start pose (default: world's)")
    parser.add_argument("--scen", help="a MovingAI .scen file: start and goal from line K")
    parser.add_argument("--index", type=int, default=0, metavar="K",
                        help="which scenario of --scen (0-based, default 0)")
    parser.add_argument("--config", help="YAML configuration (see `optctl config`)")
    parser.add_argument("--seed", type=int, default=0, help="seed of every random draw")
    parser.add_argument("--duration", type=float, default=600.0,
                        help="give up after this many simulated seconds (default 600)")
    parser.add_argument("--realtime", action="store_true",
                        help="run on the wall clock, a thread per node")
    parser.add_argument("--record", metavar="BAG", help="record every topic to a rosbag2 "
                        "(MCAP) folder; maps as keyframes + tiles (see --full-maps)")
    parser.add_argument("--topics", nargs="+", metavar="REGEX", default=(),
                        help="with --record: only the topics one of these regular "
                        "expressions matches whole (slash optional: '/cspace/.*' or "
                        "'scan')")
    parser.add_argument("--exclude", nargs="+", metavar="REGEX", default=(),
                        help="with --record: leave out the topics these match whole")
    parser.add_argument("--compression", choices=("zstd", "lz4", "none"), default="zstd",
                        help="with --record: MCAP chunk compression (default zstd)")
    parser.add_argument("--full-maps", action="store_true",
                        help="with --record: every full C-space grid (2 Hz, ~1 MB each), "
                        "not the first grid and its update tiles")
    parser.add_argument("--foxglove", action="store_true",
                        help="serve a Foxglove WebSocket live view on 127.0.0.1 (its "
                        "ws:// address goes to stderr); without --realtime a simulated run "
                        "may end before a viewer connects")
    parser.add_argument("--foxglove-port", type=int, default=8765)
    parser.add_argument("--distributed", action="store_true",
                        help="run simulator+control and mapping+planning as two processes "
                        "over Zenoh on loopback")
    parser.add_argument("--quiet", action="store_true", help="no progress line")
    parser.add_argument("--json", action="store_true",
                        help="print the summary as one JSON object on the last line")


def mission_from_args(args, world):
    """(start, goals) from the options, falling back on the world's own."""
    start = _floats(args.start, "--start", (3,)) if args.start else None
    goals = None
    if args.goal:
        goals = []
        for text in args.goal:
            values = _floats(text, "--goal", (2, 3))
            goals.append(Goal(values[0], values[1], values[2] if len(values) == 3 else None))
    if args.scen:
        scenarios = read_scen(args.scen)
        if not 0 <= args.index < len(scenarios):
            raise UserError(f"--index {args.index}: {args.scen} has {len(scenarios)} "
                            "scenarios (0-based)")
        s = scenarios[args.index]
        if not world.has_grid:
            raise UserError("--scen needs a MovingAI --world with --resolution")
        (sx, gx), (sy, gy) = world.cell_to_world([s.start_col, s.goal_col],
                                                 [s.start_row, s.goal_row])
        if start is None:
            start = (float(sx), float(sy), math.atan2(gy - sy, gx - sx))
        if goals is None:
            goals = [Goal(float(gx), float(gy), None)]
    if goals is None:
        goals = list(world.goals)
    if not goals:
        raise UserError(f"world {world.name!r} has no goals: give one with --goal x,y[,psi]")
    return start, goals


def _interrupt_on_signals() -> dict:
    """SIGINT and SIGTERM both unwind through ``stack.close()`` (the bag is closed cleanly,
    never in the middle of a message) and exit with status 130; SIGINT is set explicitly
    because a shell may start a background job with it ignored. Returns the handlers to
    put back."""
    if threading.current_thread() is not threading.main_thread():
        return {}
    return {signum: signal.signal(signum, interrupt_handler)
            for signum in (signal.SIGINT, signal.SIGTERM)}


def main(args) -> int:
    if args.duration <= 0 or not math.isfinite(args.duration):
        raise UserError(f"--duration must be > 0 s, got {args.duration}")
    config = load_config(args.config)
    if args.map is not None:
        config = replace(config, static_map=replace(config.static_map, file=args.map))
    world = load_world(args.world, args.resolution, config.sim.map_unknown_solid)
    start, goals = mission_from_args(args, world)
    options = StackOptions(seed=args.seed, duration_s=args.duration, realtime=args.realtime,
                           record=args.record, record_topics=tuple(args.topics),
                           record_exclude=tuple(args.exclude),
                           record_compression=args.compression,
                           record_full_maps=args.full_maps, foxglove=args.foxglove,
                           foxglove_port=args.foxglove_port, distributed=args.distributed,
                           progress=None if args.quiet else sys.stderr)
    announce_compilation(options.progress)  # a cold numba cache: ~1 min before t=0
    previous = _interrupt_on_signals()
    try:
        run = run_distributed if options.distributed else run_stack
        summary = run(config, world, goals, start, options)
    except RunInterrupted as interrupted:  # say what the run did, then exit with 130
        emit(interrupted.summary, args.json, text=summary_text(interrupted.summary))
        raise
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)
    emit(summary, args.json, text=summary_text(summary))
    return EXIT_STATUS[summary["result"]]
