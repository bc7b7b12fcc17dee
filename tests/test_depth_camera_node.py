"""The depth_camera node as a separate process, fed over topics by the test process.

1. Terrain and tool (latched), two particle clouds and joint states (names shuffled, extra joints):
   images arrive per camera as 32FC1 of the configured size, stamped with the rendered joint state's
   stamp, only for states that cross the next 1/rate, showing the newest cloud not newer than the state,
   equal to the core renderer's image of the same scene; CameraInfo matches the image and the camera.
2. Garbage (clouds without x/y/z or in another frame, NaN or incomplete joint states, an inconsistent
   mesh and heightfield): logged and skipped, the node keeps rendering.
"""

from __future__ import annotations

import math
import re
import sys
import time
from pathlib import Path

import numpy as np
import rclpy
from ament_index_python.packages import get_package_prefix, get_package_share_directory
from conftest import RclpyPeer
from geometry_msgs.msg import Point
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import CameraInfo, Image, JointState, PointCloud2, PointField
from shape_msgs.msg import MeshTriangle

from regolith_contract import panda
from regolith_msgs.msg import Heightfield, ToolGeometry
from regolith_sim.nodes.conversions import heightfield_msg, points_to_cloud, tool_geometry_msg
from regolith_sim.procedural import terrain_from_seed, tool_from_seed
from regolith_sim.render import DepthRenderer, RendererConfig, default_cameras

STATE_QOS = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)
LATCHED_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
WIDTH, HEIGHT = 80, 64
CAMERAS = ("front", "side")
T0_NS = 5_000_000_000
DT_NS = 4_000_000  # 250 Hz joint states


def stamp(t_ns: int):
    return rclpy.time.Time(nanoseconds=t_ns).to_msg()


def stamp_ns(s) -> int:
    return s.sec * 1_000_000_000 + s.nanosec


def start_node(processes, ros_env, *params: str):
    exe = f"{get_package_prefix('regolith_sim')}/lib/regolith_sim/depth_camera"
    yaml = f"{get_package_share_directory('regolith_sim')}/config/depth_camera.yaml"
    args = [sys.executable, exe, "--ros-args", "--params-file", yaml]
    for p in (f"width:={WIDTH}", f"height:={HEIGHT}", *params):
        args += ["-p", p]
    proc = processes.start(args, name="depth_camera", env=ros_env)
    processes.wait_for_output(proc, "depth camera ready", timeout=60)
    return proc


class Feeder(RclpyPeer):
    """The test's node: plays simulator (joint states, clouds, geometry) and policy (images)."""

    def __init__(self):
        super().__init__("depth_camera_test")
        n = self.node
        self.states = n.create_publisher(JointState, "joint_states", STATE_QOS)
        self.clouds = n.create_publisher(PointCloud2, "regolith/points", 5)
        self.terrain = n.create_publisher(Heightfield, "terrain", LATCHED_QOS)
        self.tool = n.create_publisher(ToolGeometry, "tool/geometry", LATCHED_QOS)
        self.images = {c: [] for c in CAMERAS}
        self.infos = {c: [] for c in CAMERAS}
        for c in CAMERAS:
            n.create_subscription(Image, f"camera_{c}/depth/image_raw", self.images[c].append, 50)
            n.create_subscription(CameraInfo, f"camera_{c}/depth/camera_info", self.infos[c].append, 50)

    def wait_for_node(self, timeout: float = 10.0) -> None:
        """Until the node's subscriptions are matched: volatile messages sent before are lost."""
        pubs = (self.states, self.clouds, self.terrain, self.tool)
        assert self.spin_until(lambda: all(p.get_subscription_count() > 0 for p in pubs), timeout)

    def image(self, camera: str, t_ns: int) -> Image | None:
        return next((m for m in self.images[camera] if stamp_ns(m.header.stamp) == t_ns), None)

    def wait_for_image(self, t_ns: int, timeout: float = 10.0) -> bool:
        return self.spin_until(lambda: all(self.image(c, t_ns) is not None for c in CAMERAS), timeout)

    def publish_state(self, t_ns: int, q, names=panda.JOINT_NAMES, extra: bool = True) -> None:
        msg = JointState()
        msg.header.stamp = stamp(t_ns)
        # shuffled, with finger joints the renderer ignores: the node maps by name
        order = [6, 2, 0, 5, 1, 4, 3]
        msg.name = [names[i] for i in order] + (["panda_finger_joint1"] if extra else [])
        msg.position = [float(q[i]) for i in order] + ([0.04] if extra else [])
        self.states.publish(msg)


