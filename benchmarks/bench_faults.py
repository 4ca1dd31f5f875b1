"""Fault benchmark: seeded whole-stack runs on the shipped worlds with one injected fault
each (``config.faults``, :mod:`robot_io.sim.faults`), against fault-free runs (the peer).

Each run drives the whole stack (vision off: camera rendering is the costliest part of a
run and no fault here concerns it) from a world's start to its first goal, capped at
``--duration`` simulated seconds. Figures:

- ``collisions``: every contact of the footprint with the world, in every run (none are
  excused: pop-ups are placed where the best possible stop can avoid contact, see below);
- ``safe_stops``: runs in which the fault made the stack stop (the profiler's watchdog
  ``stale_*`` or its obstacle stop ``blocked``) and the robot touched nothing;
- ``goals_reached_after_recovery``: runs whose fault was injected and whose goal was
  reached afterwards;
- ``unhandled_exceptions``: node failures the executor caught that were not injected on
  purpose, plus any exception escaping a run;
- ``guard_reaction_ms`` (the worst; ``guard_reaction_median_ms``): for each pop-up that the
  collision guard had to brake for, the simulated time from the first scan after which
  the command steering asks for, rolled out from the true state by the guard's base
  model, meets the true barrel, to the guard's first cut of that speed (``guard_brakings``
  counts them; a pop-up the profiler brakes for early enough, from the map, never needs
  the guard). Simulated time counts the scheduling (a scan is judged when it arrives), not
  the computing.

A pop-up barrel appears on the path while the robot cruises, ahead of the footprint by
``gap = v * 0.5 s + 1.2 * v^2 / (2 * max_decel)`` at speed ``v``: closer than the
profiler's look-ahead (braking distance + margins), but a stop at full deceleration after
the stack's reaction time can avoid it. Closer than ``v^2 / (2 * max_decel)`` a contact
is unavoidable, so the benchmark does not place pop-ups there. Each pop-up's gap, braking
distance and actual stop are listed.

    python -m benchmarks.bench_faults [--json] [--runs 208] [--quick] [--duration 35]
                                      [--worlds igvc,room,clutter] [--workers 2]
                                      [--faults popup,...] [--seeds 37,63] [--record DIR]

``--seeds`` keeps only those runs of the plan (the same runs as in the full benchmark, so
a failing run is reproduced alone); ``--record DIR`` writes each run's bag to
``DIR/<seed>_<fault>_<world>`` for ``optctl report``.
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import sys
import time
import traceback
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace

from optctl.core.output import emit, table

#: fault type -> FaultParams fields (the node to raise cycles over NODES_TO_RAISE)
FAULTS: dict[str, dict] = {
    "none": {},
    "lidar_dropout": {"lidar_dropout_s": 1.0},
    "lidar_delay": {"lidar_delay_s": 0.3, "lidar_delay_window_s": 2.0},
    "scan_nan": {"scan_nan_s": 1.0, "scan_nan_fraction": 1.0},
    "pose_nan": {"pose_nan_s": 0.5},
    "odom_dropout": {"odom_dropout_s": 1.0},
    "gps_jump": {"gps_jump_m": 10.0, "gps_jump_s": 5.0},
    "gps_outage": {"gps_outage_s": 10.0},
    "wheel_slip": {"wheel_slip": 0.3, "wheel_slip_s": 3.0},
    "mpc_failure": {"mpc_failure_s": 2.0},
    "node_raise": {"raise_s": 2.0},
    "popup": {"popup_speed_mps": 0.8},
    "crossing": {"crossing_speed_mps": 1.0},
    # the reaction test: a barrel 1.2 m ahead of the footprint at full speed
    "popup_close": {"popup_speed_mps": 0.95, "popup_gap_m": 1.2},
    # a pop-up while the mappers are dead or stuck: only the guard's raw points show it
    "mapper_killed": {"mapper_killed_s": 8.0, "popup_speed_mps": 0.8},
    "map_frozen": {"map_frozen_s": 8.0, "popup_speed_mps": 0.8},
}
NODES_TO_RAISE = ("pose_estimator", "lidar_mapper", "planner", "crawler", "speed_profiler",
                  "steering")
#: world -> the goal of its runs (None: the world's first goal); short missions keep 200
#: runs inside 15 minutes on 2 cores. The 2 m corridor is left out by default: fault-free
#: runs there touch its walls on some seeds (see the report), which is not a fault's doing.
MISSIONS: dict[str, tuple[float, float] | None] = {
    "igvc": None, "room": None, "clutter": (12.5, 1.5), "corridor": (12.0, 1.0)}
WORLDS = ("igvc", "room", "clutter")
STOP_STATES = ("stale_", "blocked")


def plan_runs(runs: int, worlds=WORLDS,
              types=tuple(FAULTS)) -> list[tuple[int, str, str, str]]:
    """(seed, fault type, world, node to raise) for ``runs`` runs, types and worlds mixed."""
    types = list(types)
    out = []
    for i in range(runs):
        kind = types[i % len(types)]
        k = i // len(types)
        world = worlds[(k + i) % len(worlds)]
        node = NODES_TO_RAISE[k % len(NODES_TO_RAISE)] if kind == "node_raise" else ""
        out.append((i, kind, world, node))
    return out


def one_run(task: tuple[int, str, str, str], duration_s: float,
            record_dir: str | None = None) -> dict:
    """One seeded run; never raises (an escaping exception is reported in the result)."""
    seed, kind, world_name, node = task
    result = {"seed": seed, "fault": kind, "world": world_name, "node": node,
              "collisions": 0, "reached": False, "injected": 0, "stopped": False,
              "unhandled": 0, "events": [], "error": ""}
    try:
        from optctl.app.faults import FaultParams
        from optctl.app.registry import Config
        from optctl.app.stack import StackOptions, build_stack
        from optctl.core.messages import Goal
        from robot_io.sim.world import load_world

        world = load_world(world_name)
        fields = dict(FAULTS[kind], **({"raise_node": node} if node else {}))
        config = replace(Config(), faults=FaultParams(**fields))
        goal = MISSIONS[world_name]
        goal = world.goals[0] if goal is None else Goal(goal[0], goal[1], None)
        record = (None if record_dir is None
                  else os.path.join(record_dir, f"{seed}_{kind}_{world_name}"))
        stack = build_stack(config, world, [goal], None,
                            StackOptions(seed=seed, duration_s=duration_s, vision=False,
                                         record=record))
        executor = stack.executor
        injector = next((n for n in executor.nodes if n.name == "fault_injector"), None)
        onset = min((w.start_s for w in injector.windows.values()), default=math.inf) \
            if injector else math.inf
        stops = []

        def watch(status):
            if status.stamp >= onset and status.state.startswith(STOP_STATES):
                stops.append(status.stamp)

        executor.bus.on("speed_profiler/status", watch)
        monitor = stack.monitor
        wall = time.perf_counter()
        try:
            while executor.now < duration_s and not monitor.finished(executor.now):
                executor.run_for(min(0.5, duration_s - executor.now),
                                 until=lambda: monitor.finished(executor.now))
        finally:
            stack.close()
        injected = sum(injector.injected.values()) if injector else 0
        raised = injector.injected.get("node_raise", 0) if injector else 0
        first = (min((g.reached_s for g in monitor.goals.values() if g.reached_s), default=None))
        result.update(
            collisions=max(monitor.collisions, stack.simulation.collisions),
            reached=monitor.reached >= 1, injected=injected, stopped=bool(stops),
            reached_after=bool(injected) and first is not None and first >= onset,
            unhandled=executor.failures.total - raised, sim_s=executor.now,
            wall_s=time.perf_counter() - wall, fallbacks=monitor.fallbacks,
            events=injector.report() if injector else [])
    except Exception as error:  # noqa: BLE001 - an escaping exception is a figure here
        result.update(unhandled=result["unhandled"] + 1,
                      error="".join(traceback.format_exception_only(error)).strip())
    return result


def popup_rows(results: list[dict], config) -> list[dict]:
    """Each pop-up: speed, gap, braking distance, the profiler's look-ahead, the stop."""
    from optctl.control.speed_plan import Limits, braking_distance

    sp = config.speed_profiler
    limits = Limits.planned(config.robot)
    rows = []
    for r in results:
        for e in r["events"]:
            if e["kind"] != "popup":
                continue
            look = (braking_distance(e["speed_mps"], 0.0, limits.max_decel_mps2,
                                     limits.max_jerk_mps3)
                    + sp.obstacle_margin_m + sp.lookahead_extra_m)
            rows.append(dict(e, seed=r["seed"], world=r["world"], fault=r["fault"],
                             lookahead_m=round(look, 3)))
    return rows


