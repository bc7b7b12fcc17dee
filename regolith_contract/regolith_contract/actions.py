"""The paper's three action modes: layouts, the action scales and the map from normalized actions to
commands, one definition for the policy (which sends commands) and the controller (which checks them).

Layout of a normalized action a (every entry clipped to [-1, 1]; task axes [x, y, z, rx, ry, rz] in
the base frame panda_link0):

    index    0..5                        6..11                      12..17
    ik       [dx dy dz drx dry drz]
    osc-part [dx dy dz drx dry drz]      [kp_x .. kp_rz]
    adaptive [dx dy dz drx dry drz]      [kp_x .. kp_rz]            [zeta_x .. zeta_rz]

- displacement: translation = a[0:3] * translation_scale (default 0.1 m per unit), rotation vector
  = a[3:6] * rotation_scale (default 0.1 rad per unit). The target is the TCP pose when the command
  is set, displaced in the base frame: p_d = p + dp, R_d = exp(drot) R.
- stiffness and damping ratio, by the scales' gain_mapping (ActionScales, ControllerConfig):
  "affine" (default): Kp = kp_min + (a + 1) / 2 * (kp_max - kp_min), default [10, 250] (N/m
  translation, Nm/rad rotation); a = -1 gives kp_min, a = +1 kp_max, a = 0 the middle (130: where an
  untrained policy, a ~ 0, starts). Adaptive only: zeta = zeta_min + (a + 1) / 2 * (zeta_max -
  zeta_min), default [0.5, 2.5] (untrained: 1.5).
  "clamped" (SRB's configurations, Isaac Lab's OSC action): Kp = clip(stiffness_scale a, kp_min,
  kp_max), zeta = clip(damping_ratio_scale a, zeta_min, zeta_max), scales 120 and 1: Kp reaches
  only 10..120 and zeta 0.5..1.0; an untrained policy starts at the floor, Kp 10 and zeta 0.5 (the
  reference's scaling has no offset, so a <= 1/12, a <= 0.5 all clamp there).
  The controller applies Kd = 2 zeta sqrt(Kp). osc-part uses the fixed osc_part_damping_ratio, ik
  has no task gains (a stiff joint-space loop tracks the IK solution).

robosuite orders its variable-impedance actions the other way round ([zeta, Kp, delta]); this
project puts the pose first, as the paper's figure does.
"""

from __future__ import annotations

import dataclasses
import enum

import numpy as np


class Mode(enum.IntEnum):
    """Action modes; the values equal regolith_msgs/OscCommand's MODE_* constants."""

    IK = 0
    OSC_PART = 1
    ADAPTIVE = 2

    @property
    def label(self) -> str:
        return MODE_LABELS[self]


MODE_LABELS = {Mode.IK: "ik", Mode.OSC_PART: "osc-part", Mode.ADAPTIVE: "adaptive"}
ACTION_DIM = {Mode.IK: 6, Mode.OSC_PART: 12, Mode.ADAPTIVE: 18}
AXES = ("x", "y", "z", "rx", "ry", "rz")


GAIN_MAPPINGS = ("affine", "clamped")


@dataclasses.dataclass(frozen=True)
class ActionScales:
    """What maps a normalized action onto a command (the defaults of the controller's and the policy's
    parameters of the same names; regolith_osc_controller.config.ControllerConfig has these fields
    too and either serves as `scales` below)."""

    translation_scale: float = 0.1  # m per unit action
    rotation_scale: float = 0.1  # rad per unit action
    kp_min: tuple[float, ...] = (10.0,) * 6  # N/m (translation), Nm/rad (rotation)
    kp_max: tuple[float, ...] = (250.0,) * 6
    zeta_min: tuple[float, ...] = (0.5,) * 6
    zeta_max: tuple[float, ...] = (2.5,) * 6
    gain_mapping: str = "affine"  # affine | clamped (module docstring)
    stiffness_scale: float = 120.0  # clamped: Kp = clip(120 a, kp_min, kp_max) (SRB's Franka)
    damping_ratio_scale: float = 1.0  # clamped: zeta = clip(1.0 a, zeta_min, zeta_max)


ACTION_SCALE_FIELDS = tuple(f.name for f in dataclasses.fields(ActionScales))
DEFAULT_SCALES = ActionScales()


class UnknownMode(ValueError):
    pass


