"""Depth camera node: the simulated stand-in for the workspace's depth cameras.

Subscribes to what a renderer needs: joint_states (the arm's pose), regolith/points (PointCloud2,
x/y/z float32 in `world`), the latched terrain (Heightfield) and tool/geometry (ToolGeometry, in
the flange frame), and the latched episode (regolith_msgs/Episode: a new episode drops the older
clouds and its first state gets a frame). Publishes per camera camera_<name>/depth/image_raw (sensor_msgs/Image 32FC1,
metres, REP 118: +inf no return, -inf too close, NaN invalid) and camera_<name>/depth/camera_info,
in frame camera_<name>_optical_frame, stamped with the sim time of the joint state it rendered. A
frame is due for every joint state whose stamp reaches the next multiple of 1/rate (rate 0: every
joint state); it shows the newest particle cloud not newer than that joint state. With cloud_wait > 0
wall seconds (config/graph.yaml) it first waits up to that long until that cloud is known: one stamped
with the state or any later one has come (the simulator publishes them in stamp order), so that a
lockstep frame is the same whatever arrives first, the state or its cloud. When no joint state has come for
resend_period wall seconds
(a lockstep graph waiting, perhaps for a frame that a reader not yet matched at start-up missed), the
newest frame is published again, unchanged. Rendering runs on
its own thread: when it falls behind, it renders the newest due state and skips the ones in between,
as a real camera drops frames. Bad input (a cloud without x/y/z, NaN joints, an inconsistent mesh or
heightfield, an unexpected frame) is logged and skipped. On hardware the real cameras publish the
same topics instead.
"""

from __future__ import annotations

import collections
import dataclasses
import sys
import threading
import time

import numpy as np
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node
from sensor_msgs.msg import CameraInfo, Image, JointState, PointCloud2

from regolith_msgs.msg import Episode, Heightfield, ToolGeometry
from regolith_ros.qos import IMAGE_QOS, LATCHED_QOS, STATE_QOS
from regolith_ros.run import run_node
from regolith_ros.stamps import stamp_to_ns
from regolith_sim.nodes.conversions import cloud_to_points, tool_mesh_arrays
from regolith_sim.nodes.parameters import DEPTH_CAMERA, CameraParameters, DepthCameraConfig, declare, declare_config
from regolith_sim.render import CameraConfig, DepthRenderer, HeightField, NoiseConfig, RendererConfig

CLOUD_READER_QOS = IMAGE_QOS  # reliable, keep last 5: more than the simulator's 2, room while rendering
CLOUD_HISTORY = 16  # clouds kept to find the one that matches a joint state's stamp


def heightfield_from_msg(msg: Heightfield) -> HeightField:
    """Heightfield message -> HeightField (validated by the renderer). Raises ValueError."""
    if msg.width < 2 or msg.height < 2 or len(msg.heights) != msg.width * msg.height:
        raise ValueError(f"heightfield of {msg.width} x {msg.height} samples has {len(msg.heights)} heights")
    heights = np.asarray(msg.heights, dtype=np.float32).reshape(msg.height, msg.width)
    return HeightField(heights, (msg.origin.x, msg.origin.y), msg.cell_size)


def camera_info(camera, stamp) -> CameraInfo:
    info = CameraInfo()
    info.header.stamp = stamp
    info.header.frame_id = camera.frame_id
    info.height, info.width = camera.height, camera.width
    info.distortion_model = "plumb_bob"
    info.d = camera.D.tolist()
    info.k = camera.K.ravel().tolist()
    info.r = camera.R.ravel().tolist()
    info.p = camera.P.ravel().tolist()
    return info


def depth_image(depth: np.ndarray, stamp, frame_id: str) -> Image:
    msg = Image()
    msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    msg.height, msg.width = depth.shape
    msg.encoding = "32FC1"
    msg.is_bigendian = int(sys.byteorder == "big")
    msg.step = 4 * depth.shape[1]
    msg.data = np.ascontiguousarray(depth, dtype=np.float32).tobytes()
    return msg