def as_array(msg: Image) -> np.ndarray:
    assert msg.encoding == "32FC1" and msg.is_bigendian == (sys.byteorder == "big")
    assert msg.step == 4 * msg.width and len(msg.data) == msg.step * msg.height
    return np.frombuffer(bytes(msg.data), dtype=np.float32).reshape(msg.height, msg.width)


def pile(seed: int, n: int = 1500) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.column_stack([rng.normal(0.5, 0.05, n), rng.normal(0.0, 0.05, n),
                            rng.uniform(-0.14, -0.08, n)]).astype(np.float32)


def test_node_renders_the_scene_it_is_fed(ros_env, processes):
    proc = start_node(processes, ros_env, "rate:=50.0")
    feeder = Feeder()
    terrain, tool = terrain_from_seed(2), tool_from_seed(4)
    clouds = {T0_NS: pile(0), T0_NS + 50_000_000: pile(1)}
    q = panda.Q_DEFAULT + np.array([0.1, 0.2, -0.1, 0.15, 0.0, -0.2, 0.3])
    try:
        feeder.wait_for_node()
        feeder.terrain.publish(heightfield_msg((terrain.x_min, terrain.y_min), terrain.cell_size, terrain.heights,
                                               stamp(T0_NS), "world"))
        feeder.tool.publish(tool_geometry_msg(tool, stamp(T0_NS), panda.FLANGE_LINK))
        # the node logs each latched message it takes; clouds follow, before any joint state
        processes.wait_for_output(proc, "tool 'seed:4'", timeout=15)
        processes.wait_for_output(proc, "terrain: ", timeout=15)
        for t_ns, points in clouds.items():
            feeder.clouds.publish(points_to_cloud(points, stamp(t_ns), "world"))
        feeder.spin_until(lambda: False, 0.5)

        # 0.1 s of joint states at 250 Hz from T0; frames are due at T0 + k * 20 ms
        stamps = [T0_NS + k * DT_NS for k in range(26)]
        for t_ns in stamps:
            feeder.publish_state(t_ns, q)
            feeder.spin_until(lambda: False, 0.004)
        due = [t for t in stamps if (t - T0_NS) % 20_000_000 == 0]
        assert feeder.wait_for_image(due[-1]), processes.output(proc)
        feeder.spin_until(lambda: False, 0.3)
        for c in CAMERAS:
            got = sorted(stamp_ns(m.header.stamp) for m in feeder.images[c])
            assert set(got) <= set(due) and len(got) == len(set(got)), (c, got, due)  # only due states, once
            assert len(got) >= 2, (c, got)
            assert sorted(stamp_ns(m.header.stamp) for m in feeder.infos[c]) == got  # an info with each image

        # content: the core renderer's image of the same scene; before T0 + 50 ms the first cloud shows
        reference = DepthRenderer(RendererConfig(cameras=default_cameras(WIDTH, HEIGHT)))
        reference.set_terrain(0, terrain)
        reference.set_tool(0, tool.vertices, tool.faces)
        expected = {t: reference.render(q, cloud[None])[0] for t, cloud in clouds.items()}
        for ci, c in enumerate(CAMERAS):
            for msg in feeder.images[c]:
                t_ns = stamp_ns(msg.header.stamp)
                depth = as_array(msg)
                assert msg.header.frame_id == f"camera_{c}_optical_frame"
                assert (msg.height, msg.width) == (HEIGHT, WIDTH)
                cloud_t = max(t for t in clouds if t <= t_ns)
                np.testing.assert_array_equal(np.isfinite(depth), np.isfinite(expected[cloud_t][ci]))
                np.testing.assert_allclose(depth, expected[cloud_t][ci], atol=1e-6)
                other = expected[min(clouds) if cloud_t != min(clouds) else max(clouds)][ci]
                assert not np.array_equal(depth, other)  # the two clouds do look different
            info = feeder.infos[c][0]
            cam = reference.cameras[ci]
            assert info.header.frame_id == msg.header.frame_id
            assert (info.width, info.height) == (WIDTH, HEIGHT) and info.distortion_model == "plumb_bob"
            K = np.array(info.k).reshape(3, 3)
            fx = (WIDTH / 2) / math.tan(math.radians(60.0) / 2)
            np.testing.assert_allclose(K, [[fx, 0, (WIDTH - 1) / 2], [0, fx, (HEIGHT - 1) / 2], [0, 0, 1]])
            np.testing.assert_allclose(np.array(info.p).reshape(3, 4), np.hstack([K, np.zeros((3, 1))]))
            np.testing.assert_allclose(K, cam.K)
            # a hit pixel back-projected through K lands where the core camera puts it
            depth = as_array(feeder.images[c][-1])
            v, u = np.argwhere(np.isfinite(depth))[0]
            ray = np.linalg.solve(K, [u, v, 1.0]) * depth[v, u]
            np.testing.assert_allclose(ray @ cam.rotation.T + cam.position, cam.unproject(depth)[v, u], atol=1e-9)
        assert proc.poll() is None
    finally:
        feeder.close()


