"""What the controller node keeps of the joint states it answers (no ROS): the joints in the
controller's order, and the tool poses of recent states by stamp."""

from __future__ import annotations

import collections
import math

import numpy as np

from regolith_osc_controller.osc import StateError


class JointOrder:
    """(q, qd) in the controller's joint order from a JointState's names, positions and velocities
    (any order, extra joints allowed); the index is worked out once per list of names."""

    def __init__(self, joint_names):
        self.joint_names = tuple(joint_names)
        self._cache: tuple[tuple[str, ...], np.ndarray] | None = None

    def vectors(self, names, position, velocity) -> tuple[np.ndarray, np.ndarray]:
        names = tuple(names)
        if len(position) != len(names) or len(velocity) != len(names):
            raise StateError(f"JointState has {len(names)} names, {len(position)} positions and "
                             f"{len(velocity)} velocities")
        if self._cache is None or self._cache[0] != names:
            if len(set(names)) != len(names):
                raise StateError(f"JointState has duplicate names {list(names)}")
            missing = [n for n in self.joint_names if n not in names]
            if missing:
                raise StateError(f"JointState lacks joints {missing} (has {list(names)})")
            self._cache = (names, np.array([names.index(n) for n in self.joint_names]))
        index = self._cache[1]
        q = np.asarray(position, dtype=float)[index]
        qd = np.asarray(velocity, dtype=float)[index]
        if not (np.isfinite(q).all() and np.isfinite(qd).all()):
            raise StateError(f"non-finite joint state q={q.tolist()} qd={qd.tolist()}")
        return q, qd


class PoseHistory:
    """Tool poses (p, R) of recent joint states by stamp (ns): a command's displacement applies to the
    pose at its stamp (the observation it answers) when known. As many as a command may be old
    (command_timeout + command_future_tolerance at physics_rate_hz), plus one."""

    def __init__(self, length: int):
        self.length = int(length)
        self._poses: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._stamps: collections.deque[int] = collections.deque()

    @classmethod
    def for_config(cls, config) -> "PoseHistory":
        return cls(max(1, int(math.ceil((config.command_timeout + config.command_future_tolerance)
                                        * config.physics_rate_hz)) + 1))

    def __contains__(self, t_ns: int) -> bool:
        return t_ns in self._poses

    def get(self, t_ns: int, default=None):
        return self._poses.get(t_ns, default)

    def put(self, t_ns: int, p: np.ndarray, R: np.ndarray) -> None:
        if t_ns not in self._poses:
            self._stamps.append(t_ns)
            while len(self._stamps) > self.length:
                self._poses.pop(self._stamps.popleft(), None)
        self._poses[t_ns] = (p, R)

    def clear(self) -> None:
        self._poses.clear()
        self._stamps.clear()
