"""The rules every node's parameters are checked by, and declaring them (one mechanism for all nodes).

A rule checks one value (a range, a set of choices or a format) and coerces it (an integer for a
float: YAML and `-p x:=10` write 10 for 10.0, which rclpy would reject); one NodeRules table per node
maps its parameter names onto rules, plus a check of the whole set. The nodes check what they
declare against their table, and the graph launcher checks a whole graph's parameters with the same
tables before it starts any node. A bad value is one line naming the parameter, the value and what
is allowed (ParameterError, exit code 2 through run_node), never a traceback.

Two ways to declare:
- `declare(node, name, default, RULES)`: node.declare_parameter(name, default).value checked by the
  node's rule for `name` (a parameter without one is refused, so that no parameter goes unchecked);
- `declare_config(node, ConfigClass, RULES)`: every field of a typed config dataclass (its defaults,
  tuples as lists), read-only, then the config built and validated from the values: how the
  controller and the policy are configured (config/<node>.yaml lists the same names).

Light on purpose (the standard library; rclpy only inside the declaring functions): the launcher
imports the tables to check a whole graph in about a second.
"""

from __future__ import annotations

import dataclasses
import fnmatch
import math
import os
import re
import sys
import tempfile
import typing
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
        if (isinstance(value, bool) or not isinstance(value, (int, float))
                or (self.integer and not isinstance(value, int))):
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
    renamed: Mapping[str, str] = field(default_factory=dict)  # old name -> new: refused, naming the new one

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
        if name in self.renamed:
            raise ParameterError(name, value, f"{self.node}'s {name!r} was renamed {self.renamed[name]!r}: give "
                                              f"it under that name")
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


def config_values(config, prefix: str = "") -> dict[str, Any]:
    """A config dataclass's fields as ROS parameter values (tuples as lists), in field order; a field
    that is a dataclass itself gives dotted names (noise.seed), as a nested YAML mapping does."""
    values = {}
    for f in dataclasses.fields(config):
        v = getattr(config, f.name)
        if dataclasses.is_dataclass(v):
            values.update(config_values(v, f"{prefix}{f.name}."))
        else:
            values[prefix + f.name] = list(v) if isinstance(v, tuple) else v
    return values


def build_config(config_type, values: Mapping[str, Any]):
    """A config dataclass from checked parameter values: its own from_mapping where it has one (which
    validates), else the fields given (lists become tuples where the field is a tuple)."""
    if hasattr(config_type, "from_mapping"):
        return config_type.from_mapping(values)
    hints = typing.get_type_hints(config_type)
    nested: dict[str, dict] = {}
    for key, value in values.items():
        if "." in key:  # a field of a nested config (config_values' dotted names)
            head, rest = key.split(".", 1)
            nested.setdefault(head, {})[rest] = value
    fields = {k: tuple(v) if typing.get_origin(hints[k]) is tuple else v for k, v in values.items() if "." not in k}
    fields.update({head: build_config(hints[head], sub) for head, sub in nested.items()})
    return config_type(**fields)


def declare_config(node, config_type, rules: NodeRules | None = None, *, default=None):
    """Every field of the dataclass `config_type` declared as a read-only parameter of `node` with its
    default (of `default`, a config instance, when given), checked by `rules` (each field must have a
    rule, as with declare), and the config built from the values (build_config). Raises ValueError
    (ParameterError, or the config's own error for values allowed alone but not together)."""
    from rcl_interfaces.msg import ParameterDescriptor
    from rclpy.exceptions import ParameterException

    if rules is not None:
        # ROS ignores a parameter nobody declares: a value under an old name is refused instead
        # (rclpy has no public accessor for the overrides it was given)
        overrides = getattr(node, "_parameter_overrides", {})
        for old in rules.renamed:
            if old in overrides:
                rules.value(old, overrides[old].value)
    values = {}
    for name, default_value in config_values(default if default is not None else config_type()).items():
        if rules is not None and rules.rule(name) is None:
            raise ValueError(f"{rules.node} declares parameter {name!r}, which has no rule in its table "
                             f"(NodeRules {rules.node!r}): add one there")
        # dynamic typing: an integer where a float is expected (YAML "10") is coerced by the rule or
        # the config instead of failing in rclpy with a less helpful message
        descriptor = ParameterDescriptor(read_only=True, dynamic_typing=True)
        try:
            value = node.declare_parameter(name, default_value, descriptor).value
        except ParameterException as err:
            raise ValueError(f"parameter {name!r}: {err}") from None
        values[name] = rules.value(name, value) if rules is not None else value
    return build_config(config_type, values)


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
