"""What a policy observes: the 23-float proprioceptive vector and the depth images' uint8 encoding.

The same functions serve the in-process environment (regolith_sim.task, regolith_policy.env) and
the policy node (joint_states + ee_pose, the cameras' 32FC1 images), so an agent trained in one acts
the same in the other.

Proprioception (float32, 23), in order (PROPRIO_LAYOUT):
    0..6    joint positions normalized to [-1, 1] by the joint limits (panda.Q_MIN, Q_MAX)
    7..13   measured joint torques, Nm
    14..16  the tool point's position (panda.TOOL_POINT on the flange), base frame, m
    17..22  the flange's rotation, 6D (the first two columns of its matrix), base frame
No privileged information (tool geometry, material).

Depth (uint8, (H, W, 1) per camera): depth d (metres of z, REP 118) inside [near, far] maps
linearly to 1..255 (near -> 1, far -> 255); no return (+inf) and anything beyond far read 255, too
close (-inf) and anything nearer than near read 1, invalid (NaN) reads 0. The default range covers
what the two default cameras see of the pile and the scoop (about 0.4-1.2 m away; the ground farther
back, up to 2.9 m, saturates) at under 5 mm per level: the cameras' own 0.05-3 m would give 12 mm,
coarser than a scoop's bite.
"""

from __future__ import annotations

import numpy as np

from regolith_contract.panda import normalize_joint_positions
from regolith_contract.rotations import rotation_6d

PROPRIO_LAYOUT = (("joint_positions", 7), ("joint_torques", 7), ("tool_position", 3), ("tool_rotation_6d", 6))
OBSERVATION_SIZE = sum(n for _, n in PROPRIO_LAYOUT)  # 23
PROPRIO_SLICES = {}
_start = 0
for _name, _n in PROPRIO_LAYOUT:
    PROPRIO_SLICES[_name] = slice(_start, _start + _n)
    _start += _n
del _start, _name, _n

DEPTH_RANGE = (0.3, 1.5)  # m
# The depth inputs depth0, depth1, ... come from these cameras in this order (regolith_sim.render's
# default_cameras; the policy node's `cameras` parameter).
DEFAULT_CAMERAS = ("front", "side")


def proprio_observation(q: np.ndarray, tau: np.ndarray, tcp: np.ndarray, R: np.ndarray) -> np.ndarray:
    """The paper's proprioceptive observation (23,) from joint positions q (7,), measured torques tau
    (7,), the tool point tcp (3,) and the flange rotation R (3, 3), base frame (see the docstring)."""
    return np.concatenate([normalize_joint_positions(q), tau, tcp, rotation_6d(R)]).astype(np.float32)


def depth_observation(depth: np.ndarray, depth_range: tuple[float, float] = DEPTH_RANGE) -> np.ndarray:
    """(..., H, W) float depth in metres -> (..., H, W, 1) uint8 (see the module docstring)."""
    near, far = float(depth_range[0]), float(depth_range[1])
    if not (np.isfinite(near) and np.isfinite(far) and 0.0 <= near < far):
        raise ValueError(f"depth range must be 0 <= near < far < inf, got {depth_range}")
    depth = np.asarray(depth, dtype=np.float32)
    valid = ~np.isnan(depth)
    scaled = 1.0 + 254.0 * (np.clip(np.where(valid, depth, far), near, far) - near) / (far - near)
    out = np.where(valid, np.rint(scaled), 0.0).astype(np.uint8)
    return out[..., None]
