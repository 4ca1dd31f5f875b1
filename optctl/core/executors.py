"""Two executors that run the same nodes unchanged.

``SimExecutor``: one thread, a simulated clock in integer nanoseconds, each periodic node
stepped at ``round(k / rate)`` exactly (so a 50 Hz node gets exactly 50 steps per simulated
second), ties broken by the order the nodes were added, unless a node names its next step
(:meth:`Node.next_step_s`: a bag player steps at each recorded stamp); nodes without a rate
step whenever a message is waiting for them, right after the step that published it. Nothing
depends on the wall clock, so a given seed gives a bit-identical run.

``RealTimeExecutor``: a thread per node, the wall clock; periodic nodes on a drift-free
timer, message-driven nodes woken by the bus, blocking drivers called back to back. A node
that raises is logged with its name, restarted with a growing back-off, and the run goes on.
"""

from __future__ import annotations

import heapq
import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable

import numpy as np

from optctl.core.bus import Bus
from optctl.core.node import Node

log = logging.getLogger("optctl.executor")

NS = 1_000_000_000


class NodeFailures:
    """Counts exceptions per node and logs the first few of each, with the node's name."""

    LOGGED_PER_NODE = 3

    def __init__(self):
        self.counts: dict[str, int] = {}
        self.last_error: dict[str, str] = {}
        self._lock = threading.Lock()

    def record(self, node: Node, error: BaseException) -> int:
        """Count ``error``; an interrupt that a library wrapped on its way out of the node
        (numba turns one into SystemError) is the user's, not the node's: re-raised."""
        cause: BaseException | None = error
        while cause is not None:
            if isinstance(cause, KeyboardInterrupt):
                raise KeyboardInterrupt from error
            cause = cause.__cause__ or cause.__context__
        with self._lock:
            n = self.counts.get(node.name, 0) + 1
            self.counts[node.name] = n
            self.last_error[node.name] = f"{type(error).__name__}: {error}"
        if n <= self.LOGGED_PER_NODE:
            log.error("node %s raised %s: %s", node.name, type(error).__name__, error,
                      exc_info=error if n == 1 else None)
        return n

    @property
    def total(self) -> int:
        return sum(self.counts.values())


def timed_step(node: Node, now: float, cpu_s: dict[str, float]) -> None:
    """``node.step(now)``, its thread's CPU time added to ``cpu_s[node.name]`` (also when
    the step raises)."""
    cpu0 = time.thread_time()
    try:
        node.step(now)
    finally:
        cpu_s[node.name] += time.thread_time() - cpu0


