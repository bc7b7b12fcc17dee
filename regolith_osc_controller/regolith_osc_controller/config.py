"""The controller's one typed configuration, mapped one-to-one onto ROS parameters.

Every field of `ControllerConfig` is a ROS parameter of the controller node with the same name
(see config/controller.yaml); the node builds the config with `ControllerConfig.from_mapping`, so
type coercion and validation live here, not in the node. Vectors are tuples (6 values per task
axis [x, y, z, rx, ry, rz], 7 per joint); they become double arrays on the ROS side.
"""

from __future__ import annotations

import dataclasses
import math
import typing
from typing import Any, Mapping

import numpy as np

from regolith_contract import panda
from regolith_contract.actions import DEFAULT_SCALES, GAIN_MAPPINGS, MODE_LABELS

MODES = tuple(MODE_LABELS.values())  # ik, osc-part, adaptive
DECOUPLINGS = ("full", "partial")

# The simulator's lunar gravity (regolith_sim.arm.LUNAR_GRAVITY; not imported to keep MuJoCo out).
LUNAR_GRAVITY = 1.625

# Parameters renamed: old name -> new name (a value given under the old name is refused, naming the new).
RENAMED = {"control_rate_hz": "physics_rate_hz"}  # 50 Hz is the policy's control_rate_hz

_JOINT_RANGE_CENTER = tuple(float(x) for x in (panda.Q_MIN + panda.Q_MAX) / 2)


class ConfigError(ValueError):
    """A configuration value of the wrong type, length or range."""


def _six(x: float) -> tuple[float, ...]:
    return (float(x),) * 6


