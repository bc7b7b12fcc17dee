"""Rotations as the graph's messages carry them: unit quaternions (x, y, z, w), rotation vectors and
the 6D representation the observation uses. Plain numpy, bit for bit what the controller computed
with Pinocchio (Eigen's matrix-to-quaternion), so moving a node onto these changes no recorded value;
scipy's Rotation checks them in the tests."""

from __future__ import annotations

import math

import numpy as np


def matrix_quaternion(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (x, y, z, w) of a rotation matrix, w >= 0 (Eigen's algorithm: the largest
    of w, x, y, z first, for accuracy)."""
    m = np.asarray(R, dtype=float)
    q = np.empty(4)  # x, y, z, w
    t = m[0, 0] + (m[1, 1] + m[2, 2])  # summed in the order Eigen does (bit for bit)
    if t > 0.0:
        t = math.sqrt(t + 1.0)
        q[3] = 0.5 * t
        t = 0.5 / t
        q[0] = (m[2, 1] - m[1, 2]) * t
        q[1] = (m[0, 2] - m[2, 0]) * t
        q[2] = (m[1, 0] - m[0, 1]) * t
    else:
        i = 0
        if m[1, 1] > m[0, 0]:
            i = 1
        if m[2, 2] > m[i, i]:
            i = 2
        j, k = (i + 1) % 3, (i + 2) % 3
        t = math.sqrt(m[i, i] - m[j, j] - m[k, k] + 1.0)
        q[i] = 0.5 * t
        t = 0.5 / t
        q[3] = (m[k, j] - m[j, k]) * t
        q[j] = (m[j, i] + m[i, j]) * t
        q[k] = (m[k, i] + m[i, k]) * t
    return -q if q[3] < 0 else q


def quaternion_matrix(xyzw) -> np.ndarray:
    """Rotation matrix of a unit quaternion (x, y, z, w)."""
    x, y, z, w = xyzw
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def rotvec_to_quaternion(r: np.ndarray) -> tuple[float, float, float, float]:
    """Unit quaternion (x, y, z, w) of a rotation vector (axis times angle, rad)."""
    angle = float(np.linalg.norm(r))
    if angle < 1e-12:
        return 0.0, 0.0, 0.0, 1.0
    axis = r / angle
    s = np.sin(angle / 2)
    return float(axis[0] * s), float(axis[1] * s), float(axis[2] * s), float(np.cos(angle / 2))


def rotation_6d(R: np.ndarray) -> np.ndarray:
    """The 6D rotation representation: the first two columns of the rotation matrix."""
    return np.concatenate([R[:, 0], R[:, 1]])
