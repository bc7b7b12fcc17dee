"""The lockstep simulator's start-up wait (regolith_sim.nodes.startup.GraphWait) over stand-ins for
its node, publishers and effort subscription: what counts as ready, and what the timeout reports."""

from __future__ import annotations

import threading
import time
import types

from regolith_sim.nodes.parameters import SimulatorConfig
from regolith_sim.nodes.startup import GraphWait


class _Endpoint:
    def __init__(self, topic: str, count: int = 0):
        self.topic_name, self.count = topic, count

    def get_subscription_count(self) -> int:
        return self.count

    get_publisher_count = get_subscription_count


class _Node:
    def __init__(self):
        self.publishers = {"/osc_command": 0}
        self.subscribers = {}  # topic -> node names

    def count_publishers(self, topic: str) -> int:
        return self.publishers.get(topic, 0)

    def get_subscriptions_info_by_topic(self, topic: str):
        return [types.SimpleNamespace(node_name=n) for n in self.subscribers.get(topic, ())]


def _graph(**config):
    node = _Node()
    clock, wrench = _Endpoint("/clock"), _Endpoint("/tool/wrench")
    state, effort = _Endpoint("/joint_states"), _Endpoint("/joint_effort_command")
    config = SimulatorConfig(**{"wait_for_controller": 0.3, **config})
    graph = GraphWait(node, config, state, effort, "/osc_command", clock, (wrench,))
    return node, state, effort, (clock, wrench), graph


def test_ready_needs_the_subscribers_and_a_controller_then_the_policy_and_the_recorder_when_asked():
    node, state, effort, (clock, wrench), graph = _graph(wait_for_subscribers=2)
    assert not graph.ready()
    state.count = 1
    effort.count = 1
    assert not graph.ready()  # one joint_states reader of two
    state.count = 2
    assert graph.ready()

    node, state, effort, (clock, wrench), graph = _graph(wait_for_policy=True, wait_for_recorder=True)
    state.count = effort.count = 1
    assert not graph.ready()  # no policy
    node.publishers["/osc_command"] = 1
    assert not graph.ready()  # no recorder
    clock.count = wrench.count = 1
    assert not graph.ready()  # read, but not by the recorder node yet
    assert graph.topics() == ["/clock", "/joint_effort_command", "/osc_command"]
    for topic in graph.topics()[:-1]:
        node.subscribers[topic] = ["recorder"]
    node.subscribers["/osc_command"] = ["someone_else"]
    assert not graph.ready()
    node.subscribers["/osc_command"].append("recorder")
    assert graph.ready()


def test_the_wait_reports_what_was_missing_at_the_timeout_and_nothing_when_stopped():
    node, state, effort, _, graph = _graph(wait_for_recorder=True)
    state.count = 1
    began = time.monotonic()
    missing = graph.wait(threading.Event(), lambda: True)
    assert 0.25 < time.monotonic() - began < 3.0
    assert missing.startswith("1 of 1 joint_states subscribers, 0 controller(s) and 0 policies matched "
                              "(recorder 'recorder' missing on: ['/clock', '/joint_effort_command']) within 0.3 s")
    stop = threading.Event()
    stop.set()
    assert graph.wait(stop, lambda: True) is None
    effort.count = 1
    node.subscribers.update({"/clock": ["recorder"], "/joint_effort_command": ["recorder"]})
    _, wrench = graph.recorded
    graph.recorded[0].count = wrench.count = 1
    assert graph.wait(threading.Event(), lambda: True) is None  # ready at once