class DepthCameraNode(Node):
    def __init__(self):
        super().__init__("depth_camera")
        c = self.config = declare_config(self, DepthCameraConfig, DEPTH_CAMERA)
        self.joint_names, self.world_frame, self.flange_frame = list(c.joint_names), c.world_frame, c.flange_frame
        self.period_ns = round(1e9 / c.rate) if c.rate > 0 else 0
        self.cloud_wait, self.resend_period = c.cloud_wait, c.resend_period
        noise = NoiseConfig(depth_coefficient=c.noise.depth_coefficient, dropout=c.noise.dropout, seed=c.noise.seed)
        config = RendererConfig(cameras=self._camera_configs(c), particle_radius=c.particle_radius, arm=c.draw_arm,
                                pedestal=c.pedestal, pedestal_height=c.pedestal_height,
                                pedestal_half_width=c.pedestal_half_width, noise=noise, device=c.device or None)
        self.renderer = DepthRenderer(config, num_envs=1)
        self.renderer.render()  # compiles (or loads) the kernels now, not on the first frame

        self._lock = threading.Condition()  # guards the fields below (never held while rendering)
        self._render_lock = threading.Lock()  # guards the renderer's scene
        self._clouds: collections.deque = collections.deque(maxlen=CLOUD_HISTORY)  # (stamp ns, (N, 3))
        self._pending = None  # (stamp ns, stamp msg, q) of the newest due joint state
        self._next_ns: int | None = None
        self._last_state_ns: int | None = None
        self._last_state_wall = time.monotonic()
        self._last_frame = None  # (stamp msg, depth (C, H, W)) of the newest published frame
        self._stop = threading.Event()
        self.frames = self.skipped = self.rejected = self.resent = self.missing_clouds = 0
        self._last_warned: dict[str, float] = {}

        self._image_pubs, self._info_pubs = [], []
        for cam in self.renderer.cameras:
            self._image_pubs.append(self.create_publisher(Image, f"camera_{cam.name}/depth/image_raw", IMAGE_QOS))
            self._info_pubs.append(self.create_publisher(CameraInfo, f"camera_{cam.name}/depth/camera_info",
                                                         IMAGE_QOS))
        self.create_subscription(JointState, "joint_states", self._on_joint_state, STATE_QOS)
        self.create_subscription(PointCloud2, "regolith/points", self._on_cloud, CLOUD_READER_QOS)
        self.create_subscription(Heightfield, "terrain", self._on_terrain, LATCHED_QOS)
        self.create_subscription(ToolGeometry, "tool/geometry", self._on_tool, LATCHED_QOS)
        self.create_subscription(Episode, "episode", self._on_episode, LATCHED_QOS)

        self._worker = threading.Thread(target=self._render_loop, name="depth_render", daemon=True)
        self._worker.start()

    def _camera_configs(self, c: DepthCameraConfig) -> tuple[CameraConfig, ...]:
        """Each camera of c.cameras: the config's (front, side) or, for another name, its own
        `<name>.*` parameters, declared here (position and look_at required)."""
        configs = []
        for name in c.cameras:
            params = getattr(c, name, None)
            if not isinstance(params, CameraParameters):
                params = self._declare_camera(name)
            configs.append(CameraConfig(name=name, width=c.width, height=c.height, **dataclasses.asdict(params)))
        return tuple(configs)

    def _declare_camera(self, name: str) -> CameraParameters:
        values = {}
        for f in dataclasses.fields(CameraParameters):
            if f.name in ("position", "look_at"):
                # no default; any type: the rule checks it (and takes [1, 0, 0.5] for floats)
                value = self.declare_parameter(f"{name}.{f.name}", None,
                                               ParameterDescriptor(dynamic_typing=True, read_only=True)).value
                if value is None:
                    raise ValueError(f"camera {name!r} is not a default camera: set {name}.{f.name}")
                values[f.name] = tuple(DEPTH_CAMERA.value(f"{name}.{f.name}", value))
            else:
                default = getattr(CameraParameters(), f.name)
                value = declare(self, f"{name}.{f.name}", list(default) if isinstance(default, tuple) else default,
                                DEPTH_CAMERA)
                values[f.name] = tuple(value) if isinstance(default, tuple) else value
        return CameraParameters(**values)

    # ------------------------------------------------------------------------------ input
    def _reject(self, what: str, err: Exception) -> None:
        """Log a skipped input, at most once a second per kind (rclpy throttles per call site, which
        would let one flood of bad clouds hide every bad joint state)."""
        self.rejected += 1
        now = time.monotonic()
        if now - self._last_warned.get(what, -1e9) >= 1.0:
            self._last_warned[what] = now
            self.get_logger().warn(f"skipped {what} (#{self.rejected} rejected inputs): {err}")

    def _on_joint_state(self, msg: JointState) -> None:
        try:
            index = {n: i for i, n in enumerate(msg.name)}
            missing = [n for n in self.joint_names if n not in index]
            if missing or len(msg.position) != len(msg.name):
                raise ValueError(f"joint state lacks {missing} or has {len(msg.position)} positions "
                                 f"for {len(msg.name)} names")
            q = np.array([msg.position[index[n]] for n in self.joint_names], dtype=np.float64)
            if not np.all(np.isfinite(q)):
                raise ValueError(f"non-finite joint positions {q.tolist()}")
        except ValueError as err:
            self._reject("joint state", err)
            return
        t_ns = stamp_to_ns(msg.header.stamp)
        with self._lock:
            self._last_state_wall = time.monotonic()
            if self._last_state_ns is not None and t_ns < self._last_state_ns:
                self._next_ns = None  # time went back: a restarted simulator or a replay, start over
            self._last_state_ns = t_ns
            if self._next_ns is not None and t_ns < self._next_ns:
                return
            self._next_ns = t_ns + 1 if self.period_ns == 0 else (t_ns // self.period_ns + 1) * self.period_ns
            if self._pending is not None:
                self.skipped += 1
            self._pending = (t_ns, msg.header.stamp, q)
            self._lock.notify_all()

    def _on_cloud(self, msg: PointCloud2) -> None:
        try:
            if msg.header.frame_id != self.world_frame:
                raise ValueError(f"frame {msg.header.frame_id!r}, expected {self.world_frame!r}")
            points = cloud_to_points(msg)
        except ValueError as err:
            self._reject("point cloud", err)
            return
        points = points[np.all(np.isfinite(points), axis=1)]  # unorganized clouds may carry NaN holes
        t_ns = stamp_to_ns(msg.header.stamp)
        with self._lock:
            if self._clouds and t_ns < self._clouds[-1][0]:
                self._clouds.clear()  # time went back: the old clouds belong to another run (a restart)
            self._clouds.append((t_ns, points))
            self._lock.notify_all()

    def _on_episode(self, msg: Episode) -> None:
        """A new episode (the simulator's latched /episode, before its first state): the earlier
        episodes' clouds are dropped, and its first state gets a frame, then every 1/rate."""
        start = stamp_to_ns(msg.header.stamp)
        with self._lock:
            kept = [cloud for cloud in self._clouds if cloud[0] >= start]
            self._clouds.clear()
            self._clouds.extend(kept)
            if self._last_state_ns is None or self._last_state_ns < start:  # (none of its states yet)
                self._next_ns = start
        self.get_logger().info(f"episode {msg.episode_id} from t={start * 1e-9:.3f} s (tool {msg.tool!r})")

    def _on_terrain(self, msg: Heightfield) -> None:
        try:
            if msg.header.frame_id != self.world_frame:
                raise ValueError(f"frame {msg.header.frame_id!r}, expected {self.world_frame!r}")
            terrain = heightfield_from_msg(msg)
            with self._render_lock:
                self.renderer.set_terrain(0, terrain)
        except ValueError as err:
            self._reject("terrain", err)
            return
        self.get_logger().info(f"terrain: {msg.width} x {msg.height} samples, {msg.cell_size * 1e3:.1f} mm cells")

    def _on_tool(self, msg: ToolGeometry) -> None:
        try:
            if msg.header.frame_id not in (self.flange_frame, ""):
                raise ValueError(f"tool in frame {msg.header.frame_id!r}; only the flange "
                                 f"{self.flange_frame!r} is supported")
            vertices, faces = tool_mesh_arrays(msg)
            with self._render_lock:
                self.renderer.set_tool(0, vertices, faces)
        except ValueError as err:
            self._reject("tool geometry", err)
            return
        self.get_logger().info(f"tool {msg.name!r}: {len(vertices)} vertices, {len(faces)} triangles")

    # ------------------------------------------------------------------------------ rendering
    def _cloud_known(self, t_ns: int) -> bool:
        return bool(self._clouds) and self._clouds[-1][0] >= t_ns

    def _cloud_for(self, t_ns: int):
        """The newest cloud not newer than t_ns (None: none yet)."""
        for stamp, points in reversed(self._clouds):
            if stamp <= t_ns:
                return points
        return None

    def _render_loop(self) -> None:
        while not self._stop.is_set():
            with self._lock:
                while self._pending is None and not self._stop.is_set():
                    self._lock.wait(0.1)
                    if self._pending is None and self._resend_due():
                        self._lock.release()
                        try:
                            self._publish(*self._last_frame)
                        except Exception:
                            if not self.context.ok():
                                return  # shutting down mid-resend (see the render path below)
                            raise
                        finally:
                            self._lock.acquire()
                        self.resent += 1
                        self._last_state_wall = time.monotonic()  # again after one more period
                if self._stop.is_set():
                    return
                t_ns, stamp, q = self._pending
                self._pending = None
                # The cloud this frame shows is the newest one not newer than the state; it is known
                # once one stamped t or later has come (one publisher, in stamp order, reliable):
                # rendering before that would show whichever cloud happened to arrive first.
                deadline = time.monotonic() + self.cloud_wait
                while (self.cloud_wait > 0 and not self._cloud_known(t_ns)
                       and time.monotonic() < deadline and not self._stop.is_set()):
                    self._lock.wait(min(0.01, max(deadline - time.monotonic(), 0.0)))
                if self.cloud_wait > 0 and not self._cloud_known(t_ns) and not self._stop.is_set():
                    self.missing_clouds += 1
                    self.get_logger().warn(
                        f"no cloud stamped t={t_ns * 1e-9:.3f} s or later within cloud_wait {self.cloud_wait} s "
                        f"(#{self.missing_clouds}); rendering the newest older one", throttle_duration_sec=2.0)
                points = self._cloud_for(t_ns)
            try:
                with self._render_lock:
                    depth = self.renderer.render(q, None if points is None or len(points) == 0 else points[None])[0]
            except ValueError as err:  # the inputs were checked; this is a last line of defence
                self._reject("frame", err)
                continue
            try:
                self._publish(stamp, depth)
            except Exception:
                if not self.context.ok():
                    return  # shutting down (SIGINT ends the context before this thread is stopped)
                raise
            self._last_frame = (stamp, depth)
            self.frames += 1
            if self.frames == 1:
                self.get_logger().info(f"first frame at t={t_ns * 1e-9:.3f} s")

    def _resend_due(self) -> bool:
        return (self.resend_period > 0 and self._last_frame is not None
                and time.monotonic() - self._last_state_wall > self.resend_period)

    def _publish(self, stamp, depth: np.ndarray) -> None:
        for c, cam in enumerate(self.renderer.cameras):
            self._image_pubs[c].publish(depth_image(depth[c], stamp, cam.frame_id))
            self._info_pubs[c].publish(camera_info(cam, stamp))

    def stop(self) -> None:
        self._stop.set()
        with self._lock:
            self._lock.notify_all()
        self._worker.join(timeout=5.0)


def _ready(node: DepthCameraNode) -> None:
    cams = ", ".join(f"{c.name} {c.width}x{c.height}" for c in node.renderer.cameras)
    rate = f"{1e9 / node.period_ns:g} Hz of sim time" if node.period_ns else "every joint state"
    node.get_logger().info(f"depth camera ready: {cams} on {node.renderer.device}, {rate}")


def _stopped(node: DepthCameraNode, executor) -> None:
    node.stop()
    node.get_logger().info(f"done: {node.frames} frames, {node.skipped} skipped, "
                           f"{node.rejected} rejected inputs, {node.resent} frames sent again")


def main(args=None) -> int:
    # rclpy's signal handling, as before: Ctrl-C ends the spin (the render thread checks the context)
    return run_node(DepthCameraNode, args, name="depth_camera", on_ready=_ready, on_stop=_stopped,
                    own_signals=False)


if __name__ == "__main__":
    main()
