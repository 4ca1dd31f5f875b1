"""Nodes in their own processes, talking over Zenoh (``optctl node``, ``run --distributed``).

A process runs some nodes on the real-time executor plus one :class:`ZenohBridge` that
exports what they publish and imports what they need from elsewhere, so the nodes are the
same ones as in a single process. Every process of a run shares one wall-clock epoch so
stamps from different processes compare.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from dataclasses import replace

from optctl.app.monitor import MONITOR_TOPICS
from optctl.app.registry import STACK_NODES, Config, build_node
from optctl.app.stack import Progress, build_stack, run_context, summarize
from optctl.core.config import dump
from optctl.core.errors import UserError
from optctl.core.executors import RealTimeExecutor
from optctl.core.node import Node
from robot_io.drivers import simulate
from robot_io.sim.world import load_world
from robot_io.transport import ZenohBridge

#: the split of ``run --distributed``: simulator (camera included) + estimation + control
#: stay with the parent; mapping + planning go to a child process
CHILD_NODES = ("lidar_mapper", "sonar_mapper", "vision_mapper", "planner")


def bridge_topics(nodes: Sequence[Node], observed: Sequence[str] = ()
                  ) -> tuple[tuple[str, ...], tuple[str, ...], tuple[str, ...]]:
    """(export, import, latched) topics for a process running ``nodes``; ``observed``:
    topics something other than a node reads here (the run monitor), imported too unless
    produced here."""
    produced = {t for n in nodes for t in n.outputs}
    consumed = {t for n in nodes for t in n.inputs} | set(observed)
    latched = {t for n in nodes for t, out in n.outputs.items() if out.latched}
    imports = consumed - produced
    latched |= {t for t in imports if t.startswith("cspace/") or t in (
        "path_list", "pose_goal", "planner/status", "goal_publisher/status")}
    return tuple(sorted(produced)), tuple(sorted(imports)), tuple(sorted(latched))


def add_bridge(executor: RealTimeExecutor, config: Config, nodes: Sequence[Node],
               listen: tuple[str, ...] | None = None,
               connect: tuple[str, ...] | None = None, observed: Sequence[str] = ()):
    export, import_, latched = bridge_topics(nodes, observed)
    params = config.transport
    if listen is not None:
        params = replace(params, listen=listen)
    if connect is not None:
        params = replace(params, connect=connect)
    return executor.add(ZenohBridge(params, export, import_, latched=latched))


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def run_distributed(config: Config, world, goals, start, options) -> dict:
    """The simulated run split over two processes on loopback (see ``CHILD_NODES``)."""
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    epoch = time.time()
    local_names = tuple(n for n in STACK_NODES if n not in CHILD_NODES)
    local = replace(options, realtime=True, distributed=False, epoch_s=epoch)
    stack = build_stack(config, world, goals, start, local, node_names=local_names)
    executor = stack.executor
    # the run monitor reads the child's planner status (plans, state, gave_up) too
    bridge = add_bridge(executor, config, list(executor.nodes), listen=(endpoint,),
                        connect=(), observed=MONITOR_TOPICS)
    with tempfile.NamedTemporaryFile("w", suffix=".yaml", delete=False) as config_file:
        config_file.write(dump(config))
    child_cmd = [sys.executable, "-m", "optctl", "node", *CHILD_NODES, "--connect", endpoint,
                 "--listen", "none", "--epoch", repr(epoch), "--duration",
                 str(options.duration_s + 30), "--config", config_file.name]
    child = subprocess.Popen(child_cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                             stderr=subprocess.PIPE, text=True)
    progress = Progress(options.progress)
    wall0 = time.perf_counter()
    try:
        executor.start()
        while executor.now < options.duration_s:
            executor.run_for(0.2)
            progress.update(executor.now, time.perf_counter() - wall0, stack.monitor)
            if stack.monitor.finished(executor.now):
                break
            if child.poll() is not None:
                raise UserError("the mapping+planning process ended early: "
                                + (child.stderr.read().strip() or f"status {child.returncode}"))
        sim_time = executor.now
    finally:
        progress.finish()
        stack.close()
        if child.poll() is None:
            child.send_signal(signal.SIGINT)
            try:
                child.wait(timeout=5)
            except subprocess.TimeoutExpired:
                child.kill()
        os.unlink(config_file.name)
    summary = summarize(stack, config, sim_time, time.perf_counter() - wall0)
    summary["processes"] = 2
    summary["zenoh_endpoint"] = endpoint
    summary["zenoh_messages"] = {"sent": sum(bridge.sent.values()),
                                 "received": sum(bridge.received.values()),
                                 "sent_by_topic": dict(sorted(bridge.sent.items())),
                                 "received_by_topic": dict(sorted(bridge.received.items()))}
    return summary


def run_nodes(config: Config, names: Sequence[str], *, listen=None, connect=None,
              epoch_s: float | None = None, duration_s: float = float("inf"),
              world=None, seed: int = 0, stream=sys.stderr) -> dict:
    """``optctl node``: the named nodes (``sim`` is the simulator) in this process."""
    nodes: list[Node] = []
    simulation = None
    if "sim" in names:  # the nodes beside it learn its start and datum
        simulation = simulate(config.drivers, config.robot, config.sim,
                              world or load_world(None), seed, datum=config.datum.point)
    run = run_context(None, simulation, simulated_time=False)
    for name in names:
        if name == "sim":
            nodes += simulation.nodes
        elif name in STACK_NODES:
            nodes.append(build_node(name, config, run))
        else:
            raise UserError(f"unknown node {name!r} (nodes: sim, {', '.join(STACK_NODES)})")
    executor = RealTimeExecutor(epoch_s=epoch_s)
    for node in nodes:
        executor.add(node)
    bridge = add_bridge(executor, config, nodes, listen=listen, connect=connect)
    stop = {"now": False}

    def _stop(*_):
        stop["now"] = True

    signal.signal(signal.SIGINT, _stop)
    signal.signal(signal.SIGTERM, _stop)
    print(f"optctl node: running {', '.join(names)} (pid {os.getpid()}); exports "
          f"{len(bridge.exports)} topics, imports {len(bridge.imports)}", file=stream)
    executor.start()
    started = time.monotonic()
    try:
        while not stop["now"] and time.monotonic() - started < duration_s:
            time.sleep(0.1)
    finally:
        executor.close()
    return {"nodes": list(names), "sent": dict(bridge.sent), "received": dict(bridge.received),
            "node_failures": dict(executor.failures.counts),
            "tile_bytes": {t: list(v) for t, v in bridge.bytes_saved().items()}}
