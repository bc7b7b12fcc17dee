"""Agents behind one interface, so the policy node and the in-process environment run any of them.

An agent sees an `AgentObservation` (what hardware provides: joint state, the controller's tool
pose, the mounted tool's description, optionally depth images) and returns a normalized action.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Protocol

import numpy as np

from regolith_contract import panda
from regolith_contract.observation import proprio_observation
from regolith_policy.scripted import ScriptedConfig, ScriptedScooper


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


class ScriptedAgent:
    """The scripted scooping baseline (regolith_policy.scripted)."""

    def __init__(self, action_dim: int = 18, config: ScriptedConfig = ScriptedConfig()):
        self.action_dim = action_dim
        self._scooper = ScriptedScooper(config, action_dim)

    def reset(self) -> None:
        self._scooper.reset()

    def act(self, obs: AgentObservation) -> np.ndarray:
        return self._scooper.act(obs.time, obs.tcp, obs.rotation, obs.mouth_direction,
                                 obs.tool_center_point, obs.tool_vertices, control_point=obs.tool_point)

    @property
    def phase(self) -> str:
        return self._scooper.phase.name.lower()


class RandomAgent:
    """Uniform random actions in [-1, 1], drawn afresh each control step: the floor a learned agent must
    clear (Table 1 has no such row). Seeded: episode k after construction draws from (seed, k)."""

    def __init__(self, action_dim: int = 18, seed: int = 0):
        self.action_dim, self.seed, self.episodes = int(action_dim), int(seed), 0
        self.reset()

    def reset(self) -> None:
        self._rng = np.random.default_rng([self.seed, self.episodes])
        self.episodes += 1

    def act(self, obs: AgentObservation) -> np.ndarray:
        return self._rng.uniform(-1.0, 1.0, self.action_dim).astype(np.float32)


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


AGENT_KINDS = ("scripted", "random", "dreamer")


def make_agent(kind: str, action_dim: int, checkpoint: str = "", **options) -> Agent:
    """scripted (options: ScriptedConfig's fields), random (seed) or dreamer (a checkpoint; seed,
    low_precision, device, and policy: one already loaded to share)."""
    if kind == "scripted":
        return ScriptedAgent(action_dim, ScriptedConfig(**options))
    if kind == "random":
        return RandomAgent(action_dim, seed=int(options.get("seed", 0)))
    if kind == "dreamer":
        if not checkpoint and options.get("policy") is None:
            raise CheckpointError("agent 'dreamer' needs a checkpoint (parameter checkpoint:=<path>)")
        path = Path(checkpoint)
        if options.get("policy") is None and not path.exists():
            raise CheckpointError(f"checkpoint {path} does not exist")
        from regolith_policy.dreamer_agent import DreamerAgent  # torch only when asked for
        return DreamerAgent(path, action_dim, device=options.get("device"), seed=int(options.get("seed", 0)),
                            low_precision=bool(options.get("low_precision", False)), policy=options.get("policy"))
    raise ValueError(f"unknown agent {kind!r}: use one of {', '.join(AGENT_KINDS)}")
