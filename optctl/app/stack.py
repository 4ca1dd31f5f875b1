"""The whole node graph of DESIGN.md §1 wired in one process and run to completion: drivers
(or the simulator), the registry's nodes, the run monitor, faults, recording, live view."""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import TextIO

from optctl.app.faults import FaultInjector, FaultParams
from optctl.app.live_view import FoxgloveView
from optctl.app.monitor import RunMonitor
from optctl.app.optimum import optimal_time_s
from optctl.app.registry import STACK_NODES, Config, RunContext, build_node, mission_of
from optctl.core.bus import Bus
from optctl.core.config import dump
from optctl.core.errors import UserError
from optctl.core.executors import RealTimeExecutor, SimExecutor
from optctl.core.node import Node
from optctl.core.output import table
from robot_io.drivers import backend_kind, build_drivers, simulate
from robot_io.recording import BagRecorder
from robot_io.sim.camera import SimCamera

# --------------------------------------------------------------------------- running


@dataclass
class StackOptions:
    seed: int = 0
    duration_s: float = 600.0
    realtime: bool = False
    record: str | None = None
    record_topics: tuple[str, ...] = ()  # regular expressions (BagRecorder include/exclude)
    record_exclude: tuple[str, ...] = ()
    record_compression: str = "zstd"
    record_full_maps: bool = False
    foxglove: bool = False
    foxglove_port: int = 8765
    distributed: bool = False
    progress: TextIO | None = None
    vision: bool = True
    epoch_s: float | None = None  # a time.time() shared by the processes of one run


@dataclass
class Stack:
    """A wired run: the executor with every node, the simulation and the observers."""

    executor: SimExecutor | RealTimeExecutor
    simulation: object
    monitor: RunMonitor
    nodes: dict[str, Node]
    closers: list[Callable[[], None]] = field(default_factory=list)
    outputs: list[str] = field(default_factory=list)

    def close(self) -> None:
        self.executor.close()
        for close in self.closers:
            close()


def run_context(goals: Sequence | None, simulation, simulated_time: bool) -> RunContext:
    """What the nodes learn from the run rather than the file: the mission (None: the goal
    publisher's section's) and, in a simulated world, the start the robot is set down at
    (as at a surveyed start: the pose estimator begins there unless its section gives an
    initial pose) and the world's datum (the map frame is the world's unless the config's
    ``datum`` says otherwise)."""
    mission = None if goals is None else mission_of(goals)
    if simulation is None:
        return RunContext(mission=mission, simulated_time=simulated_time)
    s = simulation.robot.state
    return RunContext(mission=mission, start=(s.x, s.y, s.psi),
                      world_datum=simulation.datum, simulated_time=simulated_time)


def wanted(name: str, config: Config, vision: bool = True) -> bool:
    """Whether a run has the stack node ``name``: the vision mapper with a camera, the
    prior map with a map file."""
    if name == "vision_mapper":
        return vision
    if name == "static_map":
        return bool(config.static_map.file)
    return True


def build_stack(config: Config, world, goals: Sequence, start, options: StackOptions,
                node_names: Sequence[str] = STACK_NODES, bus: Bus | None = None) -> Stack:
    kind = backend_kind(config.drivers)
    simulation = None
    if kind == "sim":
        simulation = simulate(config.drivers, config.robot, config.sim, world, options.seed,
                              start, datum=config.datum.point, goals=goals)
        drivers = simulation.nodes
    else:
        drivers = build_drivers(config.drivers, config.robot, config.sim, world, options.seed)
    bus = bus or Bus()
    realtime = options.realtime or kind == "hardware"
    run = run_context(goals, simulation, simulated_time=not realtime)
    executor = (RealTimeExecutor(bus=bus, epoch_s=options.epoch_s) if realtime
                else SimExecutor(bus=bus))
    monitor = RunMonitor(goal_count=len(goals)).attach(bus)
    stack = Stack(executor, simulation, monitor, {})
    for node in drivers:
        executor.add(node)
    # the camera runs wherever the simulator does (its mapper may be in another process)
    if simulation is not None and options.vision and config.drivers.camera == "sim":
        camera = replace(config.camera, rate_hz=config.sim.camera_rate_hz)
        executor.add(SimCamera(camera, config.robot, world, simulation.robot,
                               seed=options.seed))
    for name in STACK_NODES:
        if name in node_names and wanted(name, config, options.vision):
            stack.nodes[name] = executor.add(build_node(name, config, run))
    if simulation is not None:  # config.faults: injected around devices and topics
        inject_faults(config, stack, options.seed)
    if options.record:
        recorder = BagRecorder(options.record, include=options.record_topics,
                               exclude=options.record_exclude,
                               compression=options.record_compression,
                               full_maps=options.record_full_maps,
                               clock="wall" if realtime else "simulated",
                               config_yaml=dump(config)).attach(bus)
        stack.closers.append(recorder.close)
        stack.outputs.append(options.record)
    if options.foxglove:
        view = FoxgloveView(config.robot, port=options.foxglove_port).attach(bus)
        stack.closers.append(view.close)
    return stack


