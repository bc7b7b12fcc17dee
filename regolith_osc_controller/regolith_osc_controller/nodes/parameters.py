"""The controller node's parameter rules (regolith_ros.parameters): every ControllerConfig
field, checked by the config itself (types, lengths, ranges, and together: kp_min <= kp_max, ...),
plus the node's own lockstep parameters (ControllerNodeConfig). ACTION_MAP names the fields that map actions to
commands,
which the policy node declares too."""

from __future__ import annotations

import dataclasses

from regolith_contract.actions import ACTION_SCALE_FIELDS
from regolith_osc_controller.config import RENAMED, ConfigError, ControllerConfig
from regolith_ros.parameters import Disallowed, Flag, NodeRules, ParameterError, positive

ACTION_MAP = ACTION_SCALE_FIELDS  # the contract's action scales: the policy declares them too
FIELDS = tuple(ControllerConfig().to_mapping())


def config_field(name: str):
    """A rule for one ControllerConfig field: what the config accepts for it, the rest at defaults."""
    def check(value):
        try:
            return ControllerConfig.from_mapping({name: value}).to_mapping()[name]
        except ConfigError as err:
            raise Disallowed(f"what ControllerConfig allows ({err})") from None
    check.allowed = "what regolith_osc_controller.config.ControllerConfig allows"
    return check


def check_config(values: dict, names=FIELDS) -> None:
    """The given fields of `names` together, as one ControllerConfig (the rest at defaults)."""
    given = {k: v for k, v in values.items() if k in names}
    try:
        ControllerConfig.from_mapping(given)
    except ConfigError as err:
        raise ParameterError(", ".join(sorted(given)), "...", f"not allowed together: {err}") from None


@dataclasses.dataclass(frozen=True)
class ControllerNodeConfig:
    """The controller node's own parameters, besides every ControllerConfig field (config/controller.yaml
    holds both; docs/interfaces.md says what they do)."""

    follow_tool_geometry: bool = True  # the payload from the latched tool/geometry
    command_lockstep: bool = False  # a control tick's joint state waits for its command
    command_rate_hz: float = 50.0  # the policy's rate: which stamps are control ticks
    command_wait_timeout: float = 2.0  # wall s a state waits for its command (then a miss)
    command_resend_period: float = 1.0  # wall s between repeats of a waiting state's ee_pose


CONTROLLER = NodeRules("controller", {
    **{name: config_field(name) for name in FIELDS},
    "follow_tool_geometry": Flag(),
    "command_lockstep": Flag(),
    "command_rate_hz": positive,
    "command_wait_timeout": positive,
    "command_resend_period": positive,
}, check=check_config, renamed=RENAMED)