def test_garbage_input_is_logged_and_skipped(ros_env, processes):
    proc = start_node(processes, ros_env, "rate:=0.0")
    feeder = Feeder()
    try:
        feeder.wait_for_node()
        # a cloud without x/y/z, one in another frame, one with a truncated buffer
        bad = points_to_cloud(pile(0, 10), stamp(T0_NS), "world")
        bad.fields = [PointField(name=n, offset=4 * i, datatype=PointField.FLOAT32, count=1)
                      for i, n in enumerate("abc")]
        feeder.clouds.publish(bad)
        feeder.clouds.publish(points_to_cloud(pile(0, 10), stamp(T0_NS), "panda_link0"))
        short = points_to_cloud(pile(0, 10), stamp(T0_NS), "world")
        short.data = bytes(short.data)[:50]
        feeder.clouds.publish(short)
        # a tool whose triangles point past its vertices, a heightfield with too few heights
        tool = tool_geometry_msg(tool_from_seed(0), stamp(T0_NS), panda.FLANGE_LINK)
        tool.mesh.triangles.append(MeshTriangle(vertex_indices=[0, 1, len(tool.mesh.vertices) + 5]))
        feeder.tool.publish(tool)
        terrain = heightfield_msg((0.0, 0.0), 0.01, np.zeros((4, 5), np.float32), stamp(T0_NS), "world")
        terrain.heights = terrain.heights[:-3]
        feeder.terrain.publish(terrain)
        # joint states: NaN, a missing joint, NaN again under other names
        q = panda.Q_DEFAULT.copy()
        q[3] = float("nan")
        feeder.publish_state(T0_NS, q)
        feeder.publish_state(T0_NS + DT_NS, panda.Q_DEFAULT, names=[*panda.JOINT_NAMES[:6], "elbow"], extra=False)
        for text in ("skipped point cloud", "skipped tool geometry", "skipped terrain", "skipped joint state"):
            processes.wait_for_output(proc, text, timeout=10)
        assert proc.poll() is None
        assert not any(feeder.images[c] for c in CAMERAS)  # nothing was rendered from garbage

        # a tool mesh with a vertex at infinity is refused too; the node still renders good input
        tool = tool_geometry_msg(tool_from_seed(0), stamp(T0_NS), panda.FLANGE_LINK)
        tool.mesh.vertices[0] = Point(x=float("inf"), y=0.0, z=0.0)
        feeder.tool.publish(tool)
        t_ns = T0_NS + 2 * DT_NS
        feeder.publish_state(t_ns, panda.Q_DEFAULT)
        assert feeder.wait_for_image(t_ns), processes.output(proc)
        depth = as_array(feeder.image("front", t_ns))
        assert np.isfinite(depth).mean() > 0.02 and not np.isnan(depth).any()  # the arm and pedestal, no terrain
        assert proc.poll() is None
    finally:
        feeder.close()


def test_cameras_are_configured_by_parameters(ros_env, processes):
    # a camera that is not one of the defaults must say where it is
    proc = processes.start([sys.executable, f"{get_package_prefix('regolith_sim')}/lib/regolith_sim/depth_camera",
                            "--ros-args", "-p", "cameras:=[front, top]"], name="depth_camera_bad", env=ros_env)
    assert proc.wait(timeout=60) != 0
    assert "set top.position" in processes.output(proc)
    start_node(processes, ros_env, "cameras:=[top]", "top.position:=[0.5, 0.0, 0.8]", "top.look_at:=[0.5, 0.0, 0.0]",
               "top.up:=[1.0, 0.0, 0.0]", "top.fov_deg:=40.0", "rate:=0.0", "draw_arm:=false", "pedestal:=false")
    feeder = Feeder()
    frames = []
    feeder.node.create_subscription(Image, "camera_top/depth/image_raw", frames.append, 5)
    try:
        feeder.wait_for_node()
        feeder.terrain.publish(heightfield_msg((-1.0, -1.0), 1.0, np.full((3, 3), -0.15, np.float32), stamp(T0_NS),
                                               "world"))
        feeder.spin_until(lambda: False, 0.5)
        feeder.publish_state(T0_NS, panda.Q_DEFAULT)
        assert feeder.spin_until(lambda: frames, 10.0)
        depth = as_array(frames[0])
        assert frames[0].header.frame_id == "camera_top_optical_frame" and depth.shape == (HEIGHT, WIDTH)
        np.testing.assert_allclose(depth, 0.95, atol=1e-5)  # looking straight down at the plane 0.95 m below
    finally:
        feeder.close()


