"""The live Foxglove bridge (issue 28): the scene's core without ROS (regolith_bringup.scene: the arm's
frames against the controller's own model, the terrain and tool triangles against the simulator's
messages), the asset handler, the node's parameters, and the node as a process under a real WebSocket
client speaking the Foxglove protocol: channels with their ROS 2 schemas, CDR payloads that rclpy
decodes, the frames, the latched description and scene, bad client input, assets, and a client that
never reads, which must cost the other client and the graph nothing."""

from __future__ import annotations

import base64
import json
import logging
import math
import os
import re
import socket
import struct
import subprocess
import sys
import threading
import time
import types
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest
import rclpy
import yaml
from builtin_interfaces.msg import Time
from conftest import ProcessGroup, RclpyPeer
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from rclpy.qos import DurabilityPolicy, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import Image, JointState
from std_msgs.msg import String
from websockets.sync.client import connect

from regolith_bringup.bag.schema import message_definition
from regolith_bringup.live import ForwardLog, LiveServer, PackageAssets
from regolith_bringup.nodes.parameters import FOXGLOVE_BRIDGE, FoxgloveBridgeConfig
from regolith_bringup.scene import PandaFrames, frame_transforms, heights_grid, terrain_mesh, terrain_scene, tool_scene
from regolith_contract import panda
from regolith_msgs.msg import Heightfield, ToolGeometry
from regolith_ros import parameters as R
from regolith_ros.qos import IMAGE_QOS, LATCHED_QOS, STATE_QOS
from regolith_sim.nodes.conversions import heightfield_msg, tool_geometry_msg

REPO = Path(__file__).resolve().parents[1]
BRIDGE = [sys.executable, "-m", "regolith_bringup.nodes.foxglove_bridge", "--ros-args"]
SUBPROTOCOL = "foxglove.sdk.v1"
rng = np.random.default_rng(28)


# ------------------------------------------------------------------------------ helpers

def quat_matrix(q) -> np.ndarray:
    """Unit quaternion (x, y, z, w) -> rotation matrix (written out here: no Pinocchio in the check)."""
    x, y, z, w = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def chain(frames, child: str) -> tuple[np.ndarray, np.ndarray]:
    """(R, p) of `child` in the root frame, composed up the tree of (parent, child, t, q) frames."""
    by_child = {f[1]: f for f in frames}
    R_, p = np.eye(3), np.zeros(3)
    while child in by_child:
        parent, _, t, q = by_child[child][:4]
        R_, p = quat_matrix(q) @ R_, quat_matrix(q) @ p + np.asarray(t)
        child = parent
    return R_, p


def protobuf_class(schema: bytes, name: str):
    """The message class of `name` from a FileDescriptorSet (what Foxglove decodes with)."""
    pool = descriptor_pool.DescriptorPool()
    for f in descriptor_pb2.FileDescriptorSet.FromString(schema).file:
        pool.Add(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(name))


def decode(message) -> object:
    """A foxglove.messages object decoded back through its own schema."""
    schema = type(message).get_schema()
    return protobuf_class(schema.data, schema.name).FromString(message.encode())


def sample_q() -> np.ndarray:
    return rng.uniform(panda.Q_MIN, panda.Q_MAX)


# ------------------------------------------------------------------------------ the core: frames

@pytest.fixture(scope="module")
def frames():
    return PandaFrames()


def test_the_frames_are_the_urdf_tree_and_compose_to_the_controllers_tcp(frames):
    import xml.etree.ElementTree as ET

    from regolith_osc_controller.model import PandaModel
    model = PandaModel()
    urdf_edges = {(j.find("parent").get("link"), j.find("child").get("link"))
                  for j in ET.fromstring(panda.arm_urdf()).iter("joint")}
    for _ in range(20):
        q = sample_q()
        out = frames.frames(panda.JOINT_NAMES, q)
        assert {(f.parent, f.child) for f in out} == urdf_edges | {("world", panda.BASE_LINK),
                                                                   (panda.FLANGE_LINK, "tcp")}
        assert all(abs(np.linalg.norm(f.rotation) - 1) < 1e-12 for f in out)
        R_flange, p_flange = chain(out, panda.FLANGE_LINK)
        R_tcp, p_tcp = chain(out, "tcp")
        p_model, R_model = model.tcp_pose(q)
        np.testing.assert_allclose(p_flange + R_flange @ panda.TOOL_POINT, p_model, atol=1e-9)
        np.testing.assert_allclose(p_tcp, p_model, atol=1e-9)
        np.testing.assert_allclose(R_flange, R_model, atol=1e-9)
        np.testing.assert_allclose(R_tcp, R_model, atol=1e-9)