def inject_faults(config: Config, stack: Stack, seed: int) -> FaultInjector | None:
    """Add the faults ``config.faults`` enables to a built stack; nothing at all when every
    fault is off."""
    if config.faults == FaultParams():
        return None
    if stack.simulation is None:
        raise UserError("faults (config section 'faults') need the simulator")
    injector = FaultInjector(config.faults, config.robot, stack.simulation.datum,
                             stack.simulation, seed)
    if not injector.windows:
        return None
    return injector.attach(stack.executor, stack.nodes)


#: the nodes whose missed deadlines a user must hear of: they drive the robot
CONTROL_NODES = ("crawler", "speed_profiler", "steering", "collision_guard")


class Progress:
    """A live line on a terminal; otherwise a line every ``every_s`` simulated seconds."""

    def __init__(self, stream: TextIO | None, every_s: float = 10.0):
        self.stream = stream
        self.tty = bool(stream) and stream.isatty()
        self.every_s = every_s
        self._next = 0.0
        self._last_wall = 0.0

    def update(self, now: float, wall: float, monitor: RunMonitor,
               timing: dict | None = None) -> None:
        """``timing`` (the real-time executor's): name the control nodes that have missed
        deadlines, with how many."""
        if self.stream is None:
            return
        if self.tty and wall - self._last_wall < 0.1:
            return
        if not self.tty and now < self._next:
            return
        self._last_wall = wall
        self._next = now + self.every_s
        truth, goal = monitor.truth, monitor.current_goal
        distance = speed = float("nan")
        if truth is not None:
            speed = truth.speed
            if goal is not None:
                distance = min(math.hypot(g.x - truth.x, g.y - truth.y)
                               for g in goal.alternatives)
        rtf = now / wall if wall > 0 else float("inf")
        line = (f"t={now:7.1f} s  goal {monitor.reached + (0 if monitor.done else 1)}/"
                f"{monitor.goal_count}  to goal {distance:6.2f} m  speed {speed:5.2f} m/s  "
                f"planner {monitor.planner_state:<8}  rtf {rtf:6.1f}x")
        late = [f"{name} x{timing[name].overruns}" for name in CONTROL_NODES
                if timing and name in timing and timing[name].overruns]
        if late:
            line += "  late: " + ", ".join(late)
        self.stream.write(("\r" + line) if self.tty else line + "\n")
        self.stream.flush()

    def finish(self) -> None:
        if self.stream is not None and self.tty:
            self.stream.write("\n")
            self.stream.flush()


def summarize(stack: Stack, config: Config, sim_time_s: float, wall_s: float) -> dict:
    monitor = stack.monitor
    world = None if stack.simulation is None else stack.simulation.world
    ratio = None if world is None else monitor.optimal_time_ratio(
        lambda record: optimal_time_s(world, config, record.goal, record.start_pose,
                                      record.started_s))
    collisions = (None if stack.simulation is None
                  else max(monitor.collisions, stack.simulation.collisions))
    result, reason = monitor.result(sim_time_s, collisions)
    return {
        "goals": monitor.goal_count,
        "reached": monitor.reached,
        "collisions": collisions,
        "sim_time_s": round(sim_time_s, 3),
        "wall_time_s": round(wall_s, 3),
        "real_time_factor": round(sim_time_s / wall_s, 2) if wall_s > 0 else None,
        "max_lateral_error_m": round(monitor.max_lateral_error_m, 4),
        "max_tracking_error_m": round(monitor.max_tracking_error_m, 4),
        "max_estimate_error_m": round(monitor.max_estimate_error_m, 4),
        "rms_estimate_error_m": round(monitor.rms_estimate_error_m, 4),
        "replans": monitor.replans,
        "plans": monitor.plans,
        "optimal_time_ratio": None if ratio is None else round(ratio, 3),
        "fallbacks": monitor.fallbacks,
        "fallback_reasons": dict(monitor.fallback_reasons),
        "unreachable": monitor.gave_up or monitor.unreachable(sim_time_s),
        "partial_reported": monitor.planner_states.get("partial", 0) > 0,
        "planner_state": monitor.planner_state,
        "result": result,  # reached, unreachable, timeout or collision (the exit status)
        "reason": reason,
        "node_failures": dict(stack.executor.failures.counts),
        # where the computer's time went, busiest node first (this process's nodes)
        "node_cpu_s": dict(sorted(((name, round(cpu, 2)) for name, cpu in
                                   stack.executor.cpu_s.items()), key=lambda kv: -kv[1])),
        "outputs": list(stack.outputs),
        # on the wall clock: each periodic node's timing, and the MPC steps that solved
        # but took longer than the time budget as a whole (their commands were used)
        **({"timing": {name: timing.figures() for name, timing in
                       stack.executor.timing.items()},
            "mpc_late_solves": monitor.late_solves}
           if isinstance(stack.executor, RealTimeExecutor) else {}),
    }


