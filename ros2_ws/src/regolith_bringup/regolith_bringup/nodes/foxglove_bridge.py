"""Foxglove bridge node: the running graph served live to Foxglove (Open connection > Foxglove
WebSocket > ws://address:port, logged at start).

    ros2 run regolith_bringup foxglove_bridge [--ros-args -p port:=8765 -p topics:="['/joint_states']"]

Parameters: FoxgloveBridgeConfig (config/foxglove_bridge.yaml). Every topic chosen (all by default)
is advertised with its ROS 2 schema once it has a publisher (the graph polled every polling_interval)
and its messages are forwarded in the bytes they arrived in (raw subscriptions: no decoding on that
path; regolith_bringup.live). For the 3D panel the bridge adds /robot_description (the arm's URDF; its
package:// meshes served over the connection), /frames (the arm's frames from /joint_states, at most
tf_rate Hz and only while someone listens), /scene/tool and /scene/terrain (from /tool/geometry and
/terrain; regolith_bringup.scene).

Never a load on the lockstep graph: every streaming subscription is best effort (no writer waits for
it); the transient-local topics' are reliable (transient local, depth 1: their last message reaches
the bridge however late it comes; a best-effort reader was not sent it), so the simulator's wait at
an episode start for its episode, tool and terrain to be acknowledged counts this reader as any
other: DDS threads acknowledge without Python, in microseconds, and a bridge process stopped dead
costs that wait its limit (5 s a message). A client too slow for the messages loses its own oldest
ones, nobody else's.
"""

from __future__ import annotations

import logging
import os
import sys
import time

from foxglove.channels import FrameTransformsChannel, SceneUpdateChannel
from rclpy.expand_topic_name import expand_topic_name
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from regolith_bringup.bag import qos as bag_qos
from regolith_bringup.live import ForwardLog, LiveServer, PackageAssets
from regolith_bringup.nodes.parameters import FOXGLOVE_BRIDGE, FoxgloveBridgeConfig
from regolith_bringup.recording import TopicSelection, message_class, request_qos
from regolith_bringup.scene import (
    WORLD_FRAME,
    PandaFrames,
    frame_transforms,
    heights_grid,
    terrain_scene,
    tool_scene,
)
from regolith_contract import panda
from regolith_msgs.msg import Heightfield, ToolGeometry
from regolith_ros.parameters import declare_config
from regolith_ros.run import run_node

JOINT_STATES, TOOL_GEOMETRY, TERRAIN = "/joint_states", "/tool/geometry", "/terrain"  # what the scene is made of
ROBOT_DESCRIPTION, FRAMES, TOOL_SCENE, TERRAIN_SCENE = "/robot_description", "/frames", "/scene/tool", "/scene/terrain"
QUEUE_DEPTH = 10  # per-topic reader queue: a slow bridge drops, it never holds a writer back
BATCH_S = 0.02  # pause after a wait that took something (_spin): 5 messages of a 250 Hz topic, inside QUEUE_DEPTH


def stamp_ns(stamp) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec


class FoxgloveBridgeNode(Node):
    def __init__(self, name: str = "foxglove_bridge"):
        super().__init__(name, start_parameter_services=False)
        FOXGLOVE_BRIDGE.validate({n: p.value for n, p in self._parameter_overrides.items()})
        self.config = c = declare_config(self, FoxgloveBridgeConfig, FOXGLOVE_BRIDGE)
        expand = lambda topic: expand_topic_name(topic, self.get_name(), self.get_namespace())  # noqa: E731
        self.selection = TopicSelection([expand(t) for t in c.topics], exclude_regex=c.exclude_regex)
        self.frames = PandaFrames()
        self._inputs = {JOINT_STATES: self._on_joint_states, TOOL_GEOMETRY: self._on_tool, TERRAIN: self._on_terrain}
        self._seen: set[str] = set()  # topics subscribed to or skipped
        self._takers = []  # (subscription, message class, callback) for drain_all
        self.received = 0  # messages taken
        self._next_frames = 0.0  # time.monotonic() of the next /frames message allowed
        self.stopped = True  # False once close() found the server still waiting for a client
        self._newest_state: tuple[bytes, int] | None = None  # the last /joint_states taken, not yet framed
        log = self.get_logger()
        self._log_handler = ForwardLog(log.debug, log.info, log.warning, log.error)
        sdk_log = logging.getLogger("foxglove")  # the SDK logs through Python logging: into the node's log
        sdk_log.setLevel(logging.INFO)
        sdk_log.propagate = False
        sdk_log.addHandler(self._log_handler)
        assets = PackageAssets(panda.PACKAGE_URL, panda.description_dir(), warn=log.warning)
        try:
            self.live = LiveServer(c.address, c.port, backlog=c.backlog, assets=assets, clock=self._now_ns)
        except RuntimeError as err:  # the port taken, an address not of this host
            raise ValueError(f"cannot serve on {c.address}:{c.port}: {err}") from None
        self.url = f"ws://{c.address}:{self.live.port}"
        self.live.advertise(ROBOT_DESCRIPTION, "std_msgs/msg/String", latched=True)
        self.live.forward(ROBOT_DESCRIPTION, serialize_message(String(data=panda.arm_urdf(mesh_urls="package"))))
        self.live.typed(FRAMES, FrameTransformsChannel)
        self.live.typed(TOOL_SCENE, SceneUpdateChannel, latched=True)
        self.live.typed(TERRAIN_SCENE, SceneUpdateChannel, latched=True)
        self.discover()
        self.create_timer(c.polling_interval / 1000.0, self.discover)

    def _now_ns(self) -> int:
        """Log time: the node's clock (sim time with use_sim_time: 0 until the first /clock, and the
        first episode starts at 0, so no wall-clock fallback that would put 1.8e18 beside 1e9)."""
        return self.get_clock().now().nanoseconds

    def discover(self) -> None:
        for name, types in self.get_topic_names_and_types():
            wanted = self.selection.wanted(name)
            if name in self._seen or not (wanted or name in self._inputs):
                continue
            if len(types) != 1:
                self._skip(name, f"it has more than one type ({', '.join(types)})")
                continue
            publishers = self.get_publishers_info_by_topic(name)
            if publishers:  # only subscribers so far: no offered QoS to match; look again later
                self._subscribe(name, types[0], publishers, wanted)

    def _skip(self, name: str, why: str) -> None:
        self._seen.add(name)
        self.get_logger().warning(f"not serving '{name}': {why}")

    def _subscribe(self, name: str, type_name: str, publishers, forward: bool) -> None:
        try:
            msg_class = message_class(type_name)
        except (ImportError, AttributeError, ValueError) as err:
            return self._skip(name, f"cannot import its type '{type_name}' ({err})")
        request = request_qos(name, [bag_qos.profile_from_rclpy(p.qos_profile) for p in publishers])
        latched = request.transient_local
        if forward and not self.live.advertise(name, type_name, latched=latched):
            if name not in self._inputs:
                return self._skip(name, f"no installed definition of '{type_name}', or the bridge's own topic")
            forward = False
        # latched: reliable, as a best-effort reader was not sent the writer's history (tried)
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1 if latched else QUEUE_DEPTH,
                         reliability=ReliabilityPolicy.RELIABLE if latched and request.reliable
                         else ReliabilityPolicy.BEST_EFFORT,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)
        derive = self._inputs.get(name)

        def handle(data: bytes) -> None:
            self.received += 1
            now = self._now_ns()
            if forward:
                self.live.forward(name, data, now)
            if derive is not None:
                derive(data, now)

        def callback(data: bytes) -> None:
            handle(data)
            self.drain_all()  # the executor would take one message per topic per wait: take the rest now
            self._send_frames()

        sub = self.create_subscription(msg_class, name, callback, qos, raw=True)
        self._takers.append((sub, msg_class, handle))
        self._seen.add(name)
        self.get_logger().info(f"serving '{name}' ({type_name}{', latched' if latched else ''})"
                               if forward else f"reading '{name}' for the scene")

    def drain_all(self) -> None:
        """Handle everything queued on every subscription (as the recorder does)."""
        for sub, msg_class, handle in self._takers:
            with sub.handle:
                while (taken := sub.handle.take_message(msg_class, True)) is not None:
                    handle(taken[0])

    def _on_joint_states(self, data: bytes, now: int) -> None:
        self._newest_state = (data, now)  # the frames come from a batch's newest (_send_frames)

    def _send_frames(self) -> None:
        if self._newest_state is None or not self.live.has_sinks(FRAMES) or time.monotonic() < self._next_frames:
            return  # nothing new, nobody looks, or the last frames are too recent: not even decoded
        (data, now), self._newest_state = self._newest_state, None
        self._next_frames = time.monotonic() + 1.0 / self.config.tf_rate
        msg = deserialize_message(data, JointState)
        try:
            frames = self.frames.frames(msg.name, msg.position)
        except ValueError as err:
            self.get_logger().warning(f"no frames from {JOINT_STATES}: {err}", throttle_duration_sec=5.0)
            return
        self.live.forward(FRAMES, frame_transforms(frames, stamp_ns(msg.header.stamp)), now)

    def _on_tool(self, data: bytes, now: int) -> None:
        msg = deserialize_message(data, ToolGeometry)
        vertices = [(p.x, p.y, p.z) for p in msg.mesh.vertices]
        triangles = [list(t.vertex_indices) for t in msg.mesh.triangles]
        try:
            scene = tool_scene(vertices, triangles, msg.header.frame_id or panda.FLANGE_LINK,
                               stamp_ns(msg.header.stamp), name=msg.name)
        except ValueError as err:
            return self.get_logger().warning(f"no tool in the scene: {err}")
        self.live.forward(TOOL_SCENE, scene, now)

    def _on_terrain(self, data: bytes, now: int) -> None:
        msg = deserialize_message(data, Heightfield)
        try:
            scene = terrain_scene((msg.origin.x, msg.origin.y), msg.cell_size,
                                  heights_grid(msg.heights, msg.width, msg.height),
                                  msg.header.frame_id or WORLD_FRAME, stamp_ns(msg.header.stamp))
        except ValueError as err:
            return self.get_logger().warning(f"no terrain in the scene: {err}")
        self.live.forward(TERRAIN_SCENE, scene, now)

    def close(self) -> None:
        self.stopped = self.live.close()
        if not self.stopped:
            self.get_logger().warning("a client's connection did not close (it reads nothing): "
                                      "exiting without waiting for it")
        logging.getLogger("foxglove").removeHandler(self._log_handler)


def _spin(node: FoxgloveBridgeNode, executor, stop) -> int:
    """run_node's loop: after a wait that took something, a pause of BATCH_S, so that the next wait
    finds a batch (a wait set costs the executor about half a millisecond of Python: one per message,
    1500 a second in the default graph, would take most of a core from the graph)."""
    node.get_logger().info(f"serving the graph to Foxglove on {node.url}")
    while not stop.is_set() and node.context.ok():
        before = node.received
        executor.spin_once(timeout_sec=0.1)
        if node.received != before:
            stop.wait(BATCH_S)
    return 0


def main(args=None) -> int:
    nodes = []

    def stop(node, executor):
        nodes.append(node)
        node.close()

    rc = run_node(FoxgloveBridgeNode, args, name="foxglove_bridge", spin=_spin, on_stop=stop)
    if nodes and not nodes[0].stopped:
        # the SDK's server still waits to send to a client that reads nothing, and its exit hook
        # would wait with it: leave now (everything of this node is closed; nothing is left to write)
        sys.stdout.flush(), sys.stderr.flush()
        os._exit(rc)
    return rc


if __name__ == "__main__":
    sys.exit(main())