def test_joints_are_matched_by_name_and_bad_input_is_refused(frames):
    q = sample_q()
    order = rng.permutation(7)
    shuffled = frames.frames([panda.JOINT_NAMES[i] for i in order], q[order])
    for a, b in zip(frames.frames(panda.JOINT_NAMES, q), shuffled):
        np.testing.assert_array_equal(a.translation, b.translation)
        np.testing.assert_array_equal(a.rotation, b.rotation)
    names = list(panda.JOINT_NAMES)
    bad = [(names[:6] + ["panda_finger_joint1"], q, "unknown joint.*panda_finger_joint1"),
           (names[:6], q[:6], r"no position for joint.*panda_joint7"),
           (names, q[:6], "7 joint names but 6 positions"),
           (names[:6] + ["panda_joint1"], q, "given twice"),
           (names, np.where(np.arange(7) == 3, np.nan, q), "must be finite"),
           (names, np.where(np.arange(7) == 0, np.inf, q), "must be finite")]
    for n, p, match in bad:
        with pytest.raises(ValueError, match=match):
            frames.frames(n, p)


def test_the_frames_message_says_what_the_frames_do(frames):
    out = frames.frames(panda.JOINT_NAMES, panda.Q_DEFAULT)
    msg = decode(frame_transforms(out, 12_000_000_345))
    assert len(msg.transforms) == len(out) == 10
    for f, t in zip(out, msg.transforms):
        assert (t.parent_frame_id, t.child_frame_id) == (f.parent, f.child)
        assert (t.timestamp.seconds, t.timestamp.nanos) == (12, 345)
        np.testing.assert_array_equal([t.translation.x, t.translation.y, t.translation.z], f.translation)
        np.testing.assert_array_equal([t.rotation.x, t.rotation.y, t.rotation.z, t.rotation.w], f.rotation)


# ------------------------------------------------------------------------------ the core: scene

def test_terrain_triangles_follow_the_simulators_heightfield():
    ny, nx, cell, origin = 5, 7, 0.02, (-0.3, 0.1)
    heights = rng.uniform(0.0, 0.2, (ny, nx)).astype(np.float32)
    msg = heightfield_msg(origin, cell, heights, Time(), "world")  # what the simulator publishes
    grid = heights_grid(msg.heights, msg.width, msg.height)
    vertices, triangles = terrain_mesh((msg.origin.x, msg.origin.y), msg.cell_size, grid)
    assert vertices.shape == (nx * ny, 3) and triangles.shape == (2 * (nx - 1) * (ny - 1), 3)
    for iy, ix in [(0, 0), (0, nx - 1), (ny - 1, 0), (3, 4), (ny - 1, nx - 1)]:
        v = vertices[iy * nx + ix]
        # the message's own rule: heights[j * width + i] at x = origin.x + i cell, y = origin.y + j cell
        np.testing.assert_allclose(v, [origin[0] + ix * cell, origin[1] + iy * cell, msg.heights[iy * msg.width + ix]])
        assert v[2] == heights[iy, ix]  # the renderer's HeightField: heights[j, i]
    a, b, c = (vertices[triangles[:, k]] for k in range(3))
    assert np.all(np.cross(b - a, c - a)[:, 2] > 0)  # counter-clockwise from above: facing +z
    assert set(triangles.reshape(-1)) == set(range(nx * ny))
    scene = decode(terrain_scene(origin, cell, grid, stamp_ns=3))
    (entity,) = scene.entities
    (surface,) = entity.triangles
    assert entity.frame_id == "world" and entity.frame_locked
    assert len(surface.points) == len(surface.colors) == nx * ny
    assert list(surface.indices) == triangles.reshape(-1).tolist()
    with pytest.raises(ValueError, match="3 x 2 samples has 5 heights"):
        heights_grid([0.0] * 5, 3, 2)
    with pytest.raises(ValueError, match="finite"):
        terrain_mesh(origin, 0.0, grid)
    with pytest.raises(ValueError, match=r"\(ny, nx\)"):
        terrain_mesh(origin, cell, grid[:1])


