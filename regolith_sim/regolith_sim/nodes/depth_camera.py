"""Depth camera node: the simulated stand-in for the workspace's depth cameras.

Subscribes to what a renderer needs: joint_states (the arm's pose), regolith/points (PointCloud2,
x/y/z float32 in `world`), the latched terrain (Heightfield) and tool/geometry (ToolGeometry, in
the flange frame), and the latched episode (regolith_msgs/Episode). Publishes per camera
camera_<name>/depth/image_raw (sensor_msgs/Image 32FC1, metres, REP 118: +inf no return, -inf too
close, NaN invalid) and camera_<name>/depth/camera_info, in frame camera_<name>_optical_frame,
stamped with the sim time of the joint state it rendered. Which state gets a frame (one per 1/rate of
sim time), which cloud it shows, how long it waits for that cloud (cloud_wait) and when the newest
frame goes again (resend_period) is regolith_sim.depth_frames.FrameSchedule's, and the render thread
around it FrameLoop's (no ROS; it renders at a lower priority than the lockstep nodes): when it falls
behind, it renders the newest due state and skips the ones in between, as a real camera drops frames.
Inputs are taken in batches (spin_in_batches): the node is outside the lockstep loop. Bad input (a
cloud without x/y/z, NaN joints, an inconsistent mesh or heightfield, an unexpected frame) is logged
and skipped. On hardware the real cameras publish the same topics instead.
"""

from __future__ import annotations

import dataclasses
import threading

import numpy as np
from rclpy.node import Node
from sensor_msgs.msg import CameraInfo, Image, JointState, PointCloud2

from regolith_msgs.msg import Episode, Heightfield, ToolGeometry
from regolith_ros.episodes import EpisodeAnnouncements, sim_now_ns
from regolith_ros.parameters import declare_config
from regolith_ros.qos import IMAGE_QOS, LATCHED_QOS, STATE_QOS
from regolith_ros.run import run_node
from regolith_ros.stamps import stamp_to_ns
from regolith_sim.depth_frames import FrameLoop, FrameSchedule, RejectLog, joint_positions, spin_in_batches
from regolith_sim.nodes.camera_messages import camera_info, depth_image, heightfield_from_msg
from regolith_sim.nodes.conversions import cloud_to_points, tool_mesh_arrays
from regolith_sim.nodes.parameters import DEPTH_CAMERA, DepthCameraConfig, declare_cameras
from regolith_sim.render import CameraConfig, DepthRenderer, NoiseConfig, RendererConfig

CLOUD_READER_QOS = IMAGE_QOS  # reliable, keep last 5: more than the simulator's 2, room while rendering