def timing_text(timing: dict) -> str:
    """The real-time executor's per-node figures as a table, one node a row."""
    columns = ("nominal_ms", "period_p50_ms", "period_p99_ms", "overruns", "worst_late_ms")
    lines = [f"{'node':<18}" + "".join(f"{c:>15}" for c in columns)]
    for name, figures in timing.items():
        lines.append(f"{name:<18}" + "".join(f"{figures[c]:>15}" for c in columns))
    return "\n".join(lines)


def run_stack(config: Config, world, goals, start, options: StackOptions) -> dict:
    """Build the stack, run it until every goal is reached, a goal proves unreachable, or
    ``duration_s`` passes; return the summary (see :func:`summarize`)."""
    stack = build_stack(config, world, goals, start, options)
    progress = Progress(options.progress)
    wall0 = time.perf_counter()
    executor = stack.executor
    interrupted = None
    try:
        if isinstance(executor, SimExecutor):
            chunk = 0.5
            while executor.now < options.duration_s:
                executor.run_for(min(chunk, options.duration_s - executor.now),
                                 until=lambda: stack.monitor.finished(executor.now))
                progress.update(executor.now, time.perf_counter() - wall0, stack.monitor)
                if stack.monitor.finished(executor.now):
                    break
            sim_time = executor.now
        else:
            executor.start()
            while executor.now < options.duration_s:
                executor.run_for(min(0.2, options.duration_s - executor.now))
                progress.update(executor.now, time.perf_counter() - wall0, stack.monitor,
                                executor.timing)
                if stack.monitor.finished(executor.now):
                    break
            sim_time = executor.now
    except KeyboardInterrupt as interrupt:
        sim_time, interrupted = executor.now, interrupt
    finally:
        progress.finish()
        stack.close()
    summary = summarize(stack, config, sim_time, time.perf_counter() - wall0)
    if interrupted is not None:
        summary.update(result="interrupted", reason=f"interrupted at t={sim_time:.1f} s")
        raise RunInterrupted(summary) from interrupted
    return summary


class RunInterrupted(KeyboardInterrupt):
    """Ctrl-C or SIGTERM during a run, with the summary of what it did until then."""

    def __init__(self, summary: dict):
        super().__init__(summary["reason"])
        self.summary = summary


def summary_text(summary: dict) -> str:
    verdict = summary.get("reason") or (
        "all goals reached" if summary["reached"] == summary["goals"]
        else "stopped before reaching every goal")
    rows = {k: v for k, v in summary.items() if k not in ("outputs", "node_failures",
                                                           "reason", "timing",
                                                           "fallback_reasons",
                                                           "node_cpu_s")}
    text = table(rows, title=f"optctl run: {verdict}")
    if summary.get("node_cpu_s"):
        text += "\nCPU s by node: " + ", ".join(f"{k} {v:g}" for k, v in
                                                 summary["node_cpu_s"].items())
    if summary.get("timing"):
        text += "\n" + timing_text(summary["timing"])
    if summary.get("fallback_reasons"):
        text += "\nMPC fallbacks: " + ", ".join(f"{k} x{v}" for k, v in
                                                 summary["fallback_reasons"].items())
    if summary.get("node_failures"):
        text += "\nnode failures: " + ", ".join(f"{k} x{v}" for k, v in
                                                 summary["node_failures"].items())
    if summary.get("outputs"):
        text += "\nwrote: " + ", ".join(summary["outputs"])
    return text