def tetrahedron() -> types.SimpleNamespace:
    """A stand-in for a procedural Tool (what tool_geometry_msg reads)."""
    return types.SimpleNamespace(
        name="tetra", vertices=np.array([[0, 0, 0], [0.1, 0, 0], [0, 0.1, 0], [0, 0, 0.1]]),
        faces=np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]]), tool_center_point=(0.0, 0.0, 0.1),
        mouth_direction=(1.0, 0.0, 0.0), mass=0.5, center_of_mass=(0.0, 0.0, 0.05), inertia=np.eye(3) * 1e-3)


def test_the_tool_is_its_mesh_in_the_flange_frame():
    tool = tetrahedron()
    scene = decode(tool_scene(tool.vertices, tool.faces, stamp_ns=2_000_000_001, name=tool.name))
    (entity,) = scene.entities
    (mesh,) = entity.triangles
    assert (entity.frame_id, entity.id, entity.frame_locked) == (panda.FLANGE_LINK, "tool", True)
    assert (entity.timestamp.seconds, entity.timestamp.nanos) == (2, 1)
    assert [[p.x, p.y, p.z] for p in mesh.points] == tool.vertices.tolist()
    assert list(mesh.indices) == tool.faces.reshape(-1).tolist() and mesh.color.a == 1.0
    assert [(kv.key, kv.value) for kv in entity.metadata] == [("name", "tetra")]
    for vertices, faces in [(tool.vertices, [[0, 1, 4]]), (tool.vertices, []), (np.full((4, 3), np.nan), tool.faces)]:
        with pytest.raises(ValueError, match="mesh"):
            tool_scene(vertices, faces)


def test_assets_are_the_description_folders_files_and_nothing_outside_it(tmp_path):
    root = panda.description_dir()
    assets = PackageAssets(panda.PACKAGE_URL, root, warn=(warned := []).append)
    mesh = re.search(r'filename="([^"]+\.dae)"', panda.arm_urdf(mesh_urls="package")).group(1)
    assert mesh.startswith(panda.PACKAGE_URL + "/")
    assert assets(mesh) == (root / mesh[len(panda.PACKAGE_URL) + 1:]).read_bytes()
    outside = os.path.relpath(Path(np.__file__), root)  # a file that exists, reached with ../
    assert outside.startswith("..") and Path(root, outside).is_file()
    for uri in [f"{panda.PACKAGE_URL}/{outside}", f"{panda.PACKAGE_URL}/meshes/../../../{root.parent.name}",
                f"{panda.PACKAGE_URL}/meshes/visual/no_such.dae", f"{panda.PACKAGE_URL}/meshes",
                "package://other/robots/x.dae", "file:///etc/hostname", f"{panda.PACKAGE_URL}//etc/hostname"]:
        assert assets(uri) is None, uri
    assert any("outside" in w for w in warned)
    assert "package://" not in panda.arm_urdf() and panda.arm_urdf() == panda.arm_urdf(mesh_urls="file")


# ------------------------------------------------------------------------------ the node's parameters