@dataclasses.dataclass(frozen=True)
class ControllerConfig:
    # --- control law --------------------------------------------------------------------------
    # Action mode of the experiment: "ik" (6-D), "osc-part" (12-D) or "adaptive" (18-D). Commands of
    # another mode are rejected (switching the control law mid-run is not supported).
    mode: str = "adaptive"
    # The rate of the joint states it answers, one torque each (the simulator's physics_rate_hz).
    physics_rate_hz: float = 250.0
    # "full": Lambda = (J M^-1 J^T)^-1; "partial": separate 3x3 translation and rotation blocks
    # (robosuite's default). (No "none": F = Kp e - Kd xdot with these gain ranges makes the light
    # wrist axes unstable at 250 Hz, and zeta would lose its meaning.)
    decoupling: str = "full"
    # A real Franka and the simulator with robot_compensates_gravity=True add g(q) themselves.
    add_gravity: bool = False
    compensate_coriolis: bool = True
    # Subtract Jdot qdot from the desired task acceleration (exact task-space linearization).
    compensate_jdot_qd: bool = True
    gravity: float = LUNAR_GRAVITY  # m/s^2 along -z of the base frame; used when add_gravity
    # Dynamically consistent null-space posture control (7-DoF redundancy), toward this posture.
    nullspace_stiffness: float = 10.0
    nullspace_damping_ratio: float = 1.0
    nullspace_posture: tuple[float, ...] = _JOINT_RANGE_CENTER
    # Damped inverse of the 6x6 (or 3x3) inverse task inertia: below this smallest eigenvalue the
    # damping grows smoothly from 0 to singular_damping (Nakamura / Maciejewski style).
    # (units 1/kg for translation; 1e-2 caps the effective mass near 100 kg; typical values >= 0.1).
    singular_threshold: float = 1e-2
    singular_damping: float = 1e-2

    # --- tool: center point and payload -------------------------------------------------------
    # Tool center point in the flange frame (panda_link8), m; the controlled and published frame.
    # The tool point, the same for every tool (regolith_contract.panda.TOOL_POINT): what the policy
    # observes and commands then tells nothing of the mounted tool's geometry.
    tcp_offset: tuple[float, ...] = tuple(float(x) for x in panda.TOOL_POINT)
    # Tool mass (kg), center of mass (m, flange frame) and inertia about the center of mass
    # (kg m^2, flange axes: ixx, iyy, izz, ixy, ixz, iyz), added to panda_joint7's body.
    payload_mass: float = 0.0
    payload_com: tuple[float, ...] = (0.0, 0.0, 0.0)
    payload_inertia: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)

    # --- action map and command ranges ----------------------------------------------------------
    # (the defaults are the contract's, regolith_contract.actions.ActionScales: the policy maps with them)
    translation_scale: float = DEFAULT_SCALES.translation_scale  # m per unit action
    rotation_scale: float = DEFAULT_SCALES.rotation_scale  # rad per unit action
    kp_min: tuple[float, ...] = DEFAULT_SCALES.kp_min  # N/m (translation), Nm/rad (rotation)
    kp_max: tuple[float, ...] = DEFAULT_SCALES.kp_max
    zeta_min: tuple[float, ...] = DEFAULT_SCALES.zeta_min
    zeta_max: tuple[float, ...] = DEFAULT_SCALES.zeta_max
    # Fixed damping ratio of osc-part (its commands carry stiffness only).
    osc_part_damping_ratio: float = 1.0
    # How normalized stiffness / damping-ratio actions become gains (regolith_contract.actions):
    # "affine" maps [-1, 1] onto [kp_min, kp_max] and [zeta_min, zeta_max]: an untrained policy (a ~ 0)
    # starts in the middle, Kp 130, zeta 1.5. "clamped" is SRB's (Isaac Lab's OSC action):
    # Kp = clip(stiffness_scale a, kp_min, kp_max), zeta = clip(damping_ratio_scale a, zeta_min, zeta_max)
    # with SRB's Franka scales 120 and 1: only Kp 10..120 and zeta 0.5..1.0 are reachable, an
    # untrained policy starts at the floor (Kp 10, zeta 0.5), and a <= 1/12 (Kp) or a <= 0.5 (zeta) clamps.
    gain_mapping: str = DEFAULT_SCALES.gain_mapping
    stiffness_scale: float = DEFAULT_SCALES.stiffness_scale
    damping_ratio_scale: float = DEFAULT_SCALES.damping_ratio_scale
    # Commands displacing the target further than this are rejected (norms; the default action
    # scale reaches at most sqrt(3) * 0.1).
    max_translation: float = 0.25
    max_rotation: float = 0.5

    # --- holds and timeouts (sim time) ----------------------------------------------------------
    # Safe gains used before the first command and after a rejected one.
    hold_stiffness: tuple[float, ...] = _six(100.0)
    hold_damping_ratio: tuple[float, ...] = _six(1.0)
    # After command_timeout s without a valid command: hold the current pose with these ratios.
    timeout_damping_ratio: tuple[float, ...] = _six(1.5)
    command_timeout: float = 0.5
    # Commands stamped more than this ahead of the latest joint state are rejected.
    command_future_tolerance: float = 0.1

    # --- ik mode --------------------------------------------------------------------------------
    # Damped least squares: J^T (J J^T + lambda^2 I)^-1, lambda growing below the threshold.
    ik_singular_threshold: float = 5e-2  # on the smallest singular value of J (typical 0.15..0.2)
    ik_damping: float = 5e-2
    # The IK reference moves at most this fast per joint (rad/s), and stays inside the joint limits.
    ik_max_joint_velocity: tuple[float, ...] = tuple(float(x) for x in panda.QD_MAX)
    # Stiff joint-space loop tau = M (wn^2 (q_ref - q) - 2 zeta wn qdot) (+ Coriolis, gravity).
    ik_natural_frequency: float = 30.0  # rad/s
    ik_damping_ratio: float = 1.0

    # --- limits ---------------------------------------------------------------------------------
    tau_max: tuple[float, ...] = tuple(float(x) for x in panda.TAU_MAX)  # Nm
    tau_rate_max: float = panda.TAU_RATE_MAX  # Nm/s
    # Task-space velocity saturation of the target (every mode): the velocity the pose error asks
    # for, (Kp / Kd) e (osc) or e / dt (ik's reference), is scaled down to at most these norms (and
    # to joint speeds the joints can follow), so a far target is approached at a bounded speed
    # instead of with Kp e of acceleration; relaxed as the arm stops, so a tool held by the
    # regolith still pushes with Kp e. The datasheet's Cartesian limits (m/s, rad/s).
    max_tcp_velocity: float = panda.TCP_VELOCITY_MAX
    max_tcp_angular_velocity: float = panda.TCP_ANGULAR_VELOCITY_MAX
    # ... and the task acceleration the law asks for, Kd (v_d - xdot) - Jdot qdot, scaled down to at
    # most these (m/s^2, rad/s^2; the datasheet's): at Kd up to 2 * 2.5 * sqrt(250) = 79 1/s a
    # velocity error of 0.2 m/s asks for 16 m/s^2, which the joint velocity guard can only cut
    # joint by joint (the law and the guard then pull the arm back and forth at 125 Hz). Relaxed as
    # the arm stops, like the velocity saturation.
    max_tcp_acceleration: float = panda.TCP_ACCELERATION_MAX
    max_tcp_angular_acceleration: float = panda.TCP_ANGULAR_ACCELERATION_MAX
    # Joint velocity guard (every mode, within the torque limits): the commanded joint acceleration
    # is bounded so that each joint's speed would reach joint_velocity_limit within
    # joint_velocity_horizon s at most (and falls back to it from above), and so that a joint
    # heading for its position limit can still stop joint_position_margin rad before it, braking
    # at joint_braking_acceleration (the datasheet's joint acceleration limits: hitting a limit
    # stop is what throws the other joints past their speed). The velocity limit sits below the
    # datasheet's by a margin for the torque rate limit, which delays braking, and model error.
    joint_velocity_limit: tuple[float, ...] = tuple(round(0.9 * float(x), 4) for x in panda.QD_MAX)
    joint_velocity_horizon: float = 0.02
    joint_braking_acceleration: tuple[float, ...] = tuple(float(x) for x in panda.QDD_MAX)
    joint_position_margin: float = 0.02

    # --- node -----------------------------------------------------------------------------------
    joint_names: tuple[str, ...] = panda.JOINT_NAMES
    base_frame: str = panda.BASE_LINK

    def __post_init__(self):
        self.validate()

    # ------------------------------------------------------------------------------ derived
    @property
    def dt(self) -> float:
        return 1.0 / self.physics_rate_hz

    # ------------------------------------------------------------------------------ checks
    def validate(self) -> None:
        def need(ok: bool, message: str) -> None:
            if not ok:
                raise ConfigError(message)

        lengths = {"nullspace_posture": 7, "tcp_offset": 3, "payload_com": 3, "payload_inertia": 6,
                   "kp_min": 6, "kp_max": 6, "zeta_min": 6, "zeta_max": 6, "hold_stiffness": 6,
                   "hold_damping_ratio": 6, "timeout_damping_ratio": 6, "ik_max_joint_velocity": 7,
                   "tau_max": 7, "joint_names": 7, "joint_velocity_limit": 7,
                   "joint_braking_acceleration": 7}
        for name, n in lengths.items():
            value = getattr(self, name)
            need(len(value) == n, f"{name} needs {n} values, got {len(value)}: {list(value)}")
        for field in dataclasses.fields(self):
            value = getattr(self, field.name)
            values = value if isinstance(value, tuple) else (value,)
            if all(isinstance(v, float) for v in values):
                need(all(math.isfinite(v) for v in values), f"{field.name} must be finite, got {value}")
        need(self.mode in MODES, f"mode must be one of {MODES}, got {self.mode!r}")
        need(self.decoupling in DECOUPLINGS, f"decoupling must be one of {DECOUPLINGS}, got {self.decoupling!r}")
        need(self.gain_mapping in GAIN_MAPPINGS, f"gain_mapping must be one of {GAIN_MAPPINGS}, got "
             f"{self.gain_mapping!r}")
        positive = ("physics_rate_hz", "translation_scale", "rotation_scale", "max_translation",
                    "max_rotation", "command_timeout", "singular_threshold", "ik_singular_threshold",
                    "ik_natural_frequency", "ik_damping_ratio", "tau_rate_max", "osc_part_damping_ratio",
                    "stiffness_scale", "damping_ratio_scale", "max_tcp_velocity", "max_tcp_angular_velocity",
                    "max_tcp_acceleration", "max_tcp_angular_acceleration", "joint_velocity_horizon")
        for name in positive:
            need(getattr(self, name) > 0, f"{name} must be > 0, got {getattr(self, name)}")
        non_negative = ("gravity", "nullspace_stiffness", "nullspace_damping_ratio", "singular_damping",
                        "payload_mass", "ik_damping", "command_future_tolerance", "joint_position_margin")
        for name in non_negative:
            need(getattr(self, name) >= 0, f"{name} must be >= 0, got {getattr(self, name)}")
        kp_min, kp_max = np.array(self.kp_min), np.array(self.kp_max)
        zeta_min, zeta_max = np.array(self.zeta_min), np.array(self.zeta_max)
        need(bool(np.all(kp_min > 0) and np.all(kp_max >= kp_min)), f"need 0 < kp_min <= kp_max, got "
             f"{self.kp_min} / {self.kp_max}")
        need(bool(np.all(zeta_min > 0) and np.all(zeta_max >= zeta_min)), f"need 0 < zeta_min <= zeta_max, "
             f"got {self.zeta_min} / {self.zeta_max}")
        for name in ("hold_stiffness", "hold_damping_ratio", "timeout_damping_ratio", "tau_max",
                     "ik_max_joint_velocity", "joint_velocity_limit", "joint_braking_acceleration"):
            need(all(v > 0 for v in getattr(self, name)), f"{name} must be > 0, got {getattr(self, name)}")
        need(bool(np.all(np.array(self.joint_velocity_limit) <= panda.QD_MAX)),
             f"joint_velocity_limit {self.joint_velocity_limit} exceeds the datasheet limits {panda.QD_MAX.tolist()}")
        need(bool(np.all(np.array(self.tau_max) <= panda.TAU_MAX)),
             f"tau_max {self.tau_max} exceeds the datasheet limits {panda.TAU_MAX.tolist()}")
        need(self.tau_rate_max <= panda.TAU_RATE_MAX,
             f"tau_rate_max {self.tau_rate_max} exceeds the datasheet limit {panda.TAU_RATE_MAX}")
        need(len(set(self.joint_names)) == 7 and all(self.joint_names), f"joint_names must be 7 distinct "
             f"names, got {list(self.joint_names)}")
        need(bool(self.base_frame), "base_frame must not be empty")

    # ------------------------------------------------------------------------------ ROS mapping
    def to_mapping(self) -> dict[str, Any]:
        """Field name -> value with tuples as lists (ROS parameter values, YAML)."""
        return {f.name: list(v) if isinstance(v := getattr(self, f.name), tuple) else v
                for f in dataclasses.fields(self)}

    @classmethod
    def from_mapping(cls, values: Mapping[str, Any], base: "ControllerConfig | None" = None
                     ) -> "ControllerConfig":
        """Config from name -> value (ROS parameters, YAML): ints accepted for floats, lists for
        tuples; unknown names, wrong types and out-of-range values raise ConfigError."""
        base = base or cls()
        hints = typing.get_type_hints(cls)
        names = {f.name for f in dataclasses.fields(cls)}
        renamed = sorted(set(values) & set(RENAMED))
        if renamed:
            raise ConfigError("; ".join(f"controller parameter {old!r} was renamed {RENAMED[old]!r}: give it "
                                        f"under that name" for old in renamed))
        unknown = sorted(set(values) - names)
        if unknown:
            raise ConfigError(f"unknown controller parameter(s) {unknown}; known: {sorted(names)}")
        changes = {name: _coerce(name, hints[name], value) for name, value in values.items()}
        return dataclasses.replace(base, **changes)

    def with_payload(self, mass: float, center_of_mass, inertia) -> "ControllerConfig":
        """The same config with a tool payload (e.g. from a regolith_sim.arm.ToolBody's mass,
        center_of_mass and 3x3 inertia about the center of mass, flange frame)."""
        inertia = np.asarray(inertia, dtype=float)
        if inertia.shape == (3, 3):
            inertia = inertia[[0, 1, 2, 0, 0, 1], [0, 1, 2, 1, 2, 2]]
        return dataclasses.replace(self, payload_mass=float(mass),
                                   payload_com=tuple(float(x) for x in center_of_mass),
                                   payload_inertia=tuple(float(x) for x in inertia))


def default_config(**overrides) -> ControllerConfig:
    """The default config, optionally with some fields replaced."""
    return ControllerConfig.from_mapping(overrides)


def _coerce(name: str, hint, value):
    """One parameter value onto its field's type."""
    if hint is bool:
        if isinstance(value, (bool, np.bool_)):
            return bool(value)
        raise ConfigError(f"{name} must be a bool, got {value!r}")
    if hint is str:
        if isinstance(value, str):
            return value
        raise ConfigError(f"{name} must be a string, got {value!r}")
    if hint is float:
        if isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool):
            return float(value)
        raise ConfigError(f"{name} must be a number, got {value!r}")
    item = typing.get_args(hint)[0]
    if isinstance(value, (str, bytes)) or not hasattr(value, "__iter__"):
        raise ConfigError(f"{name} must be a list, got {value!r}")
    return tuple(_coerce(f"{name}[{i}]", item, v) for i, v in enumerate(value))
