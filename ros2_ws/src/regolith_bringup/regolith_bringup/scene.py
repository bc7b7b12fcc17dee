"""What Foxglove's 3D panel draws of the robot and its scene, from plain numbers (no ROS): the Panda's
frames from joint positions (PandaFrames, the URDF's own tree), the tool's mesh and the terrain as
triangle lists (tool_scene, terrain_scene). The live bridge (nodes/foxglove_bridge.py) feeds them
from /joint_states, /tool/geometry and /terrain and logs the results on Foxglove channels.

Frames: `world` is the robot base (panda_link0, identity), as everywhere in this project; then one
transform per URDF joint, parent link -> child link (panda_link7 -> panda_link8 is the fixed
flange), so Foxglove's URDF layer (/robot_description) finds every link it draws; and `tcp`, the
tool point the policy observes and the controller moves (panda.TOOL_POINT on the flange).
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from typing import NamedTuple, Sequence

import numpy as np
import pinocchio as pin
from foxglove.messages import (
    Color,
    FrameTransform,
    FrameTransforms,
    KeyValuePair,
    Point3,
    Pose,
    Quaternion,
    SceneEntity,
    SceneUpdate,
    Timestamp,
    TriangleListPrimitive,
    Vector3,
)

from regolith_contract import panda

WORLD_FRAME = "world"
TCP_FRAME = "tcp"  # the controller model's name for it too
TOOL_COLOR = (0.85, 0.55, 0.15, 1.0)  # orange: the scoop stands out against the grey regolith
TERRAIN_LOW, TERRAIN_HIGH = np.array([0.35, 0.33, 0.30]), np.array([0.85, 0.82, 0.76])  # by height


class Frame(NamedTuple):
    parent: str
    child: str
    translation: np.ndarray  # (3,) m, the child's origin in the parent frame
    rotation: np.ndarray  # (4,) unit quaternion x, y, z, w: the child's axes in the parent frame


def _identity() -> np.ndarray:
    return np.array([0.0, 0.0, 0.0, 1.0])


def timestamp(ns: int) -> Timestamp:
    sec, nsec = divmod(int(ns), 1_000_000_000)
    return Timestamp(sec=sec, nsec=nsec)


class PandaFrames:
    """Forward kinematics of the arm (Pinocchio, the URDF the simulator and the controller use)."""

    def __init__(self, urdf: str | None = None, world_frame: str = WORLD_FRAME, tool_point=panda.TOOL_POINT):
        urdf = panda.arm_urdf() if urdf is None else urdf
        self.model = pin.buildModelFromXML(urdf)
        self.data = self.model.createData()
        self.world_frame = world_frame
        self.joint_names = tuple(self.model.names[1:])  # the moving joints, in q's order
        # Pinocchio keeps the links as BODY frames but not which joint joins which two: the URDF says
        robot = ET.fromstring(urdf)
        self.edges = [(j.find("parent").get("link"), j.find("child").get("link")) for j in robot.iter("joint")]
        children = {child for _, child in self.edges}
        roots = [parent for parent, _ in self.edges if parent not in children]
        self.base = roots[0] if roots else panda.BASE_LINK
        self._frame_ids = {link: self.model.getFrameId(link, pin.BODY) for edge in self.edges for link in edge}
        self.tool_point = np.array(tool_point, dtype=float)

    def positions(self, names: Sequence[str], positions: Sequence[float]) -> np.ndarray:
        """q in the model's joint order from (name, position) pairs in any order. ValueError for a
        name the arm does not have, one missing or given twice, or a position that is not finite."""
        names = list(names)
        values = np.asarray(positions, dtype=float).reshape(-1)
        if len(names) != len(values):
            raise ValueError(f"{len(names)} joint names but {len(values)} positions")
        unknown = [n for n in names if n not in self.joint_names]
        if unknown:
            raise ValueError(f"unknown joint(s) {unknown}; the arm's are {list(self.joint_names)}")
        if len(set(names)) != len(names):
            raise ValueError(f"joint names given twice: {names}")
        missing = [n for n in self.joint_names if n not in names]
        if missing:
            raise ValueError(f"no position for joint(s) {missing}")
        if not np.all(np.isfinite(values)):
            raise ValueError(f"joint positions must be finite, got {values.tolist()}")
        index = {n: i for i, n in enumerate(names)}
        return np.array([values[index[n]] for n in self.joint_names])

    def frames(self, names: Sequence[str], positions: Sequence[float]) -> list[Frame]:
        """world -> base, each URDF joint's parent -> child at these joint positions, flange -> tcp."""
        q = self.positions(names, positions)
        pin.framesForwardKinematics(self.model, self.data, q)
        out = [Frame(self.world_frame, self.base, np.zeros(3), _identity())]
        for parent, child in self.edges:
            relative = self.data.oMf[self._frame_ids[parent]].actInv(self.data.oMf[self._frame_ids[child]])
            xyz_quat = pin.SE3ToXYZQUAT(relative)  # x, y, z, qx, qy, qz, qw
            out.append(Frame(parent, child, xyz_quat[:3].copy(), xyz_quat[3:].copy()))
        return out + [Frame(panda.FLANGE_LINK, TCP_FRAME, self.tool_point.copy(), _identity())]