def test_the_parameters_are_the_config_the_yaml_and_the_rules(ros_env):
    from test_node_parameters import bad_values

    from regolith_bringup.nodes.foxglove_bridge import FoxgloveBridgeNode
    defaults = R.config_values(FoxgloveBridgeConfig())
    documented = yaml.safe_load((REPO / "ros2_ws/src/regolith_bringup/config/foxglove_bridge.yaml").read_text())
    assert R.flatten(documented["/**"]["ros__parameters"]) == defaults
    assert set(FOXGLOVE_BRIDGE.rules) == set(defaults)
    for name, default in defaults.items():
        assert FOXGLOVE_BRIDGE.value(name, default) == default, name
        bad = [v for v in bad_values(FOXGLOVE_BRIDGE.rule(name), default) if v != default]
        assert bad, name
        for value in bad:
            with pytest.raises(R.ParameterError, match=f"parameter '{name}' = .* is not allowed: "):
                FOXGLOVE_BRIDGE.value(name, value)
    rclpy.init(args=["x", "--ros-args", "-p", "port:=0"])  # (any free port: 8765 may be somebody's)
    try:
        node = FoxgloveBridgeNode()
        try:
            declared = {n: p.value for n, p in node._parameters.items() if n not in R.COMMON}
            writable = [n for n in declared if not node.describe_parameter(n).read_only]
            assert node.url == f"ws://127.0.0.1:{node.live.port}" and node.live.port > 0
        finally:
            node.close()
            node.destroy_node()
    finally:
        rclpy.shutdown()
    assert declared == dict(defaults, port=0) and not writable


def test_bad_parameters_and_a_taken_port_exit_2_with_one_line(ros_env):
    taken = socket.socket()
    taken.bind(("127.0.0.1", 0))
    taken.listen()
    cases = [("tf_rate:=0.0", "'tf_rate' = 0.0 is not allowed"), ("backlog:=0", "'backlog' = 0 is not allowed"),
             ("no_such:=1", "'no_such' = 1 is not allowed"),
             (f"port:={taken.getsockname()[1]}", "cannot serve on 127.0.0.1:")]
    procs = []
    try:
        procs = [(expected, subprocess.Popen([*BRIDGE, "-p", param], env=ros_env, stdout=subprocess.PIPE,
                                             stderr=subprocess.STDOUT, text=True)) for param, expected in cases]
        for expected, proc in procs:
            out, _ = proc.communicate(timeout=60)
            assert proc.returncode == 2 and "Traceback" not in out, out
            assert len([line for line in out.splitlines() if expected in line]) == 1, out
    finally:
        for _, proc in procs:  # none left behind when one of them failed
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        taken.close()


# ------------------------------------------------------------------------------ the node under a client

class FakeGraph(RclpyPeer):
    """The graph's stand-in: joint states at 250 Hz from a reliable writer (as the simulator's), a
    latched tool and terrain, and 100 kB depth images at about 30 Hz while `images` is set."""

    RATE = 250.0

    def __init__(self):
        super().__init__("fake_graph")
        node = self.node
        self.state_pub = node.create_publisher(JointState, "/joint_states", STATE_QOS)
        self.image_pub = node.create_publisher(Image, "/camera_front/depth/image_raw", IMAGE_QOS)
        self.tool = tool_geometry_msg(tetrahedron(), Time(sec=3), panda.FLANGE_LINK)
        node.create_publisher(ToolGeometry, "/tool/geometry", LATCHED_QOS).publish(self.tool)
        self.heights = rng.uniform(0.0, 0.1, (4, 6)).astype(np.float32)
        self.terrain = heightfield_msg((-0.2, -0.3), 0.05, self.heights, Time(sec=3), "world")
        node.create_publisher(Heightfield, "/terrain", LATCHED_QOS).publish(self.terrain)
        self.published: dict[int, np.ndarray] = {}  # stamp (ns) -> positions
        self.images = threading.Event()
        self.longest_publish = 0.0  # s: the longest publish() call while images were on
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        image = Image(height=160, width=160, encoding="32FC1", step=640, data=bytes(160 * 640))
        k, start = 0, time.monotonic()
        while not self._stop.is_set():
            k += 1
            q = panda.Q_DEFAULT + 0.2 * np.sin(0.01 * k + np.arange(7))
            msg = JointState(name=list(panda.JOINT_NAMES), position=q.tolist(), velocity=[0.1] * 7, effort=[0.0] * 7)
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(k * 4_000_000, 1_000_000_000)
            self.published[k * 4_000_000] = q
            t = time.monotonic()
            self.state_pub.publish(msg)
            if self.images.is_set() and k % 8 == 0:
                self.image_pub.publish(image)
            if self.images.is_set():
                self.longest_publish = max(self.longest_publish, time.monotonic() - t)
            self._stop.wait(max(0.0, start + k / self.RATE - time.monotonic()))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        super().close()