class DepthCameraNode(Node):
    def __init__(self):
        super().__init__("depth_camera")
        c = self.config = declare_config(self, DepthCameraConfig, DEPTH_CAMERA)
        self.joint_names, self.world_frame, self.flange_frame = list(c.joint_names), c.world_frame, c.flange_frame
        noise = NoiseConfig(depth_coefficient=c.noise.depth_coefficient, dropout=c.noise.dropout, seed=c.noise.seed)
        cameras = tuple(CameraConfig(name=name, width=c.width, height=c.height, **dataclasses.asdict(params))
                        for name, params in declare_cameras(self, c).items())
        config = RendererConfig(cameras=cameras, particle_radius=c.particle_radius, arm=c.draw_arm,
                                pedestal=c.pedestal, pedestal_height=c.pedestal_height,
                                pedestal_half_width=c.pedestal_half_width, noise=noise, device=c.device or None)
        self.renderer = DepthRenderer(config, num_envs=1)
        self.renderer.render()  # compiles (or loads) the kernels now, not on the first frame
        self._render_lock = threading.Lock()  # guards the renderer's scene
        self.rejects = RejectLog()
        log = self.get_logger()
        self.frames = FrameLoop(FrameSchedule(c.rate, cloud_wait=c.cloud_wait, resend_period=c.resend_period),
                                self._render, self._publish, reject=self._reject, warn=log.warn, info=log.info,
                                ok=self.context.ok)
        self.schedule = self.frames.schedule

        self._image_pubs, self._info_pubs = [], []
        for cam in self.renderer.cameras:
            self._image_pubs.append(self.create_publisher(Image, f"camera_{cam.name}/depth/image_raw", IMAGE_QOS))
            self._info_pubs.append(self.create_publisher(CameraInfo, f"camera_{cam.name}/depth/camera_info",
                                                         IMAGE_QOS))
        self.taken = 0  # inputs handled (spin_in_batches)
        self._states = self.create_subscription(JointState, "joint_states", self._on_joint_state, STATE_QOS)
        self.create_subscription(PointCloud2, "regolith/points", self._on_cloud, CLOUD_READER_QOS)
        self.create_subscription(Heightfield, "terrain", self._on_terrain, LATCHED_QOS)
        self.create_subscription(ToolGeometry, "tool/geometry", self._on_tool, LATCHED_QOS)
        self.episodes = EpisodeAnnouncements()  # which /episode messages are taken (garbage is not)
        self.create_subscription(Episode, "episode", self._on_episode, LATCHED_QOS)
        self.frames.start()

    # ------------------------------------------------------------------------------ input
    def _reject(self, what: str, err: Exception) -> None:
        line = self.rejects(what, err)
        if line:
            self.get_logger().warn(line)

    def _on_joint_state(self, msg: JointState) -> None:
        self._joint_state(msg)
        with self._states.handle:  # and every one queued behind it (in order): one wait per batch
            while (taken := self._states.handle.take_message(JointState, False)) is not None:
                self._joint_state(taken[0])

    def _joint_state(self, msg: JointState) -> None:
        self.taken += 1
        self.episodes.state(stamp_to_ns(msg.header.stamp))
        try:
            q = joint_positions(msg.name, msg.position, self.joint_names)
        except ValueError as err:
            self._reject("joint state", err)
            return
        self.frames.state(stamp_to_ns(msg.header.stamp), (msg.header.stamp, q))

    def _on_cloud(self, msg: PointCloud2) -> None:
        self.taken += 1
        try:
            if msg.header.frame_id != self.world_frame:
                raise ValueError(f"frame {msg.header.frame_id!r}, expected {self.world_frame!r}")
            points = cloud_to_points(msg)
        except ValueError as err:
            self._reject("point cloud", err)
            return
        points = points[np.all(np.isfinite(points), axis=1)]  # unorganized clouds may carry NaN holes
        self.frames.cloud(stamp_to_ns(msg.header.stamp), points)

    def _on_episode(self, msg: Episode) -> None:
        """The simulator's latched /episode, before its first state (FrameSchedule.episode)."""
        try:
            start = self.episodes.take(msg, sim_now_ns(self.get_clock()))
        except ValueError as err:  # garbage: the episode going on goes on
            self.get_logger().error(str(err))
            return
        self.frames.episode(start)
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

    # ------------------------------------------------------------------------------ rendering (FrameLoop's thread)
    def _render(self, data, points) -> np.ndarray:
        with self._render_lock:
            return self.renderer.render(data[1], None if points is None or len(points) == 0 else points[None])[0]

    def _publish(self, data, depth: np.ndarray) -> None:
        stamp = data[0]
        for c, cam in enumerate(self.renderer.cameras):
            self._image_pubs[c].publish(depth_image(depth[c], stamp, cam.frame_id))
            self._info_pubs[c].publish(camera_info(cam, stamp))

    def stop(self) -> None:
        self.frames.stop()


def _ready(node: DepthCameraNode) -> None:
    cams = ", ".join(f"{c.name} {c.width}x{c.height}" for c in node.renderer.cameras)
    period_ns = node.schedule.period_ns
    rate = f"{1e9 / period_ns:g} Hz of sim time" if period_ns else "every joint state"
    node.get_logger().info(f"depth camera ready: {cams} on {node.renderer.device}, {rate}")


def _stopped(node: DepthCameraNode, executor) -> None:
    node.stop()
    s = node.schedule
    node.get_logger().info(f"done: {s.frames} frames, {s.skipped} skipped, "
                           f"{node.rejects.rejected} rejected inputs, {s.resent} frames sent again")


def main(args=None) -> int:
    # rclpy's signal handling, as before: Ctrl-C ends the spin (the render thread checks the context)
    return run_node(DepthCameraNode, args, name="depth_camera", on_ready=_ready, on_stop=_stopped,
                    own_signals=False, spin=_spin)


def _spin(node: DepthCameraNode, executor, stop) -> int:
    spin_in_batches(lambda timeout: executor.spin_once(timeout_sec=timeout), node.context.ok, lambda: node.taken, stop)
    return 0


if __name__ == "__main__":
    main()