class SimExecutor:
    """Deterministic simulated-time executor."""

    def __init__(self, nodes: Iterable[Node] = (), bus: Bus | None = None,
                 start_s: float = 0.0, raise_errors: bool = False):
        self.bus = bus or Bus()
        self.bus.clock = self.clock
        self._now_ns = int(round(start_s * NS))
        self._start_ns = self._now_ns
        self.nodes: list[Node] = []
        self._heap: list[tuple[int, int, int]] = []  # (time_ns, order, activation k)
        self._period_base: list[int] = []
        self._on_message: list[int] = []
        self._triggered: list[bool] = []
        self.steps: dict[str, int] = {}
        #: CPU seconds each node's steps took (its thread's CPU time: where time goes)
        self.cpu_s: dict[str, float] = {}
        self.failures = NodeFailures()
        self.raise_errors = raise_errors
        self._stop = False
        for node in nodes:
            self.add(node)

    def clock(self) -> float:
        return self._now_ns / NS

    @property
    def now(self) -> float:
        return self._now_ns / NS

    def add(self, node: Node) -> Node:
        order = len(self.nodes)
        self.nodes.append(node)
        self._triggered.append(False)
        self.steps[node.name] = 0
        self.cpu_s[node.name] = 0.0
        self._period_base.append(self._now_ns)
        if node.bus is None:
            node.bind(self.bus)
        if node.rate_hz is None:
            self._on_message.append(order)

            def wake(order=order):
                self._triggered[order] = True

            for sub in node.inputs.values():
                sub.set_wake(wake)
                if len(sub):
                    self._triggered[order] = True
        else:
            heapq.heappush(self._heap, (self._now_ns, order, 0))
        return node

    def stop(self) -> None:
        self._stop = True

    def _step(self, order: int) -> None:
        node = self.nodes[order]
        self.steps[node.name] += 1
        try:
            timed_step(node, self._now_ns / NS, self.cpu_s)
        except Exception as error:
            if self.raise_errors:
                raise
            self.failures.record(node, error)

    def _drain_messages(self) -> None:
        for _ in range(1000):  # bounded: a publish loop between on-message nodes is a bug
            ran = False
            for order in self._on_message:
                if self._triggered[order]:
                    self._triggered[order] = False
                    self._step(order)
                    ran = True
            if not ran:
                return
        raise RuntimeError("on-message nodes kept triggering each other at one instant")

    def _next_activation(self, order: int, t_ns: int, k: int) -> int | None:
        """The clock time of activation ``k + 1`` of a node stepped at ``t_ns``: on its
        rate's grid, or the time the node names (:meth:`Node.next_step_s`; None: none)."""
        node = self.nodes[order]
        due = node.next_step_s()
        if due is None:
            return self._period_base[order] + round((k + 1) * NS / node.rate_hz)
        if not math.isfinite(due):
            return None
        return max(t_ns, round(due * NS))

    def run_until(self, end_s: float, until: Callable[[], bool] | None = None) -> float:
        """Step everything due before ``end_s``, then set the clock to ``end_s``.

        Stops early when ``until()`` turns true or ``stop()`` is called. Activations at
        exactly ``end_s`` belong to the next call, so consecutive calls never step twice.
        """
        end_ns = int(round(end_s * NS))
        self._stop = False
        self._drain_messages()
        heap = self._heap
        while heap and heap[0][0] < end_ns and not self._stop:
            t_ns, order, k = heapq.heappop(heap)
            self._now_ns = t_ns
            self._step(order)
            self._drain_messages()
            next_ns = self._next_activation(order, t_ns, k)
            if next_ns is not None:
                heapq.heappush(heap, (next_ns, order, k + 1))
            if until is not None and until():
                return self.now
        if not self._stop:
            self._now_ns = max(self._now_ns, end_ns)
        return self.now

    def run_for(self, duration_s: float, until: Callable[[], bool] | None = None) -> float:
        return self.run_until(self.now + duration_s, until)

    def close(self) -> None:
        for node in self.nodes:
            try:
                node.close()
            except Exception as error:  # closing must reach every node
                self.failures.record(node, error)


class PeriodTiming:
    """How well one periodic node keeps its rate on the wall clock: the period between the
    starts of consecutive steps, the steps that ended after their next activation was due
    (overruns: deadline misses, the step was slow or its thread was not scheduled), and the
    worst lateness of a start against its activation. The percentiles are of the last
    ``KEPT`` periods (a robot runs for hours)."""

    KEPT = 100_000

    def __init__(self, period_s: float):
        self.period_s = period_s
        self.periods_s: deque[float] = deque(maxlen=self.KEPT)
        self.steps = 0
        self.overruns = 0
        self.worst_late_s = 0.0
        self._last_start: float | None = None

    def started(self, start_s: float, due_s: float) -> None:
        self.steps += 1
        if self._last_start is not None:
            self.periods_s.append(start_s - self._last_start)
        self._last_start = start_s
        self.worst_late_s = max(self.worst_late_s, start_s - due_s)

    def fell_behind(self, late_s: float) -> None:
        """The next activation is ``late_s`` overdue and is skipped, with any after it."""
        self.worst_late_s = max(self.worst_late_s, late_s)

    def finished(self, end_s: float, due_s: float) -> None:
        if end_s > due_s + self.period_s:
            self.overruns += 1

    def figures(self) -> dict:
        """``period_ms`` p50/p99 against ``nominal_ms``, ``overruns``, ``worst_late_ms``."""
        periods = np.asarray(self.periods_s) * 1e3
        p50, p99 = (np.percentile(periods, (50, 99)) if len(periods) else (math.nan,) * 2)
        return {"nominal_ms": round(self.period_s * 1e3, 2),
                "period_p50_ms": round(float(p50), 2), "period_p99_ms": round(float(p99), 2),
                "steps": self.steps,
                "overruns": self.overruns, "worst_late_ms": round(self.worst_late_s * 1e3, 2)}


