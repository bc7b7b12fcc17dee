"""The project's parameter layer: every node's parameters are checked by rules of this module (a range,
a set of choices or a format per parameter, one NodeRules table per node) when the node declares them
and, with the same tables, by the graph launcher before it starts any node. A bad value is one line
naming the parameter, the value and what is allowed (ParameterError, exit code 2), never a traceback.

The tables: SIMULATOR and DEPTH_CAMERA here, CONTROLLER in regolith_osc_controller.nodes.parameters,
POLICY and TRAINER in regolith_policy.nodes.parameters, RECORDER in regolith_bringup.nodes.recorder
(each beside its nodes, so that no package depends on one that depends on it); the launcher's NODES
maps (package, executable) to them.

`declare(node, name, default, RULES)` is node.declare_parameter(name, default).value checked against
the node's table; a float parameter also accepts an integer (YAML and `-p x:=10` write 10 for 10.0,
which rclpy would reject). A parameter a node declares without a rule is refused as well, so that no
parameter goes unchecked. Light on purpose (no simulator, renderer or torch imports): the launcher
imports the tables to check a whole graph in about a second.
"""

from __future__ import annotations

import fnmatch
import math
import os
import re
import sys
import tempfile
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping


class ParameterError(ValueError):
    """A parameter's value is not allowed (or the parameter is unknown)."""

    def __init__(self, name: str, value: Any, allowed: str):
        self.name, self.value, self.allowed = name, value, allowed
        super().__init__(f"parameter {name!r} = {show(value)} is not allowed: {allowed}")


def show(value: Any) -> str:
    text = repr(list(value) if isinstance(value, tuple) else value)
    return text if len(text) <= 80 else text[:77] + "..."


class Disallowed(ValueError):
    """Raised by a rule: what is allowed instead."""


# ------------------------------------------------------------------------------ rules
# A rule is a callable value -> value (coerced: an integer for a float) that raises Disallowed with
# what is allowed; `.allowed` says it too (for the tables' documentation and the tests).

@dataclass(frozen=True)
class Number:
    low: float | None = None
    high: float | None = None
    low_open: bool = False  # > low instead of >= low
    high_open: bool = False
    integer: bool = False
    multiple_of: float | None = None
    note: str = ""

    @property
    def allowed(self) -> str:
        def num(x):
            return f"{x:,}" if self.integer else f"{x:g}"
        bounds = []
        if self.low is not None:
            bounds.append(f"{'>' if self.low_open else '>='} {num(self.low)}")
        if self.high is not None:
            bounds.append(f"{'<' if self.high_open else '<='} {num(self.high)}")
        text = ("an integer" if self.integer else "a finite number") + (" " + " and ".join(bounds) if bounds else "")
        if self.multiple_of is not None:
            text += f", a multiple of {self.multiple_of:g}"
        return text + (f" ({self.note})" if self.note else "")

    def __call__(self, value):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or (self.integer and not isinstance(value, int)):
            raise Disallowed(self.allowed)
        value = value if self.integer else float(value)
        ok = math.isfinite(value)
        if ok and self.low is not None:
            ok = value > self.low if self.low_open else value >= self.low
        if ok and self.high is not None:
            ok = value < self.high if self.high_open else value <= self.high
        if ok and self.multiple_of is not None:
            ok = abs(value / self.multiple_of - round(value / self.multiple_of)) < 1e-9
        if not ok:
            raise Disallowed(self.allowed)
        return value


@dataclass(frozen=True)
class Flag:
    allowed: str = "true or false"

    def __call__(self, value):
        if not isinstance(value, bool):
            raise Disallowed(self.allowed)
        return value


class Choice:
    def __init__(self, *options: str):
        self.options = options
        self.allowed = "one of " + ", ".join(repr(o) for o in options)

    def __call__(self, value):
        if not isinstance(value, str) or value not in self.options:
            raise Disallowed(self.allowed)
        return value