class Client:
    """A Foxglove WebSocket client: what it was advertised, the messages of its subscriptions by
    topic (payloads), the status ops and the fetched assets."""

    def __init__(self, ws):
        self.ws = ws
        self.info, self.channels, self.subscriptions = None, {}, {}
        self.messages, self.status, self.assets = defaultdict(list), [], {}
        self.arrivals = defaultdict(list)  # topic -> time.monotonic() of each message
        self.log_times = defaultdict(list)  # topic -> each message's log time (ns)

    def _take(self, frame) -> None:
        if isinstance(frame, str):
            op = json.loads(frame)
            if op["op"] == "serverInfo":
                self.info = op
            elif op["op"] == "advertise":
                self.channels.update({c["topic"]: c for c in op["channels"]})
            elif op["op"] == "status":
                self.status.append(op)
        elif frame[0] == 0x01:  # message data: subscription id, log time, payload
            sub, log_time = struct.unpack_from("<IQ", frame, 1)
            topic = self.subscriptions[sub]
            self.messages[topic].append(frame[13:])
            self.log_times[topic].append(log_time)
            self.arrivals[topic].append(time.monotonic())
        elif frame[0] == 0x04:  # fetchAsset response: request id, status, error, data
            request, status, length = struct.unpack_from("<IBI", frame, 1)
            self.assets[request] = (status, frame[10:10 + length].decode(), frame[10 + length:])

    def pump(self, until=lambda: False, timeout: float = 10.0) -> bool:
        deadline = time.monotonic() + timeout
        while not until():
            left = deadline - time.monotonic()
            if left <= 0:
                return False
            try:
                self._take(self.ws.recv(timeout=left))
            except TimeoutError:
                return until()
        return True

    def subscribe(self, *topics: str) -> None:
        assert self.pump(lambda: all(t in self.channels for t in topics)), (topics, sorted(self.channels))
        first = len(self.subscriptions) + 1
        subs = [{"id": first + i, "channelId": self.channels[t]["id"]} for i, t in enumerate(topics)]
        self.subscriptions.update({s["id"]: t for s, t in zip(subs, topics)})
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

    def rate(self, topic: str, seconds: float) -> float:
        start = time.monotonic()
        self.pump(timeout=seconds)
        return sum(t >= start for t in self.arrivals[topic]) / seconds


def stalled_client(port: int, channel_ids) -> socket.socket:
    """A client that opens the WebSocket, subscribes to `channel_ids` and never reads again (a tiny
    receive buffer: it is full at once)."""
    s = socket.socket()
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)  # (before connecting: the window it offers)
    s.settimeout(5)
    s.connect(("127.0.0.1", port))
    key = base64.b64encode(os.urandom(16)).decode()
    s.sendall(f"GET / HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
              f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\nSec-WebSocket-Protocol: {SUBPROTOCOL}\r\n\r\n"
              .encode())
    assert b" 101 " in s.recv(1024).split(b"\r\n")[0]
    payload = json.dumps({"op": "subscribe", "subscriptions": [{"id": i + 1, "channelId": c}
                                                               for i, c in enumerate(channel_ids)]}).encode()
    mask = os.urandom(4)
    head = bytes([0x81, 0x80 | 126]) + struct.pack(">H", len(payload)) if len(payload) >= 126 \
        else bytes([0x81, 0x80 | len(payload)])
    s.sendall(head + mask + bytes(b ^ mask[i % 4] for i, b in enumerate(payload)))
    return s


