"""The action modes, layouts and the action-to-command map: defined in the contract
(regolith_contract.actions, one place for the policy and the controller), re-exported here."""

from regolith_contract.actions import (  # noqa: F401
                                       ACTION_DIM,
                                       ACTION_SCALE_FIELDS,
                                       AXES,
                                       DEFAULT_SCALES,
                                       GAIN_MAPPINGS,
                                       MODE_LABELS,
                                       ActionScales,
                                       Command,
                                       Mode,
                                       UnknownMode,
                                       action_layout,
                                       action_to_command,
                                       command_to_action,
                                       parse_mode,
)