@dataclass(frozen=True)
class Text:
    pattern: str | None = None  # a full match
    allowed: str = "a string"

    def __call__(self, value):
        if not isinstance(value, str) or (self.pattern is not None and not re.fullmatch(self.pattern, value)):
            raise Disallowed(self.allowed)
        return value


@dataclass(frozen=True)
class Items:
    item: Callable
    length: int | None = None
    min_length: int = 0
    distinct: bool = False
    what: str = ""

    @property
    def allowed(self) -> str:
        count = f"{self.length}" if self.length is not None else f"at least {self.min_length}"
        return self.what or (f"a list of {count}{' distinct' if self.distinct else ''} values, each "
                             f"{self.item.allowed}")

    def __call__(self, value):
        if not isinstance(value, (list, tuple)):
            raise Disallowed(self.allowed)
        try:
            out = [self.item(v) for v in value]
        except Disallowed:
            raise Disallowed(self.allowed) from None
        if (self.length is not None and len(out) != self.length) or len(out) < self.min_length \
                or (self.distinct and len(set(out)) != len(out)):
            raise Disallowed(self.allowed)
        return out


@dataclass(frozen=True)
class Check:
    """A rule by function: fn(value) returns the value or raises ValueError (its message is appended)."""
    fn: Callable
    allowed: str

    def __call__(self, value):
        try:
            return self.fn(value)
        except Disallowed:
            raise
        except (ValueError, TypeError, KeyError) as err:
            detail = message(err)
            raise Disallowed(self.allowed + (f" ({detail})" if detail and detail not in self.allowed else "")) \
                from None


def message(err: Exception) -> str:
    return str(err.args[0]) if isinstance(err, KeyError) and err.args else str(err)


def anything(value):
    return value


anything.allowed = "any value"

positive = Number(0.0, low_open=True)
non_negative = Number(0.0)
finite = Number()
integer = Number(integer=True)
count = Number(0, integer=True)
name = Text(r"\S+", "a non-empty name without spaces")
frame = Text(r"[A-Za-z_/][A-Za-z0-9_/]*", "a frame name (letters, digits, '_', '/')")
joint_names = Items(name, length=7, distinct=True, what="7 distinct joint names")
identifiers = Items(Text(r"[A-Za-z_][A-Za-z0-9_]*", "an identifier"), min_length=1, distinct=True,
                    what="a list of at least one distinct name made of letters, digits and '_'")
vector3 = Items(finite, length=3, what="3 finite numbers")
# Warp's device names; "" = the default device
device = Text(r"(cpu|cuda(:\d+)?)?", "'cpu', 'cuda', 'cuda:<n>' or '' (the default device)")


def _tool_spec(value):
    if not isinstance(value, str):
        raise ValueError("not a string")
    spec = value.strip()
    if spec in ("", "specialist"):
        return value
    if spec.startswith("seed:"):
        if not spec[5:].isdigit():
            raise ValueError(f"{value!r} has no integer seed")
        return value
    from regolith_sim.procedural.heldout import HELDOUT_NAMES  # the names, no tool is generated
    if spec not in HELDOUT_NAMES:
        raise ValueError("known names: " + ", ".join(HELDOUT_NAMES))
    return value


tool = Check(_tool_spec, "'' (a tool drawn per episode), 'specialist', 'seed:<n>' or a held-out tool's name")


def _terrain_spec(value):
    if not isinstance(value, str) or not (value in ("", "flat") or re.fullmatch(r"seed:\d+", value)):
        raise ValueError("")
    return value


terrain = Check(_terrain_spec, "'' (drawn from terrain_pool), 'flat' or 'seed:<n>' with n >= 0")


def _regex(value):
    if not isinstance(value, str):
        raise ValueError("")
    try:
        re.compile(value)
    except re.error as err:  # not a ValueError
        raise ValueError(str(err)) from None
    return value


regex = Check(_regex, "a regular expression")


