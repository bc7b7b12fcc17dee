"""What every agent is to its users (the policy node, the in-process environment, the evaluation):
the observation it acts on, its interface, and the errors and checks around its actions. Apart from
the agents themselves (regolith_policy.agents), so that an agent's module imports this and nothing
imports it back."""

from __future__ import annotations

import dataclasses
from typing import Protocol

import numpy as np

from regolith_contract import panda
from regolith_contract.observation import proprio_observation


@dataclasses.dataclass
class AgentObservation:
    time: float  # s since the episode's start
    q: np.ndarray  # (7,) rad
    qd: np.ndarray  # (7,) rad/s
    tau: np.ndarray  # (7,) Nm, measured
    tcp: np.ndarray  # (3,) the tool point (the controller's ee_pose: panda.TOOL_POINT on the flange), world
    rotation: np.ndarray  # (3, 3) flange rotation, world
    mouth_direction: np.ndarray  # (3,) the tool's mouth direction, flange frame
    is_first: bool = False
    depth: dict | None = None  # depth0, depth1 -> (H, W, 1) uint8 (regolith_contract.observation.depth_observation)
    tool_center_point: np.ndarray | None = None  # (3,) the tool's own cutting edge, flange frame (its description)
    tool_vertices: np.ndarray | None = None  # (V, 3) the tool's mesh, flange frame
    stamp_ns: int = 0  # the joint state's stamp (sim or hardware time)
    tool_point: np.ndarray = dataclasses.field(default_factory=lambda: panda.TOOL_POINT.copy())  # tcp's offset, flange

    def proprio(self) -> np.ndarray:
        return proprio_observation(self.q, self.tau, self.tcp, self.rotation)


class Agent(Protocol):
    """act() returns action_dim values in [-1, 1]; a learned agent whose output is not finite raises
    NonFiniteAction (its users check every agent's action with finite_action as well)."""

    action_dim: int

    def reset(self) -> None: ...

    def act(self, obs: AgentObservation) -> np.ndarray: ...


class CheckpointError(RuntimeError):
    """A policy checkpoint that is missing or does not fit (raised at start-up, never mid-run)."""


class NonFiniteAction(ValueError):
    """An agent's action with NaN or infinite entries: it must not reach the controller."""


def finite_action(action, action_dim: int) -> np.ndarray:
    """The action as float64 (action_dim,), or NonFiniteAction naming the bad entries."""
    a = np.asarray(action, dtype=np.float64).reshape(-1)
    if a.size != action_dim:
        raise ValueError(f"the agent's action has {a.size} values, the mode needs {action_dim}")
    bad = np.flatnonzero(~np.isfinite(a))
    if bad.size:
        raise NonFiniteAction(f"action entries {bad.tolist()} of {action_dim} are not finite "
                              f"({a[bad[:3]].tolist()}{'...' if bad.size > 3 else ''})")
    return a