def test_the_live_server_alone_replays_only_latched_messages_to_each_new_subscriber():
    live = LiveServer(port=0, clock=lambda: 42)
    try:
        assert live.advertise("/latched", "std_msgs/msg/String", latched=True)
        assert live.advertise("/stream", "std_msgs/msg/String")
        assert not live.advertise("/stream", "std_msgs/msg/Header")  # taken
        assert not live.advertise("/unknown", "no_such_msgs/msg/Thing")  # nothing to decode it with
        live.forward("/latched", b"last", 7)
        live.forward("/stream", b"before anyone listened", 8)
        assert live.latched("/latched") == b"last" and live.latched("/stream") is None
        assert not live.has_sinks("/stream")
        for _ in range(2):  # each new client gets the latched message, never the stream's past
            with connect(f"ws://127.0.0.1:{live.port}", subprotocols=[SUBPROTOCOL], open_timeout=10) as ws:
                c = Client(ws)
                c.subscribe("/latched", "/stream")
                assert c.pump(lambda: c.messages["/latched"], timeout=5)
                assert live.has_sinks("/stream") or c.pump(lambda: live.has_sinks("/stream"), timeout=2)
                live.forward("/stream", b"now")
                assert c.pump(lambda: c.messages["/stream"], timeout=5)
                assert c.messages == {"/latched": [b"last"], "/stream": [b"now"]}
                assert c.log_times == {"/latched": [42], "/stream": [42]}  # the clock given: the node's
    finally:
        assert live.close()  # no client left that holds the server


def test_the_sdks_log_goes_to_the_node_by_level_and_a_repeat_once():
    got = []
    handler = ForwardLog(*(lambda text, level=level: got.append((level, text))
                           for level in ("debug", "info", "warning", "error")), repeat_s=60)
    for level, text in [(logging.ERROR, "broken pipe"), (logging.ERROR, "broken pipe"), (logging.INFO, "client"),
                        (logging.WARNING, "slow"), (logging.DEBUG, "detail")]:
        handler.emit(logging.LogRecord("foxglove.websocket", level, __file__, 1, text, None, None))
    assert got == [("error", "foxglove: broken pipe"), ("info", "foxglove: client"), ("warning", "foxglove: slow"),
                   ("debug", "foxglove: detail")]


@pytest.fixture(scope="module")
def bridge(tmp_path_factory):
    """The bridge as a process (any free port, fast discovery, a short backlog) beside the fake graph."""
    import conftest
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("ROS_DOMAIN_ID", str(next(conftest._domain_ids)))
        mp.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        mp.setenv("PYTHONUNBUFFERED", "1")
        mp.delenv("ROS_STATIC_PEERS", raising=False)
        group = ProcessGroup(tmp_path_factory.mktemp("bridge"))
        graph = FakeGraph()
        try:
            proc = group.start([*BRIDGE, "-p", "port:=0", "-p", "polling_interval:=100", "-p", "backlog:=32"],
                               name="foxglove_bridge", env=dict(os.environ))
            out = group.wait_for_output(proc, "serving the graph to Foxglove on", timeout=60)
            port = int(re.search(r"on ws://127\.0\.0\.1:(\d+)", out).group(1))
            yield types.SimpleNamespace(port=port, proc=proc, group=group, graph=graph)
        finally:
            graph.close()
            group.stop_all()
            print(group.dump())


@pytest.fixture
def client(bridge):
    with connect(f"ws://127.0.0.1:{bridge.port}", subprotocols=[SUBPROTOCOL], max_size=None, open_timeout=10) as ws:
        assert ws.subprotocol == SUBPROTOCOL
        yield Client(ws)