def _new_directory(value):
    """A directory that does not exist yet and can be created ("" = a default name in the working
    directory): tried for real in the nearest existing folder (a temporary one, removed at once),
    since permissions alone do not tell (root may 'write' to /proc, where nothing can be made)."""
    if not isinstance(value, str):
        raise ValueError("")
    if value == "":
        return value
    path = os.path.abspath(os.path.expanduser(value))
    if os.path.exists(path):
        raise ValueError("it exists already")
    parent = os.path.dirname(path)
    while not os.path.exists(parent):
        parent = os.path.dirname(parent)
    try:
        os.rmdir(tempfile.mkdtemp(prefix=".regolith_check_", dir=parent))
    except OSError as err:
        raise ValueError(f"cannot create a folder in {parent}: {err.strerror}") from None
    return value


new_directory = Check(_new_directory, "a folder that does not exist yet and can be created, or '' (a "
                                      "timestamped one in the working directory)")


# ------------------------------------------------------------------------------ node tables

@dataclass(frozen=True)
class NodeRules:
    """One node's parameters: a rule per name, rules for name patterns (fnmatch: per-camera
    parameters, the trainer's config.*), and a check of the whole set (what depends on several)."""
    node: str
    rules: Mapping[str, Callable]
    patterns: Mapping[str, Callable] = field(default_factory=dict)
    check: Callable[[dict], None] | None = None  # values given -> raises ParameterError

    def rule(self, name: str):
        if name in self.rules:
            return self.rules[name]
        if name in COMMON:
            return COMMON[name]
        for pattern, rule in self.patterns.items():
            if fnmatch.fnmatchcase(name, pattern):
                return rule
        return None

    def known(self) -> list[str]:
        return sorted({*self.rules, *COMMON, *self.patterns})

    def value(self, name: str, value):
        """The value checked (and coerced) by its rule; ParameterError if it is not allowed or unknown."""
        rule = self.rule(name)
        if rule is None:
            known = self.known()
            close = [k for k in known if k.split(".")[-1] == name.split(".")[-1] or name in k or k in name]
            hint = f"; did you mean {close[0]!r}?" if close else f"; known: {', '.join(known)}"
            raise ParameterError(name, value, f"{self.node} has no such parameter{hint}")
        try:
            return rule(value)
        except Disallowed as err:
            raise ParameterError(name, value, f"must be {err}") from None

    def validate(self, values: Mapping[str, Any]) -> dict:
        """Every value checked, then the whole set; nested mappings are flattened ('a.b') as ROS does."""
        flat = flatten(values)
        out = {name: self.value(name, value) for name, value in flat.items()}
        if self.check is not None:
            self.check(out)
        return out


