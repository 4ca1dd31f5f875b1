"""The runtime core: bus queues and latching, both executors, bit-identical seeded runs."""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import pytest

from optctl.app.registry import Config
from optctl.core.bus import Bus
from optctl.core.executors import PeriodTiming, RealTimeExecutor, SimExecutor
from optctl.core.messages import VelocityCommand
from optctl.core.node import Node
from robot_io.sim.simulation import build_simulation
from robot_io.sim.world import load_world


def run_real_time(nodes, seconds: float) -> RealTimeExecutor:
    """The nodes on a real-time executor for ``seconds``, then closed."""
    executor = RealTimeExecutor(nodes)
    try:
        executor.run_for(seconds)
    finally:
        executor.close()
    return executor


class Ticker(Node):
    def __init__(self, name="ticker", rate_hz=50.0):
        super().__init__(name, rate_hz)
        self.times: list[float] = []

    def step(self, now):
        self.times.append(now)


def test_50hz_node_gets_exactly_50_calls_per_simulated_second():
    ticker = Ticker()
    odd = Ticker("odd", rate_hz=75.0)
    executor = SimExecutor([ticker, odd])
    executor.run_until(1.0)
    assert len(ticker.times) == 50 and len(odd.times) == 75
    assert ticker.times[0] == 0.0 and ticker.times[-1] == pytest.approx(0.98)
    executor.run_until(2.0)  # end-exclusive: the activation at 1.0 s is stepped once
    assert len(ticker.times) == 100 and len(odd.times) == 150
    assert len(set(ticker.times)) == 100
    executor.run_for(10.0)
    assert len(ticker.times) == 600 and executor.steps["ticker"] == 600


def test_latched_topic_reaches_late_subscribers():
    class MapMaker(Node):
        def __init__(self):
            super().__init__("mapper", 1.0)
            self.out = self.advertise("cspace/test", tuple, latched=True)

        def step(self, now):
            self.out.publish(("map", now))

    bus = Bus()
    maker = MapMaker().bind(bus)
    maker.step(0.0)
    maker.step(1.0)
    late = bus.subscribe("cspace/test", depth=4)
    assert late.take() == [("map", 1.0)]  # only the last value, once
    seen = []
    bus.on("cspace/test", seen.append)
    assert seen == [("map", 1.0)]
    plain = bus.subscribe("cmd_vel")
    bus.publish("cmd_vel", 1)
    assert bus.subscribe("cmd_vel").take() == [] and plain.take() == [1]  # not latched


def test_keep_last_queue_drops_the_oldest():
    bus = Bus()
    sub = bus.subscribe("scan", depth=3)
    for k in range(5):
        bus.publish("scan", k)
    assert sub.dropped == 2 and sub.received == 5
    assert sub.take() == [2, 3, 4]
    assert sub.latest() == 4 and len(sub) == 0


class RandomDriver(Node):
    """A stand-in for the control chain: seeded random commands at 10 Hz."""

    def __init__(self, seed):
        super().__init__("driver", 10.0)
        self.rng = np.random.default_rng(seed)
        self.out = self.advertise("cmd_vel", VelocityCommand)

    def step(self, now):
        speed, spin = self.rng.uniform([0.0, -0.8], [0.9, 0.8])
        self.out.publish(VelocityCommand(now, float(speed), float(spin)))


def _plain(message):
    return tuple((f.name, v.tobytes() if isinstance(v, np.ndarray) else v)
                 for f in dataclasses.fields(message)
                 for v in [getattr(message, f.name)])


def _message_log(seed):
    sim = build_simulation(load_world("clutter"), Config().robot, Config().sim, seed=seed)
    executor = SimExecutor([RandomDriver(seed), *sim.nodes])
    log = []
    for topic in ("cmd_vel", "sim/ground_truth", "scan", "sonar_pings", "gps/fix",
                  "odom_raw"):
        executor.bus.on(topic, lambda m, topic=topic: log.append((topic, _plain(m))))
    executor.run_until(8.0)
    return log


def test_same_seed_gives_identical_message_logs():
    a, b, c = _message_log(3), _message_log(3), _message_log(4)
    topics = {topic for topic, _ in a}
    assert topics == {"cmd_vel", "sim/ground_truth", "scan", "sonar_pings", "gps/fix",
                      "odom_raw"}
    assert len(a) == 8 * (10 + 100 + 75 + 10 + 1 + 50)  # every node at its rate for 8 s
    assert a == b
    assert a != c


def test_real_time_executor_restarts_a_raising_node_and_runs_on():
    class Flaky(Node):
        def __init__(self):
            super().__init__("flaky", 100.0)
            self.calls = 0
            self.restarted = 0

        def step(self, now):
            self.calls += 1
            if self.calls == 3:
                raise RuntimeError("device glitch")

        def restart(self):
            self.restarted += 1

    flaky, steady = Flaky(), Ticker("steady", rate_hz=100.0)
    executor = run_real_time([flaky, steady], 0.4)
    assert executor.failures.counts == {"flaky": 1}
    assert "device glitch" in executor.failures.last_error["flaky"]
    assert executor.restarts["flaky"] == 1 and flaky.restarted == 1
    assert flaky.calls > 10  # it went on after the restart
    assert len(steady.times) > 20  # the other node never stopped


def test_an_interrupt_wrapped_by_a_library_stops_the_run_not_the_node():
    """numba turns a KeyboardInterrupt raised in its dispatcher into SystemError: the
    executor must still stop the run (Ctrl-C, SIGTERM) instead of counting a node failure."""

    class Wrapping(Node):
        def step(self, now):
            try:
                raise KeyboardInterrupt
            except KeyboardInterrupt as interrupt:
                raise SystemError("returned a result with an exception set") from interrupt

    executor = SimExecutor(bus=Bus())
    executor.add(Wrapping("wrapping", rate_hz=10.0))
    with pytest.raises(KeyboardInterrupt):
        executor.run_until(1.0)
    assert executor.failures.total == 0


def test_period_timing_counts_deadline_misses_and_lateness():
    timing = PeriodTiming(0.02)  # 50 Hz
    for k in range(100):  # on time, each step 5 ms, but step 50 takes 45 ms
        due = 0.02 * k
        start = due + (0.025 if k == 51 else 0.0)  # the step after it starts 25 ms late
        timing.started(start, due)
        timing.finished(start + (0.045 if k == 50 else 0.005), due)
    figures = timing.figures()
    assert figures["overruns"] == 2  # 50 ends 25 ms after 51 was due; 51 ends past 52
    assert figures["worst_late_ms"] == pytest.approx(25.0)
    assert figures["period_p50_ms"] == pytest.approx(20.0)
    assert figures["nominal_ms"] == 20.0 and figures["steps"] == 100


def test_real_time_executor_reports_each_periodic_node_s_timing():
    class Slow(Node):
        def __init__(self):
            super().__init__("slow", 50.0)
            self.calls = 0

        def step(self, now):
            self.calls += 1
            if self.calls % 10 == 0:
                time.sleep(0.05)  # 2.5 periods: a missed deadline

    slow, steady = Slow(), Ticker("steady", rate_hz=20.0)
    executor = run_real_time([slow, steady], 1.0)
    assert set(executor.timing) == {"slow", "steady"}
    slow_figures = executor.timing["slow"].figures()
    assert slow_figures["overruns"] >= 2 and slow_figures["worst_late_ms"] > 20.0
    assert executor.timing["steady"].figures()["period_p50_ms"] == pytest.approx(50.0, abs=5.0)
