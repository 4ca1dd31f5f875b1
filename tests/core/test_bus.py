"""The bus: typed ports, keep-last queues, latched topics, taps."""

from __future__ import annotations

import pytest

from optctl.core.bus import Bus, Subscription
from optctl.core.messages import SpeedNominal, Status, VelocityCommand
from optctl.core.node import Node


class Listener(Node):
    def __init__(self):
        super().__init__("listener", rate_hz=None)
        self.cmd_in = self.subscribe("cmd_vel", VelocityCommand, depth=4)
        self.status_out = self.advertise("listener/status", Status)

    def step(self, now):
        pass


def test_typed_port_rejects_and_counts_a_wrong_type():
    bus = Bus()
    node = Listener().bind(bus)
    good = VelocityCommand(0.0, 0.5, 0.0)
    bus.publish("cmd_vel", SpeedNominal(0.0, 1, 0.5))
    bus.publish("cmd_vel", "not a message")
    bus.publish("cmd_vel", good)
    assert node.cmd_in.take() == [good]
    assert node.cmd_in.latest() is good and node.cmd_in.received == 1
    assert node.cmd_in.rejected == 2 and node.rejected_inputs == {"cmd_vel": 2}


def test_a_rejected_message_does_not_wake_the_node():
    sub = Subscription("cmd_vel", VelocityCommand)
    woken = []
    sub.set_wake(lambda: woken.append(1))
    sub.deliver(Status(0.0, "x", "ok"))
    assert woken == [] and len(sub) == 0
    sub.deliver(VelocityCommand(0.0, 0.1, 0.0))
    assert woken == [1]


def test_output_refuses_to_publish_another_type():
    node = Listener().bind(Bus())
    with pytest.raises(TypeError, match="listener/status"):
        node.status_out.publish(VelocityCommand(0.0, 0.0, 0.0))
    node.status_out.publish(Status(0.0, "listener", "ok"))
    assert node.status_out.count == 1


def test_a_port_of_tuple_type_takes_any_of_them():
    bus = Bus()
    sub = bus.subscribe("mixed", (Status, VelocityCommand), depth=3)
    bus.publish("mixed", Status(0.0, "a", "ok"))
    bus.publish("mixed", VelocityCommand(0.0, 0.0, 0.0))
    bus.publish("mixed", 3)
    assert len(sub.take()) == 2 and sub.rejected == 1


def test_a_port_type_must_be_a_class():
    with pytest.raises(TypeError):
        Subscription("x", "VelocityCommand")


def test_keep_last_queue_drops_the_oldest_and_counts():
    bus = Bus()
    sub = bus.subscribe("n", int, depth=3)
    for k in range(5):
        bus.publish("n", k)
    assert sub.dropped == 2 and sub.take() == [2, 3, 4]
    assert sub.take() == [] and sub.latest() == 4


def test_latched_topic_reaches_a_late_subscriber_with_its_type_checked():
    bus = Bus()
    bus.declare_latched("map")
    bus.publish("map", "grid 1")
    bus.publish("map", "grid 2")
    late = bus.subscribe("map", str)
    assert late.take() == ["grid 2"]
    wrong = bus.subscribe("map", int)
    assert wrong.take() == [] and wrong.rejected == 1
    plain = bus.subscribe("cmd", int)
    bus.publish("cmd", 1)
    assert bus.subscribe("cmd", int).take() == [] and plain.take() == [1]


def test_tap_drops_and_alters_before_anyone_sees_the_message():
    bus = Bus()
    sub = bus.subscribe("n", int, depth=10)
    seen = []
    bus.tap(lambda topic, message: seen.append(message))
    bus.declare_latched("n")

    def tap(message):
        if message % 2:
            return None  # drop odd ones
        return message * 10

    remove = bus.add_tap("n", tap)
    for k in range(4):
        bus.publish("n", k)
    assert sub.take() == [0, 20] and seen == [0, 20] and bus.counts["n"] == 2
    assert bus.subscribe("n", int).take() == [20]  # the altered message is what latched
    bus.publish("n", 3, taps=False)  # a held-back message released past its tap
    assert sub.take() == [3]
    remove()
    bus.publish("n", 5)
    assert sub.take() == [5]


def test_taps_on_a_topic_run_in_order_and_leave_other_topics_alone():
    bus = Bus()
    a, b = bus.subscribe("a", int), bus.subscribe("b", int)
    bus.add_tap("a", lambda m: m + 1)
    bus.add_tap("a", lambda m: m * 2)
    bus.publish("a", 1)
    bus.publish("b", 1)
    assert a.take() == [4] and b.take() == [1]