def flatten(values: Mapping[str, Any], prefix: str = "") -> dict:
    out = {}
    for key, value in values.items():
        if isinstance(value, Mapping):
            out.update(flatten(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


# every Jazzy node declares these two
COMMON = {"use_sim_time": Flag(), "start_type_description_service": Flag()}

CONTROL_RATE_HZ = 50.0  # regolith_sim.task.TaskConfig.control_rate_hz (not imported: it pulls in MuJoCo)

SIMULATOR = NodeRules("simulator", {
    "mode": Choice("lockstep", "free_running"),
    "real_time_factor": positive,
    "command_timeout": positive,
    "hold_damping": non_negative,
    "effort_timeout": positive,
    "joint_names": joint_names,
    "frame_id": frame,
    "flange_frame": frame,
    "episodes": Number(0, integer=True, note="0: until stopped"),
    "seed": Number(integer=True, note="< 0: a fresh one per episode"),
    "tool": tool,
    "terrain": terrain,
    "pointcloud_rate": positive,
    "wait_for_controller": non_negative,
    "wait_for_subscribers": count,
    "wait_for_recorder": Flag(),
    "recorder_node": name,
    "wait_for_policy": Flag(),
    "episode_start_delay": non_negative,
    "metrics_rate": positive,
    "particles": Number(1, 100_000_000, integer=True),
    "substeps": Number(1, 1000, integer=True),
    "iterations": Number(1, 1000, integer=True),
    "device": device,
    "episode_duration": Number(1.0 / CONTROL_RATE_HZ, note="seconds, at least one control step"),
    "terrain_pool": Items(count, min_length=1, what="a list of at least one terrain seed (integers >= 0)"),
    "flat_terrain": Flag(),
    "randomize_material": Flag(),
    "particle_term_interval": positive,
    "physics_rate_hz": Number(0.0, low_open=True, multiple_of=CONTROL_RATE_HZ, note="Hz"),
    "robot_compensates_gravity": Flag(),
})

DEPTH_CAMERA = NodeRules("depth_camera", {
    "joint_names": joint_names,
    "world_frame": frame,
    "flange_frame": frame,
    "rate": Number(0.0, note="Hz of sim time; 0: every joint state"),
    "cloud_wait": Number(0.0, note="wall seconds"),
    "resend_period": Number(0.0, note="wall seconds; 0: never"),
    "width": Number(1, 8192, integer=True),
    "height": Number(1, 8192, integer=True),
    "noise.depth_coefficient": Number(0.0, 1.0),
    "noise.dropout": Number(0.0, 1.0),
    "noise.seed": count,
    "cameras": identifiers,
    "particle_radius": positive,
    "draw_arm": Flag(),
    "pedestal": Flag(),
    "pedestal_height": positive,
    "pedestal_half_width": positive,
    "device": device,
}, patterns={
    "*.position": vector3, "*.look_at": vector3, "*.up": vector3,
    "*.fov_deg": Number(0.0, 179.0, low_open=True, high_open=True),
    "*.near": positive, "*.far": positive,
    "*.fx": Number(0.0, note="0: from fov_deg"), "*.fy": Number(0.0, note="0: from fov_deg"),
    "*.cx": Number(0.0, note="0: the image centre"), "*.cy": Number(0.0, note="0: the image centre"),
})


# ------------------------------------------------------------------------------ declaring

def declare(node, name: str, default, rules: NodeRules | None = None):
    """node.declare_parameter(name, default).value, checked by the node's rule for `name` (a
    parameter without one is refused: every parameter gets checked). An integer is accepted for a
    float parameter (returned as float). Without rules only the type is checked. Raises
    ParameterError (a ValueError), which the nodes' main() reports as invalid parameters (exit 2)."""
    from rcl_interfaces.msg import ParameterDescriptor
    from rclpy.exceptions import ParameterException

    if rules is not None and rules.rule(name) is None:
        raise ValueError(f"{rules.node} declares parameter {name!r}, which has no rule in its table "
                         f"(NodeRules {rules.node!r}): add one there")
    is_float = isinstance(default, float)
    # dynamic typing: the rule checks the type, so that a wrong one gets the rule's message too
    descriptor = ParameterDescriptor(dynamic_typing=is_float or rules is not None)
    try:
        value = node.declare_parameter(name, default, descriptor).value
    except ParameterException as err:
        raise ValueError(f"parameter {name!r}: {err}") from None
    if rules is not None:
        value = rules.value(name, value)
        return float(value) if is_float else value
    if is_float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ParameterError(name, value, "must be a number")
        return float(value)
    return value


def init(args=None, **kwargs) -> None:
    """rclpy.init(args, **kwargs), with a --params-file that is missing or not YAML, or any other
    argument rcl refuses, raised as one-line ValueError (rclpy raises RCLError with rcl's C trace)."""
    import rclpy
    from rclpy._rclpy_pybind11 import RCLError

    argv = list(sys.argv if args is None else args)
    ros_args = argv[argv.index("--ros-args") + 1:] if "--ros-args" in argv else []
    for flag, path in zip(ros_args, ros_args[1:]):
        if flag == "--params-file":
            if not os.path.isfile(path):
                raise ValueError(f"--params-file {path}: no such file")
            try:
                import yaml
                with open(path) as f:
                    yaml.safe_load(f)
            except (OSError, yaml.YAMLError) as err:
                first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
                raise ValueError(f"--params-file {path}: not a readable YAML file ({first})") from None
    try:
        rclpy.init(args=args, **kwargs)
    except RCLError as err:
        raise ValueError(f"bad ROS arguments: {str(err).split(', at ')[0]}") from None