@pytest.mark.timeout(60)
def test_channels_are_advertised_with_their_ros_schemas_and_joint_states_decode(bridge, client):
    assert client.pump(lambda: {"/joint_states", "/tool/geometry"} <= set(client.channels), timeout=20), client.channels
    assert "assets" in client.info["capabilities"]
    channel = client.channels["/joint_states"]
    encoding, text = message_definition("sensor_msgs/msg/JointState")
    assert (channel["encoding"], channel["schemaName"], channel["schemaEncoding"], channel["schema"]) == \
        ("cdr", "sensor_msgs/msg/JointState", encoding, text) and encoding == "ros2msg"
    for topic in ("/robot_description", "/frames", "/scene/tool", "/scene/terrain"):
        assert topic in client.channels
    assert client.channels["/frames"]["schemaName"] == "foxglove.FrameTransforms"
    client.subscribe("/joint_states")
    assert client.pump(lambda: len(client.messages["/joint_states"]) >= 20, timeout=10)
    for payload in client.messages["/joint_states"]:
        msg = deserialize_message(payload, JointState)
        assert list(msg.name) == list(panda.JOINT_NAMES) and list(msg.velocity) == [0.1] * 7
        stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        assert list(msg.position) == bridge.graph.published[stamp].tolist()
    # the bridge reads as it promises: best effort where the graph streams, reliable and latched for the tool
    def reader(topic):
        readers = bridge.graph.node.get_subscriptions_info_by_topic(topic)
        (info,) = [s for s in readers if s.node_name == "foxglove_bridge"]
        return info
    assert reader("/joint_states").qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT
    tool_reader = reader("/tool/geometry")
    assert tool_reader.qos_profile.reliability == ReliabilityPolicy.RELIABLE
    assert tool_reader.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL


@pytest.mark.timeout(60)
def test_frames_follow_the_joint_states_at_most_at_tf_rate(bridge, client, frames):
    client.subscribe("/frames")
    assert client.pump(lambda: len(client.messages["/frames"]) >= 5, timeout=10)
    rate = client.rate("/frames", 1.0)
    assert 0 < rate <= FoxgloveBridgeConfig().tf_rate * 1.2 + 2, rate
    schema = base64.b64decode(client.channels["/frames"]["schema"])
    message = protobuf_class(schema, "foxglove.FrameTransforms")
    for payload in client.messages["/frames"][-5:]:
        transforms = message.FromString(payload).transforms
        stamp = transforms[0].timestamp.seconds * 1_000_000_000 + transforms[0].timestamp.nanos
        expected = frames.frames(panda.JOINT_NAMES, bridge.graph.published[stamp])
        got = [(t.parent_frame_id, t.child_frame_id, [t.translation.x, t.translation.y, t.translation.z],
                [t.rotation.x, t.rotation.y, t.rotation.z, t.rotation.w]) for t in transforms]
        assert [g[:2] for g in got] == [(f.parent, f.child) for f in expected]
        np.testing.assert_allclose(chain(got, panda.FLANGE_LINK)[1],
                                   chain(expected, panda.FLANGE_LINK)[1], atol=1e-12)


@pytest.mark.timeout(60)
def test_latched_channels_are_sent_to_each_new_subscriber(bridge, client):
    latched = ("/robot_description", "/tool/geometry", "/scene/tool", "/terrain", "/scene/terrain")
    assert client.pump(lambda: set(latched) <= set(client.channels), timeout=20), sorted(client.channels)
    client.subscribe(*latched)
    assert client.pump(lambda: all(client.messages[t] for t in latched), timeout=10), \
        {t: len(m) for t, m in client.messages.items()}
    urdf = deserialize_message(client.messages["/robot_description"][0], String).data
    assert urdf == panda.arm_urdf(mesh_urls="package") and f'filename="{panda.PACKAGE_URL}/meshes' in urdf
    assert deserialize_message(client.messages["/tool/geometry"][0], ToolGeometry) == bridge.graph.tool
    scene = protobuf_class(base64.b64decode(client.channels["/scene/tool"]["schema"]), "foxglove.SceneUpdate")
    (entity,) = scene.FromString(client.messages["/scene/tool"][0]).entities
    assert entity.frame_id == panda.FLANGE_LINK and len(entity.triangles[0].indices) == 3 * len(tetrahedron().faces)
    assert deserialize_message(client.messages["/terrain"][0], Heightfield) == bridge.graph.terrain
    (entity,) = scene.FromString(client.messages["/scene/terrain"][0]).entities
    (surface,) = entity.triangles
    ny, nx = bridge.graph.heights.shape
    assert entity.frame_id == "world" and len(surface.points) == nx * ny
    assert [p.z for p in surface.points] == bridge.graph.heights.reshape(-1).tolist()
    mesh = re.search(r'filename="([^"]+link3\.dae)"', urdf).group(1)
    outside = f"{panda.PACKAGE_URL}/{os.path.relpath(Path(np.__file__), panda.description_dir())}"
    for request, uri in enumerate([mesh, outside], start=1):
        client.ws.send(json.dumps({"op": "fetchAsset", "uri": uri, "requestId": request}))
    assert client.pump(lambda: {1, 2} <= set(client.assets), timeout=10)
    assert client.assets[1] == (0, "", (panda.description_dir() / "meshes/visual/link3.dae").read_bytes())
    assert client.assets[2][0] == 1 and client.assets[2][2] == b""