def frame_transforms(frames: Sequence[Frame], stamp_ns: int) -> FrameTransforms:
    """Foxglove's message of `frames`, all at one time (the joint states' stamp)."""
    t = timestamp(stamp_ns)
    return FrameTransforms(transforms=[FrameTransform(
        timestamp=t, parent_frame_id=f.parent, child_frame_id=f.child,
        translation=Vector3(x=float(f.translation[0]), y=float(f.translation[1]), z=float(f.translation[2])),
        rotation=Quaternion(x=float(f.rotation[0]), y=float(f.rotation[1]), z=float(f.rotation[2]),
                            w=float(f.rotation[3]))) for f in frames])


def _points(vertices: np.ndarray) -> list[Point3]:
    return [Point3(x=x, y=y, z=z) for x, y, z in np.asarray(vertices, dtype=float).tolist()]


def _check_mesh(vertices: np.ndarray, triangles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    vertices = np.asarray(vertices, dtype=float).reshape(-1, 3)
    triangles = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
    if len(vertices) == 0 or len(triangles) == 0 or triangles.min() < 0 or triangles.max() >= len(vertices):
        raise ValueError(f"mesh inconsistent: {len(vertices)} vertices, {len(triangles)} triangles")
    if not np.all(np.isfinite(vertices)):
        raise ValueError("mesh has non-finite vertices")
    return vertices, triangles


def tool_scene(vertices, triangles, frame_id: str = panda.FLANGE_LINK, stamp_ns: int = 0,
               name: str = "tool") -> SceneUpdate:
    """The tool's mesh (vertices (V, 3) m, triangles (F, 3) indices, in `frame_id`: the flange) as one
    entity, locked to its frame so that it moves with the arm; `name` (the tool's) in its metadata.
    ValueError for a broken mesh."""
    vertices, triangles = _check_mesh(vertices, triangles)
    mesh = TriangleListPrimitive(pose=Pose(position=Vector3(), orientation=Quaternion(w=1.0)),
                                 points=_points(vertices), color=Color(**dict(zip("rgba", TOOL_COLOR))),
                                 indices=triangles.reshape(-1).tolist())
    return SceneUpdate(entities=[SceneEntity(timestamp=timestamp(stamp_ns), frame_id=frame_id, id="tool",
                                             frame_locked=True, triangles=[mesh],
                                             metadata=[KeyValuePair(key="name", value=name)])])


def heights_grid(heights: Sequence[float], width: int, height: int) -> np.ndarray:
    """regolith_msgs/Heightfield's flat heights (heights[iy * width + ix]) as (height, width) rows."""
    flat = np.asarray(heights, dtype=np.float64).reshape(-1)
    if width < 2 or height < 2 or len(flat) != width * height:
        raise ValueError(f"heightfield of {width} x {height} samples has {len(flat)} heights")
    return flat.reshape(height, width)


def terrain_mesh(origin, cell: float, heights) -> tuple[np.ndarray, np.ndarray]:
    """A heightfield (heights (ny, nx): z at x = origin[0] + ix cell, y = origin[1] + iy cell, as the
    simulator's) as vertices (ny nx, 3), vertex iy * nx + ix, and two triangles per cell (counter-
    clockwise seen from above, so the surface faces +z). ValueError for a grid that is not one."""
    heights = np.asarray(heights, dtype=np.float64)
    cell = float(cell)
    if heights.ndim != 2 or min(heights.shape) < 2:
        raise ValueError(f"heights must be (ny, nx) with nx, ny >= 2, got shape {heights.shape}")
    if not (math.isfinite(cell) and cell > 0) or not np.all(np.isfinite(heights)) \
            or not np.all(np.isfinite(np.asarray(origin, dtype=float)[:2])):
        raise ValueError("terrain cell size, origin and heights must be finite (cell > 0)")
    ny, nx = heights.shape
    iy, ix = np.mgrid[0:ny, 0:nx]
    vertices = np.stack([origin[0] + ix * cell, origin[1] + iy * cell, heights], axis=-1).reshape(-1, 3)
    v00 = (iy[:-1, :-1] * nx + ix[:-1, :-1]).reshape(-1)  # each cell's corner at its lowest x and y
    v10, v01, v11 = v00 + 1, v00 + nx, v00 + nx + 1
    triangles = np.concatenate([np.stack([v00, v10, v11], -1), np.stack([v00, v11, v01], -1)])
    return vertices, triangles


def terrain_scene(origin, cell: float, heights, frame_id: str = WORLD_FRAME, stamp_ns: int = 0) -> SceneUpdate:
    """The terrain as one triangle-list entity, shaded from dark (lowest) to light (highest) so the
    pile reads in any light."""
    vertices, triangles = terrain_mesh(origin, cell, heights)
    z = vertices[:, 2]
    span = float(z.max() - z.min())
    shade = (z - z.min()) / span if span > 0 else np.zeros_like(z)
    rgb = TERRAIN_LOW + shade[:, None] * (TERRAIN_HIGH - TERRAIN_LOW)
    colors = [Color(r=r, g=g, b=b, a=1.0) for r, g, b in rgb.tolist()]
    surface = TriangleListPrimitive(pose=Pose(position=Vector3(), orientation=Quaternion(w=1.0)),
                                    points=_points(vertices), colors=colors, indices=triangles.reshape(-1).tolist())
    return SceneUpdate(entities=[SceneEntity(timestamp=timestamp(stamp_ns), frame_id=frame_id, id="terrain",
                                             frame_locked=True, triangles=[surface])])