def test_a_waiting_graph_gets_the_newest_frame_again(ros_env, processes):
    """No joint state for resend_period (a lockstep graph waiting, e.g. for a frame that a reader
    matched too late missed): the newest frame goes out again, the same; a reader that joined late
    gets it."""
    proc = start_node(processes, ros_env, "rate:=50.0", "resend_period:=0.5")
    feeder = Feeder()
    try:
        feeder.wait_for_node()
        terrain = terrain_from_seed(2)
        feeder.terrain.publish(heightfield_msg((terrain.x_min, terrain.y_min), terrain.cell_size, terrain.heights,
                                               stamp(T0_NS), "world"))
        processes.wait_for_output(proc, "terrain: ", timeout=15)
        feeder.publish_state(T0_NS, panda.Q_DEFAULT)
        assert feeder.wait_for_image(T0_NS)
        first = feeder.image("front", T0_NS)
        late = feeder.node.create_subscription(Image, "camera_front/depth/image_raw", lambda m: got.append(m), 5)
        got: list[Image] = []
        assert feeder.spin_until(lambda: got, 5.0), "the waiting frame was not sent again"
        assert stamp_ns(got[0].header.stamp) == T0_NS and bytes(got[0].data) == bytes(first.data)
        # The resend ends with the last camera's info; stopping before it arrives may end the context
        # mid-resend, which then is not counted.
        last_infos = feeder.infos[CAMERAS[-1]]
        assert feeder.spin_until(lambda: sum(stamp_ns(m.header.stamp) == T0_NS for m in last_infos) >= 2, 5.0)
        feeder.node.destroy_subscription(late)
        processes.stop(proc)
        assert re.search(r"done: 1 frames, 0 skipped, 0 rejected inputs, [1-9]\d* frames sent again",
                         processes.output(proc)), processes.output(proc)[-2000:]
    finally:
        feeder.close()


def test_a_frame_shows_its_own_cloud_whichever_arrives_first(ros_env, processes):
    """Lockstep bit-reproducibility: the joint state of a frame may arrive before the cloud of the same
    stamp (two topics, no order between them). With the default graph's cloud_wait the frame waits
    for it, and, with no cloud at its stamp, for a later one (which shows that none is coming), then
    shows the newest cloud not newer than the state: the same frame whatever the arrival order."""
    from regolith_bringup.launcher import load_config
    graph = load_config(Path(get_package_share_directory("regolith_bringup")) / "config" / "graph.yaml")
    camera = graph["nodes"]["depth_camera"]["parameters"]
    proc = start_node(processes, ros_env, f"rate:={camera['rate']}", f"cloud_wait:={camera['cloud_wait']}")
    feeder = Feeder()
    q = panda.Q_DEFAULT
    period = round(1e9 / camera["rate"])
    try:
        feeder.wait_for_node()
        feeder.clouds.publish(points_to_cloud(pile(0), stamp(T0_NS), "world"))
        feeder.spin_until(lambda: False, 0.3)
        # its state first, its cloud half a second later
        feeder.publish_state(T0_NS + period, q)
        feeder.spin_until(lambda: False, 0.5)
        feeder.clouds.publish(points_to_cloud(pile(1), stamp(T0_NS + period), "world"))
        assert feeder.wait_for_image(T0_NS + period), processes.output(proc)
        # no cloud at the next frame's stamp: it shows the one before, once a later one has come
        feeder.clouds.publish(points_to_cloud(pile(0), stamp(T0_NS + period + period // 2), "world"))
        feeder.publish_state(T0_NS + 2 * period, q)
        feeder.spin_until(lambda: False, 0.5)
        assert feeder.image("front", T0_NS + 2 * period) is None  # waiting: a cloud may still be due
        later = time.monotonic()
        feeder.clouds.publish(points_to_cloud(pile(1), stamp(T0_NS + 3 * period), "world"))
        assert feeder.wait_for_image(T0_NS + 2 * period), processes.output(proc)
        assert time.monotonic() - later < camera["cloud_wait"] / 2  # not the whole cloud_wait

        reference = DepthRenderer(RendererConfig(cameras=default_cameras(WIDTH, HEIGHT)))
        expected = [reference.render(q, pile(k)[None])[0] for k in (0, 1)]
        assert not np.array_equal(expected[0], expected[1])
        for ci, c in enumerate(CAMERAS):
            np.testing.assert_allclose(as_array(feeder.image(c, T0_NS + period)), expected[1][ci], atol=1e-6)
            np.testing.assert_allclose(as_array(feeder.image(c, T0_NS + 2 * period)), expected[0][ci], atol=1e-6)
        assert "no cloud stamped" not in processes.output(proc)
    finally:
        feeder.close()