@pytest.mark.timeout(60)
def test_malformed_client_messages_are_logged_and_ignored(bridge, client):
    client.subscribe("/joint_states")
    assert client.pump(lambda: client.messages["/joint_states"], timeout=10)
    for bad in ["garbage{", json.dumps({"op": "noSuchOp"}), json.dumps({"op": "subscribe", "subscriptions": 3}),
                b"\x99binary"]:
        client.ws.send(bad)
    assert client.pump(lambda: len(client.status) >= 4, timeout=10), client.status
    assert all(s["level"] == 2 and "Invalid message" in s["message"] for s in client.status)
    before = len(client.messages["/joint_states"])
    assert client.pump(lambda: len(client.messages["/joint_states"]) >= before + 20, timeout=10)
    assert bridge.proc.poll() is None
    bridge.group.wait_for_output(bridge.proc, "Invalid message", timeout=5)  # in the node's log


@pytest.mark.timeout(60)
def test_a_client_that_never_reads_costs_the_others_and_the_graph_nothing(bridge, client):
    graph = bridge.graph
    graph.images.set()
    try:
        assert client.pump(lambda: "/camera_front/depth/image_raw" in client.channels, timeout=20)
        client.subscribe("/joint_states", "/camera_front/depth/image_raw", "/frames")
        client.pump(timeout=1.0)
        alone = client.rate("/joint_states", 2.0)
        stalled = stalled_client(bridge.port, [c["id"] for c in client.channels.values()])
        try:
            client.pump(timeout=2.0)  # long enough for its socket buffers and its backlog to fill
            beside = client.rate("/joint_states", 2.0)
            images = client.rate("/camera_front/depth/image_raw", 1.0)
        finally:
            stalled.close()
        print(f"joint states: {alone:.0f}/s alone, {beside:.0f}/s beside the stalled client; images {images:.0f}/s")
    finally:
        graph.images.clear()
    assert alone > 0.5 * FakeGraph.RATE, alone
    assert beside > 0.8 * alone and images > 10, (alone, beside, images)
    assert graph.longest_publish < 0.08, graph.longest_publish  # the graph's writer never waited on the bridge
    assert bridge.proc.poll() is None
    # (and the stalled client was stalled: the SDK dropped what it could not send it)
    assert re.search(r"outbox for client \S+ full", bridge.group.output(bridge.proc))
    assert client.pump(lambda: len(client.arrivals["/joint_states"]) > 0 and
                       time.monotonic() - client.arrivals["/joint_states"][-1] < 0.1, timeout=5)


def test_math_helpers_agree():
    """quat_matrix (the tests' own) against a rotation about z."""
    c = math.cos(0.3)
    np.testing.assert_allclose(quat_matrix([0, 0, math.sin(0.15), math.cos(0.15)])[:2, :2],
                               [[c, -math.sin(0.3)], [math.sin(0.3), c]], atol=1e-15)