class RealTimeExecutor:
    """Thread-per-node executor on the wall clock; ``timing`` holds each periodic node's
    :class:`PeriodTiming`."""

    BACKOFF_START_S = 0.05
    BACKOFF_MAX_S = 2.0

    def __init__(self, nodes: Iterable[Node] = (), bus: Bus | None = None,
                 epoch_s: float | None = None):
        """``epoch_s`` (a ``time.time()`` value) shares one clock between processes; by
        default the clock starts at zero now, on the monotonic clock."""
        self.bus = bus or Bus()
        self.bus.clock = self.clock
        self._wall = time.monotonic if epoch_s is None else time.time
        self._t0 = time.monotonic() if epoch_s is None else epoch_s
        self.nodes: list[Node] = []
        self._wakeups: dict[str, threading.Event] = {}
        self._threads: list[threading.Thread] = []
        self._stop = threading.Event()
        self.failures = NodeFailures()
        self.restarts: dict[str, int] = {}
        self.steps: dict[str, int] = {}
        self.cpu_s: dict[str, float] = {}  # as SimExecutor's (each node has its thread)
        self.timing: dict[str, PeriodTiming] = {}
        for node in nodes:
            self.add(node)

    def clock(self) -> float:
        return self._wall() - self._t0

    now = property(clock)

    def add(self, node: Node) -> Node:
        self.nodes.append(node)
        self.steps[node.name] = 0
        self.cpu_s[node.name] = 0.0
        self.restarts[node.name] = 0
        if node.rate_hz is not None and not node.blocking:
            self.timing[node.name] = PeriodTiming(1.0 / node.rate_hz)
        if node.bus is None:
            node.bind(self.bus)
        event = threading.Event()
        self._wakeups[node.name] = event
        if node.rate_hz is None and not node.blocking:
            for sub in node.inputs.values():
                sub.set_wake(event.set)
                if len(sub):
                    event.set()
        return node

    def _guarded_step(self, node: Node, backoff: list[float]) -> None:
        try:
            timed_step(node, self.clock(), self.cpu_s)
            self.steps[node.name] += 1
            backoff[0] = self.BACKOFF_START_S
        except Exception as error:
            self.failures.record(node, error)
            self._stop.wait(backoff[0])
            backoff[0] = min(2 * backoff[0], self.BACKOFF_MAX_S)
            self.restarts[node.name] += 1
            try:
                node.restart()
            except Exception as restart_error:
                self.failures.record(node, restart_error)

    def _loop(self, node: Node) -> None:
        backoff = [self.BACKOFF_START_S]
        wake = self._wakeups[node.name]
        stop = self._stop
        if node.blocking:
            while not stop.is_set():
                self._guarded_step(node, backoff)
        elif node.rate_hz is None:
            while not stop.is_set():
                if wake.wait(0.1):
                    wake.clear()
                    self._guarded_step(node, backoff)
        else:
            period = 1.0 / node.rate_hz
            timing = self.timing[node.name]
            start = self.clock()
            k = 0
            while not stop.is_set():
                due = start + k * period
                timing.started(self.clock(), due)
                self._guarded_step(node, backoff)
                timing.finished(self.clock(), due)
                k += 1
                delay = start + k * period - self.clock()
                if delay < -period:  # fell behind: skip missed activations, do not burst
                    timing.fell_behind(-delay)
                    k = int((self.clock() - start) / period) + 1
                    delay = start + k * period - self.clock()
                if delay > 0:
                    stop.wait(delay)

    def start(self) -> None:
        if self._wall is time.monotonic:  # no shared epoch: the clock starts with the run
            self._t0 = time.monotonic()
        for node in self.nodes:
            thread = threading.Thread(target=self._loop, args=(node,), name=node.name,
                                      daemon=True)
            self._threads.append(thread)
            thread.start()

    def run_for(self, duration_s: float, until: Callable[[], bool] | None = None,
                poll_s: float = 0.05) -> float:
        if not self._threads:
            self.start()
        end = self.clock() + duration_s
        while self.clock() < end and not self._stop.is_set():
            if until is not None and until():
                break
            time.sleep(min(poll_s, max(0.0, end - self.clock())))
        return self.clock()

    def stop(self) -> None:
        self._stop.set()
        for event in self._wakeups.values():
            event.set()
        for thread in self._threads:
            thread.join(timeout=2.0)

    def close(self) -> None:
        self.stop()
        for node in self.nodes:
            try:
                node.close()
            except Exception as error:
                self.failures.record(node, error)
