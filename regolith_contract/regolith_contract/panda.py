"""The Franka Emika Panda as this project uses it: names, datasheet limits, the tool point, the
default posture and the arm-only URDF.

One description serves the simulator (MuJoCo), the controller (Pinocchio) and the renderer: the
example-robot-data URDF with the hand and fingers removed, so the procedural tool mounts directly on
the flange (panda_link8), as in the paper. (Finding it needs only the standard library; the wheel
itself is a requirement of whoever builds a model from it.)
"""

from __future__ import annotations

import functools
import sys
import sysconfig
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

JOINT_NAMES = tuple(f"panda_joint{i}" for i in range(1, 8))
LINK_NAMES = tuple(f"panda_link{i}" for i in range(0, 8))
FLANGE_LINK = "panda_link8"
BASE_LINK = "panda_link0"
# The tool point the policy observes, the controller moves and the reward measures: 0.1 m along the
# flange's z axis for every tool (SRB's end-effector frame), so that neither the observation nor the
# action's meaning tells the tool's geometry. A tool's own cutting edge (Tool.tool_center_point) is in
# its description only (regolith_msgs/ToolGeometry), for the scripted baseline and the renderer.
TOOL_POINT = np.array([0.0, 0.0, 0.1])

# Datasheet limits (the joints' equal to the URDF's).
Q_MIN = np.array([-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973])
Q_MAX = np.array([2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973])
QD_MAX = np.array([2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61])
TAU_MAX = np.array([87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0])
QDD_MAX = np.array([15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0])  # rad/s^2, joint accelerations
TAU_RATE_MAX = 1000.0  # Nm/s per joint
TCP_VELOCITY_MAX = 1.7  # m/s, Cartesian translation
TCP_ANGULAR_VELOCITY_MAX = 2.5  # rad/s, Cartesian rotation
TCP_ACCELERATION_MAX = 13.0  # m/s^2
TCP_ANGULAR_ACCELERATION_MAX = 25.0  # rad/s^2

# Default posture: the flange points straight down about 0.5 m in front of the base.
Q_DEFAULT = np.array([0.0, 0.1, 0.0, -2.0, 0.0, 2.1, np.pi / 4])


_URDF_RELATIVE = "example-robot-data/robots/panda_description"
PACKAGE_URL = f"package://{_URDF_RELATIVE}"  # the URDF's mesh URLs start so; description_dir() is where they lead
_DROPPED_LINKS = {"panda_hand", "panda_hand_tcp", "panda_leftfinger", "panda_rightfinger"}


@functools.lru_cache(maxsize=1)
def description_dir() -> Path:
    """panda_description of the example-robot-data wheel (a cmeel prefix inside site-packages, or
    inside a folder on sys.path: wheels unpacked into a PYTHONPATH folder, as on the GPU machine)."""
    site_dirs = [sysconfig.get_paths()[k] for k in ("purelib", "platlib")] + [p for p in sys.path if p]
    candidates = list(dict.fromkeys(Path(p) / "cmeel.prefix/share" / _URDF_RELATIVE for p in site_dirs))
    candidates += [Path(p) / "share" / _URDF_RELATIVE for p in ("/opt/openrobots", "/usr")]
    for path in candidates:
        if (path / "urdf/panda.urdf").is_file():
            return path
    raise FileNotFoundError("example-robot-data's panda_description not found; "
                            "pip install example-robot-data (looked in: "
                            + ", ".join(map(str, candidates)) + ")")


@functools.lru_cache(maxsize=2)
def arm_urdf(mesh_urls: str = "file") -> str:
    """The Panda URDF without hand and fingers, with absolute mesh paths (mesh_urls='file'), or with
    the wheel's package:// URLs left as they are (mesh_urls='package': for a viewer that fetches the
    meshes by URL, as Foxglove does through the live bridge; PACKAGE_URL is their prefix)."""
    if mesh_urls not in ("file", "package"):
        raise ValueError(f"mesh_urls must be 'file' or 'package', not {mesh_urls!r}")
    root_dir = description_dir()
    robot = ET.parse(root_dir / "urdf/panda.urdf").getroot()
    for element in list(robot):
        dropped_link = element.tag == "link" and element.get("name") in _DROPPED_LINKS
        dropped_joint = element.tag == "joint" and element.find("child").get("link") in _DROPPED_LINKS
        if dropped_link or dropped_joint:
            robot.remove(element)
    if mesh_urls == "file":
        for mesh in robot.iter("mesh"):
            mesh.set("filename", mesh.get("filename").replace(PACKAGE_URL, str(root_dir)))
    return ET.tostring(robot, encoding="unicode")


def normalize_joint_positions(q: np.ndarray) -> np.ndarray:
    """Joint positions mapped affinely onto [-1, 1] by the joint limits."""
    return 2.0 * (np.asarray(q) - Q_MIN) / (Q_MAX - Q_MIN) - 1.0