def parse_mode(mode) -> Mode:
    """Mode from its number (0, 1, 2), label ("ik", "osc-part", "adaptive") or a Mode."""
    if isinstance(mode, str):
        for m, label in MODE_LABELS.items():
            if mode == label:
                return m
        raise UnknownMode(f"unknown mode {mode!r}; known: {list(MODE_LABELS.values())}")
    try:
        return Mode(int(mode))
    except (ValueError, TypeError, OverflowError):
        raise UnknownMode(f"unknown mode {mode!r}; known: {[int(m) for m in Mode]} "
                          f"({', '.join(MODE_LABELS.values())})") from None


def action_layout(mode) -> tuple[str, ...]:
    """Names of the action entries in order, e.g. ('dx', ..., 'kp_x', ..., 'zeta_rz')."""
    mode = parse_mode(mode)
    names = tuple(f"d{a}" for a in AXES)
    if mode >= Mode.OSC_PART:
        names += tuple(f"kp_{a}" for a in AXES)
    if mode == Mode.ADAPTIVE:
        names += tuple(f"zeta_{a}" for a in AXES)
    return names


@dataclasses.dataclass(frozen=True)
class Command:
    """A physical command: arguments of Controller.set_command (besides the stamp)."""

    mode: Mode
    translation: np.ndarray  # (3,) m, base frame
    rotation: np.ndarray  # (3,) rotation vector, rad, base frame
    stiffness: np.ndarray | None  # (6,) Kp; None in ik
    damping_ratio: np.ndarray | None  # (6,) zeta; None unless adaptive


def _affine(a: np.ndarray, low, high) -> np.ndarray:
    low, high = np.asarray(low, dtype=float), np.asarray(high, dtype=float)
    return low + 0.5 * (a + 1.0) * (high - low)


def _gain(a: np.ndarray, low, high, scale: float, mapping: str) -> np.ndarray:
    """One gain block (Kp or zeta) from its normalized actions, by the config's gain_mapping."""
    if mapping == "clamped":
        return np.clip(scale * a, np.asarray(low, dtype=float), np.asarray(high, dtype=float))
    return _affine(a, low, high)


def _ungain(x, low, high, scale: float, mapping: str) -> np.ndarray:
    """The action of a gain block (a preimage where the clamped map is flat)."""
    x = np.asarray(x, dtype=float)
    if mapping == "clamped":
        return x / scale
    low, high = np.asarray(low, dtype=float), np.asarray(high, dtype=float)
    span = np.where(high > low, high - low, 1.0)
    return 2.0 * (x - low) / span - 1.0


def action_to_command(action, config=DEFAULT_SCALES, mode=None) -> Command:
    """Normalized action (6, 12 or 18 values) -> Command. The mode follows from the length unless
    given (then the length must match). Entries are clipped to [-1, 1]; non-finite ones raise."""
    a = np.asarray(action, dtype=float).reshape(-1)
    dims = {n: m for m, n in ACTION_DIM.items()}
    if mode is None:
        if a.size not in dims:
            raise ValueError(f"an action has 6 (ik), 12 (osc-part) or 18 (adaptive) values, got {a.size}")
        mode = dims[a.size]
    mode = parse_mode(mode)
    if a.size != ACTION_DIM[mode]:
        raise ValueError(f"a {mode.label} action has {ACTION_DIM[mode]} values, got {a.size}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"action has non-finite entries: {a.tolist()}")
    a = np.clip(a, -1.0, 1.0)
    stiffness = _gain(a[6:12], config.kp_min, config.kp_max, config.stiffness_scale,
                      config.gain_mapping) if mode >= Mode.OSC_PART else None
    zeta = _gain(a[12:18], config.zeta_min, config.zeta_max, config.damping_ratio_scale,
                 config.gain_mapping) if mode == Mode.ADAPTIVE else None
    return Command(mode=mode, translation=a[0:3] * config.translation_scale,
                   rotation=a[3:6] * config.rotation_scale, stiffness=stiffness, damping_ratio=zeta)


def command_to_action(command: Command, config=DEFAULT_SCALES) -> np.ndarray:
    """The inverse map (clipped to [-1, 1]), e.g. for recording what a scripted command means."""
    parts = [np.asarray(command.translation, dtype=float) / config.translation_scale,
             np.asarray(command.rotation, dtype=float) / config.rotation_scale]
    if command.mode >= Mode.OSC_PART:
        parts.append(_ungain(command.stiffness, config.kp_min, config.kp_max, config.stiffness_scale,
                             config.gain_mapping))
    if command.mode == Mode.ADAPTIVE:
        parts.append(_ungain(command.damping_ratio, config.zeta_min, config.zeta_max, config.damping_ratio_scale,
                             config.gain_mapping))
    return np.clip(np.concatenate(parts), -1.0, 1.0)
