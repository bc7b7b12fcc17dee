"""What the lockstep simulator waits for before its first physics step (parameter
wait_for_controller: at most that many wall seconds, then it starts anyway, with a warning).

Matched readers and writers (DDS-level), not just discovered ones: a message published before its
reader is matched is lost to it, and lockstep would wait for its answer. Waited for:
- wait_for_subscribers readers of joint_states and a writer of joint_effort_command (a controller);
- with wait_for_policy, a writer of osc_command (the simulator reads none: only a policy running);
- with wait_for_recorder, a reader of each recorded output, and the recorder node (recorder_node)
  subscribed to /clock, the effort commands (and the policy's commands): it subscribes to a topic
  only once it has discovered its writer, which can lag the simulator's own discovery of that
  writer by seconds (a CI bag lost its first 0.75 s of effort commands); without /clock it drops
  everything (no sim time yet).
"""

from __future__ import annotations

import threading
import time


class GraphWait:
    """node: the simulator; effort_sub: its effort commands (any object with topic_name and
    get_publisher_count); clock_pub and recorded: its publishers the recorder must read."""

    def __init__(self, node, config, state_pub, effort_sub, command_topic: str, clock_pub, recorded):
        self.node, self.config, self.state_pub, self.effort_sub = node, config, state_pub, effort_sub
        self.command_topic, self.recorded = command_topic, (clock_pub, *recorded)

    def topics(self) -> list[str]:
        """The topics the recorder must have subscribed to (wait_for_recorder)."""
        topics = [self.recorded[0].topic_name, self.effort_sub.topic_name]  # /clock, the effort commands
        return topics + [self.command_topic] if self.config.wait_for_policy else topics

    def recorder_listens(self, topic: str) -> bool:
        return any(info.node_name == self.config.recorder_node
                   for info in self.node.get_subscriptions_info_by_topic(topic))

    def ready(self) -> bool:
        c = self.config
        ready = (self.state_pub.get_subscription_count() >= c.wait_for_subscribers
                 and self.effort_sub.get_publisher_count() > 0
                 and (not c.wait_for_policy or self.node.count_publishers(self.command_topic) > 0))
        if ready and c.wait_for_recorder:
            ready = (all(pub.get_subscription_count() > 0 for pub in self.recorded)
                     and all(self.recorder_listens(topic) for topic in self.topics()))
        return ready

    def wait(self, stop: threading.Event, ok) -> str | None:
        """Until ready (None), stop or ok() false (None: nothing to warn of, unlike before 2026-12-25),
        or the timeout: then what was missing (matched readers of joint_states, as ready() counts
        them; discovered ones before 2026-12-25)."""
        deadline = time.monotonic() + self.config.wait_for_controller
        while time.monotonic() < deadline and not stop.is_set() and ok():
            if self.ready():
                return None
            time.sleep(0.05)
        if stop.is_set() or not ok():
            return None
        c = self.config
        recorder = (f"(recorder '{c.recorder_node}' missing on: "
                    f"{[t for t in self.topics() if not self.recorder_listens(t)]}) " if c.wait_for_recorder else "")
        return (f"{self.state_pub.get_subscription_count()} of {c.wait_for_subscribers} joint_states subscribers, "
                f"{self.effort_sub.get_publisher_count()} controller(s) and "
                f"{self.node.count_publishers(self.command_topic)} policies matched {recorder}"
                f"within {c.wait_for_controller} s; starting anyway")
