"""Depth images as the agent sees them: uint8 maps of a fixed metric range, one per camera. The
encoding is the contract's (regolith_contract.observation: one definition for the in-process
environment and the policy node), re-exported here."""

from regolith_contract.observation import DEPTH_RANGE, depth_observation  # noqa: F401