def _m(value: float | None) -> str:
    return "-" if value is None else f"{value:.2f} m"


def summarize(results: list[dict]) -> dict:
    by_type: dict[str, dict] = {}
    for kind in FAULTS:
        rs = [r for r in results if r["fault"] == kind]
        if not rs:
            continue
        by_type[kind] = {
            "runs": len(rs),
            "triggered": sum(1 for r in rs if r["injected"] > 0),
            "collisions": sum(r["collisions"] for r in rs),
            "safe_stops": sum(1 for r in rs if r["stopped"] and r["collisions"] == 0),
            "reached": sum(1 for r in rs if r["reached"]),
            "reached_after_recovery": sum(1 for r in rs if r.get("reached_after")),
            "unhandled_exceptions": sum(r["unhandled"] for r in rs),
            "median_sim_s": round(statistics.median(r.get("sim_s", 0.0) for r in rs), 2),
        }
    return by_type


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--runs", type=int, default=208, help="seeded runs (default 208)")
    parser.add_argument("--quick", action="store_true", help="one run per fault type")
    parser.add_argument("--duration", type=float, default=35.0,
                        help="simulated seconds per run at most (default 35)")
    parser.add_argument("--worlds", default=",".join(WORLDS),
                        help=f"comma-separated, from {', '.join(MISSIONS)} "
                             f"(default {','.join(WORLDS)})")
    parser.add_argument("--faults", default=",".join(FAULTS),
                        help="comma-separated fault types (default: all, 'none' included)")
    parser.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1),
                        help="parallel processes (default 2)")
    parser.add_argument("--seeds", default="",
                        help="comma-separated: only these runs of the plan (default: all)")
    parser.add_argument("--record", metavar="DIR",
                        help="write each run's bag to DIR/<seed>_<fault>_<world>")
    args = parser.parse_args(argv)
    from optctl.app.registry import Config

    types = tuple(f for f in args.faults.split(",") if f)
    if set(types) - set(FAULTS) or not types:
        parser.error(f"--faults: choose from {', '.join(FAULTS)}")
    worlds = tuple(w for w in args.worlds.split(",") if w)
    unknown = set(worlds) - set(MISSIONS)
    if unknown or not worlds:
        parser.error(f"--worlds: unknown {', '.join(sorted(unknown)) or '(none given)'}")
    runs = len(types) if args.quick else args.runs
    tasks = plan_runs(runs, worlds, types)
    if args.seeds:
        try:
            seeds = {int(v) for v in args.seeds.split(",") if v.strip()}
        except ValueError:
            parser.error("--seeds: comma-separated integers")
        tasks = [t for t in tasks if t[0] in seeds]
        if not tasks:
            parser.error(f"--seeds: none of them is among the plan's {runs} runs")
    if args.record:
        os.makedirs(args.record, exist_ok=True)
    wall = time.perf_counter()
    results = []

    def progress(r: dict) -> None:  # one line per run on stderr, as runs finish
        results.append(r)
        print(f"[{len(results)}/{len(tasks)}] seed {r['seed']} {r['fault']} {r['world']} "
              f"{r['node']} collisions {r['collisions']} reached {r['reached']} "
              f"unhandled {r['unhandled']} {r['error']}", file=sys.stderr, flush=True)

    if args.workers > 1:
        with ProcessPoolExecutor(args.workers) as pool:
            for r in pool.map(one_run, tasks, [args.duration] * len(tasks),
                              [args.record] * len(tasks)):
                progress(r)
    else:
        for task in tasks:
            progress(one_run(task, args.duration, args.record))
    wall = time.perf_counter() - wall
    by_type = summarize(results)
    faulted = [r for r in results if r["fault"] != "none"]
    popups = popup_rows(results, Config())
    reactions = [p["reaction_ms"] for p in popups if p["reaction_ms"] is not None]
    figures = {
        "runs": len(results),
        "collisions": sum(r["collisions"] for r in results),
        "safe_stops": sum(1 for r in faulted if r["stopped"] and r["collisions"] == 0),
        "goals_reached_after_recovery": sum(1 for r in faulted if r.get("reached_after")),
        "unhandled_exceptions": sum(r["unhandled"] for r in results),
        "faults_triggered": sum(1 for r in faulted if r["injected"] > 0),
        "faulted_runs": len(faulted),
        "popups": len(popups),
        "popup_contacts": sum(1 for p in popups if p["contact"]),
        "popup_min_clearance_m": min((p["min_clearance_m"] for p in popups), default=None),
        # pop-ups the guard had to brake for (its rollout of the command in force met them)
        "guard_brakings": len(reactions),
        "guard_reaction_ms": max(reactions, default=None),
        "guard_reaction_median_ms": (round(statistics.median(reactions), 1) if reactions
                                     else None),
        "wall_time_s": round(wall, 1),
        "by_fault": by_type,
        "popup_stops": popups,
        "failed_runs": [{k: r[k] for k in ("seed", "fault", "world", "node", "collisions",
                                            "unhandled", "error")}
                        for r in results if r["collisions"] or r["unhandled"] or r["error"]],
    }
    cols = ("runs", "triggered", "collisions", "safe_stops", "reached",
            "reached_after_recovery", "unhandled_exceptions", "median_sim_s")
    lines = [f"{'fault':<14}" + "".join(f"{c[:12]:>13}" for c in cols)]
    for kind, row in by_type.items():
        lines.append(f"{kind:<14}" + "".join(f"{row[c]:>13}" for c in cols))
    pop = [f"pop-up seed {p['seed']:>3} {p['world']:<8} v {p['speed_mps']:.2f} m/s  gap "
           f"{p['gap_m']:.2f} m  braking {p['braking_m']:.2f} m  look-ahead "
           f"{p['lookahead_m']:.2f} m  stop {_m(p['stop_m'])}  "
           f"clearance {p['min_clearance_m']:.2f} m  guard reaction "
           f"{'-' if p['reaction_ms'] is None else format(p['reaction_ms'], '.1f') + ' ms'}"
           f"  ({p['fault']})" for p in popups]
    head = {k: v for k, v in figures.items() if not isinstance(v, dict | list)}
    text = "\n".join([table(head, title="bench_faults: seeded runs with injected faults "
                                        "(peer: fault 'none')"), "", *lines, "", *pop])
    if figures["failed_runs"]:
        text += "\nruns with collisions or unhandled exceptions:\n" + "\n".join(
            str(r) for r in figures["failed_runs"])
    emit(figures, args.json, text=text)
    return figures


if __name__ == "__main__":
    main()
