"""The depth camera node's messages: a Heightfield read as the renderer's HeightField, a depth frame
written as a 32FC1 Image (metres, REP 118) and a camera's CameraInfo (message types only, no node)."""

from __future__ import annotations

import sys

import numpy as np
from sensor_msgs.msg import CameraInfo, Image

from regolith_msgs.msg import Heightfield
from regolith_sim.render import HeightField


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
