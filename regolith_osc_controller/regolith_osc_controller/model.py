"""Pinocchio model of the Panda with its tool: the same URDF as the simulator, arm joints only.

The tool center point (TCP) is a frame at `tcp_offset` from the flange (panda_link8, flange axes);
the tool's mass, center of mass and inertia are added to panda_joint7's body as a payload. All poses,
Jacobians and velocities are in the base frame (panda_link0) with rows [linear; angular]
(pin.LOCAL_WORLD_ALIGNED at the TCP).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pinocchio as pin

from regolith_contract import panda
from regolith_osc_controller.config import ControllerConfig

TCP_FRAME = "tcp"
_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


@dataclasses.dataclass
class Dynamics:
    """Everything one control step needs at (q, qdot); base frame, task rows [linear; angular]."""

    p: np.ndarray  # (3,) TCP position
    R: np.ndarray  # (3, 3) TCP rotation
    J: np.ndarray  # (6, 7) TCP Jacobian
    xd: np.ndarray  # (6,) TCP twist J qdot
    jdot_qd: np.ndarray  # (6,) classical TCP acceleration at zero joint acceleration, Jdot qdot
    M: np.ndarray  # (7, 7) joint-space inertia
    M_inv: np.ndarray  # (7, 7)
    coriolis: np.ndarray  # (7,) C(q, qdot) qdot
    gravity: np.ndarray  # (7,) g(q), zeros unless the config adds gravity


class PandaModel:
    """Kinematics and dynamics of the arm plus payload (one pin.Data per use, nothing shared)."""

    def __init__(self, config: ControllerConfig = ControllerConfig()):
        self.config = config
        model = pin.buildModelFromXML(panda.arm_urdf())
        names = tuple(model.names[1:])
        if model.nq != 7 or names != panda.JOINT_NAMES:
            raise RuntimeError(f"expected the 7 Panda arm joints, got nq={model.nq} {names}")
        joint7 = model.getJointId(panda.JOINT_NAMES[-1])
        flange_id = model.getFrameId(panda.FLANGE_LINK)
        flange = model.frames[flange_id]
        if flange.parentJoint != joint7:
            raise RuntimeError(f"{panda.FLANGE_LINK} is not attached to {panda.JOINT_NAMES[-1]}")
        if config.payload_mass > 0:
            ixx, iyy, izz, ixy, ixz, iyz = config.payload_inertia
            inertia_c = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
            payload = pin.Inertia(config.payload_mass, np.array(config.payload_com), inertia_c)
            # Expressed in the flange frame; the joint's body inertia is in the joint frame.
            model.inertias[joint7] = model.inertias[joint7] + flange.placement.act(payload)
        tcp = flange.placement * pin.SE3(np.eye(3), np.array(config.tcp_offset, dtype=float))
        self.tcp_id = model.addFrame(pin.Frame(TCP_FRAME, joint7, flange_id, tcp, pin.FrameType.OP_FRAME))
        model.gravity.linear = np.array([0.0, 0.0, -config.gravity])
        self.model = model
        self.data = model.createData()
        self._kin_data = model.createData()  # FK-only queries (ik reference), never the control step's
        self._zero = np.zeros(7)
        self.q_min = model.lowerPositionLimit.copy()
        self.q_max = model.upperPositionLimit.copy()
        # crba/computeMinverse return the full symmetric matrices in current bindings; older ones
        # fill only the upper triangle. Decide once.
        q_test = panda.Q_DEFAULT + 0.1
        m_test = pin.crba(model, self.data, q_test)
        mi_test = pin.computeMinverse(model, self.data, q_test)
        self._symmetrize = not (np.allclose(m_test, m_test.T) and np.allclose(mi_test, mi_test.T))
        self._lower = np.tril_indices(7, -1)

    # ------------------------------------------------------------------------------ kinematics
    def tcp_pose(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """TCP position (3,) and rotation (3, 3) in the base frame."""
        data = self._kin_data
        pin.forwardKinematics(self.model, data, q)
        pose = pin.updateFramePlacement(self.model, data, self.tcp_id)
        return pose.translation.copy(), pose.rotation.copy()

    def tcp_pose_jacobian(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """TCP position, rotation and Jacobian (6, 7) at q (for the ik reference)."""
        data = self._kin_data
        pin.forwardKinematics(self.model, data, q)
        pin.computeJointJacobians(self.model, data)
        pose = pin.updateFramePlacement(self.model, data, self.tcp_id)
        J = pin.getFrameJacobian(self.model, data, self.tcp_id, _LWA)
        return pose.translation.copy(), pose.rotation.copy(), J

    # ------------------------------------------------------------------------------ dynamics
    def dynamics(self, q: np.ndarray, qd: np.ndarray) -> Dynamics:
        model, data, cfg = self.model, self.data, self.config
        pin.forwardKinematics(model, data, q, qd, self._zero)
        pin.computeJointJacobians(model, data)
        pose = pin.updateFramePlacement(model, data, self.tcp_id)
        J = pin.getFrameJacobian(model, data, self.tcp_id, _LWA)
        jdot_qd = pin.getFrameClassicalAcceleration(model, data, self.tcp_id, _LWA).vector
        M = pin.crba(model, data, q).copy()
        M_inv = pin.computeMinverse(model, data, q).copy()
        if self._symmetrize:
            M[self._lower] = M.T[self._lower]
            M_inv[self._lower] = M_inv.T[self._lower]
        need_g = cfg.add_gravity or cfg.compensate_coriolis
        g = pin.computeGeneralizedGravity(model, data, q).copy() if need_g else self._zero
        if cfg.compensate_coriolis:
            coriolis = pin.nonLinearEffects(model, data, q, qd) - g
        else:
            coriolis = self._zero
        return Dynamics(p=pose.translation.copy(), R=pose.rotation.copy(), J=J, xd=J @ qd,
                        jdot_qd=jdot_qd, M=M, M_inv=M_inv, coriolis=coriolis,
                        gravity=g if cfg.add_gravity else self._zero)

    def gravity_torque(self, q: np.ndarray) -> np.ndarray:
        """g(q) of arm and payload at the configured gravity magnitude."""
        return pin.computeGeneralizedGravity(self.model, self._kin_data, q).copy()
