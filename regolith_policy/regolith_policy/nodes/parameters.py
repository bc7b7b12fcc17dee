"""The policy and trainer nodes' parameter rules (regolith_ros.parameters)."""

from __future__ import annotations

import dataclasses
import importlib.util
import os
import sys

from regolith_contract import panda
from regolith_contract.actions import ActionScales
from regolith_contract.observation import DEFAULT_CAMERAS, DEPTH_RANGE
from regolith_osc_controller.nodes.parameters import ACTION_MAP, check_config, config_field
from regolith_ros.parameters import (
    Check,
    Choice,
    Flag,
    Items,
    NodeRules,
    Number,
    ParameterError,
    Text,
    anything,
    finite,
    frame,
    identifiers,
    integer,
    joint_names,
    message,
    name,
    non_negative,
    positive,
)


def _simulator_format(rule: str):
    """The simulator's rule `rule` (regolith_sim.nodes.parameters: a tool's or a terrain's format),
    imported when a value is checked: the policy node, which imports this module, loads no simulator."""
    def check(value):
        from regolith_sim.nodes import parameters
        return getattr(parameters, rule).fn(value)
    return check


tool = Check(_simulator_format("tool"), "'' (a tool drawn per episode), 'specialist', 'seed:<n>' or a held-out "
                                        "tool's name")
terrain = Check(_simulator_format("terrain"), "'' (drawn from terrain_pool), 'flat' or 'seed:<n>' with n >= 0")

AGENTS = ("scripted", "random", "dreamer")  # regolith_policy.agents.AGENT_KINDS (not imported: torch)
MODES = Choice("ik", "osc-part", "adaptive")


def _depth_range(value):
    low, high = Items(non_negative, length=2)(value)
    if not low < high:
        raise ValueError("")
    return [low, high]


ACTING = {  # what builds observations and commands (the policy node's code, the trainer's too)
    "control_rate_hz": positive,
    "exact_ticks": Flag(),
    "joint_names": joint_names,
    "base_frame": frame,
    "cameras": identifiers,
    "depth_range": Check(_depth_range, "[near, far] metres with 0 <= near < far"),
    **{n: config_field(n) for n in ACTION_MAP},
}


def _check_policy(values: dict) -> None:
    check_config(values, ACTION_MAP)
    if values.get("agent") == "dreamer":
        path = values.get("checkpoint", "")
        if not path or not os.path.isfile(os.path.expanduser(path)):
            raise ParameterError("checkpoint", path, "agent 'dreamer' needs an existing checkpoint file")


@dataclasses.dataclass(frozen=True)
class PolicyNodeConfig(ActionScales):
    """The policy node's parameters (config/policy.yaml): the action scales (the contract's, as the
    controller's parameters of the same names), what builds observations and commands, and the agent's."""

    mode: str = "adaptive"  # ik | osc-part | adaptive: the action's layout
    control_rate_hz: float = 50.0  # the ticks it acts on
    exact_ticks: bool = True  # stamps that are multiples of the period (lockstep); false: the first at or after
    joint_names: tuple[str, ...] = panda.JOINT_NAMES
    base_frame: str = panda.BASE_LINK  # the controller's frame (world = panda_link0)
    agent: str = "scripted"  # scripted | random | dreamer
    checkpoint: str = ""  # dreamer: policy.safetensors or a checkpoint
    pile_center: tuple[float, ...] = (0.5, 0.0)  # scripted: where it digs (x, y, m)
    pile_top: float = -0.118  # scripted: the pile's top (z, m)
    seed: int = 0  # random and dreamer
    cpu_low_precision: bool = True  # dreamer on a CPU: int8 weights for the large layers
    cameras: tuple[str, ...] = DEFAULT_CAMERAS  # depth0, depth1, ... of a visual agent, in order
    depth_range: tuple[float, ...] = DEPTH_RANGE  # m, of the agent's uint8 depth encoding


POLICY = NodeRules("policy", {
    "mode": MODES,
    "agent": Choice(*AGENTS),
    "checkpoint": Text(),
    "pile_center": Items(finite, length=2, what="2 finite numbers (x, y)"),
    "pile_top": finite,
    "seed": integer,
    "cpu_low_precision": Flag(),
    **ACTING,
}, check=_check_policy)


def _dreamer_config():
    """regolith_policy.dreamer.config without its package, whose __init__ imports torch (seconds):
    the presets and make_config need only the standard library."""
    path = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "dreamer", "config.py")
    spec = importlib.util.spec_from_file_location("_regolith_dreamer_config", path)
    if spec.name not in sys.modules:
        module = importlib.util.module_from_spec(spec)
        sys.modules[spec.name] = module  # its dataclasses look their module up by name
        spec.loader.exec_module(module)
    return sys.modules[spec.name]


def _check_trainer(values: dict) -> None:
    if not values.get("logdir"):
        raise ParameterError("logdir", values.get("logdir", ""), "required: where checkpoints, logs and the curve go")
    overrides = {k[len("config."):]: v for k, v in values.items() if k.startswith("config.")}
    try:  # as the trainer calls it: section.key overrides of the preset
        _dreamer_config().make_config(values.get("preset", "debug"), overrides, run__envs=1)
    except (KeyError, ValueError, TypeError) as err:
        text = message(err)
        bad = [k for k in overrides if k in text]
        key, value = (f"config.{bad[0]}", overrides[bad[0]]) if bad else ("preset", values.get("preset", "debug"))
        raise ParameterError(key, value, text) from None
    check_config(values, ACTION_MAP)


TRAINER = NodeRules("trainer", {
    "logdir": Text(),
    "steps": Number(1, integer=True),
    "preset": name,
    "mode": MODES,
    "seed": Number(integer=True, note="< 0: the simulator draws each episode's"),
    "tool": tool,
    "terrain": terrain,
    "checkpoint_every": Number(0, integer=True, note="0: only at the end"),
    "timeout": positive,
    "resume": Flag(),
    "visual": Flag(),
    **ACTING,
}, patterns={"config.*": anything}, check=_check_trainer)
