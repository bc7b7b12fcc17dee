"""A trained DreamerV3 policy behind the agent interface (regolith_policy.interface), for the policy node.

Loads an inference-only export (or a full checkpoint) with regolith_policy.dreamer.load_policy, holds
the RSSM carry between steps and resets it when an episode starts. The observation is the paper's
proprioceptive vector (23 floats, regolith_contract.observation.proprio_observation); a visual checkpoint also
needs the two depth maps, which the node passes when it subscribes to the cameras.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from regolith_policy.interface import AgentObservation, CheckpointError, NonFiniteAction, finite_action


def load_checkpoint(path: Path, device: str | None = None, low_precision: bool = False):
    """The inference policy of a checkpoint or export; CheckpointError if it cannot be loaded or any
    of its weights is not finite (a diverged run's checkpoint would act NaN)."""
    import torch

    from regolith_policy.dreamer import CheckpointError as DreamerCheckpointError
    from regolith_policy.dreamer import load_policy
    try:
        # float32 first: int8 packing (low_precision) would hide NaN weights from the check below
        policy = load_policy(path, device=device, low_precision=False)
    except (FileNotFoundError, DreamerCheckpointError, KeyError, ValueError) as err:
        raise CheckpointError(f"cannot load DreamerV3 checkpoint {path}: {err}") from None
    tensors = [*policy.net.named_parameters(), *policy.net.named_buffers()]
    bad = [name for name, t in tensors if t.is_floating_point() and not bool(torch.isfinite(t).all())]
    if bad:
        raise CheckpointError(f"DreamerV3 checkpoint {path}: {len(bad)} of {len(tensors)} weight tensors hold NaN or "
                              f"infinite values ({', '.join(bad[:3])}{', ...' if len(bad) > 3 else ''})")
    if low_precision and policy.device.type == "cpu":
        policy.to_low_precision()
    return policy


class DreamerAgent:
    """`seed`: the world model samples its stochastic latent even when acting (DreamerV3 does); torch's
    generator is re-seeded with seed + episode number at each reset, so that a lockstep graph run
    repeats exactly. `low_precision`: on a CPU, int8 weights (regolith_policy.dreamer.int8). `policy`: one
    already loaded (load_checkpoint), shared by agents that act in parallel environments (each holds
    its own carry), instead of loading `path` again."""

    def __init__(self, path: Path, action_dim: int, device: str | None = None, seed: int = 0,
                 low_precision: bool = False, policy=None):
        self.seed, self.episodes = int(seed), 0
        self.policy = policy if policy is not None else load_checkpoint(path, device, low_precision)
        if self.policy.act_dim != action_dim:
            raise CheckpointError(f"checkpoint {path} acts in {self.policy.act_dim} dimensions, the node's mode "
                                  f"needs {action_dim}")
        self.action_dim = action_dim
        self.keys = tuple(self.policy.obs_space)
        if "proprio" not in self.keys:
            raise CheckpointError(f"checkpoint {path} has no 'proprio' input (inputs: {list(self.keys)})")
        self._warm_up()
        self.reset()

    def _warm_up(self) -> None:
        """Steps on a blank observation at load, so that no commanded step pays for building the
        fast path: on a CPU in low precision, the trace (paper_proprio: 0.3 s) and TorchScript's
        optimizing second run (0.05 s); on CUDA, the three eager warm-up calls and the capture of
        the step's CUDA graph (agent.GraphedFunction), and torch.compile. reset() re-seeds torch
        afterwards, so acting is as without the warm-up."""
        steps = 4 if self.policy.cuda else 2 if self.policy.low_precision else 0
        blank = {key: np.zeros((1, *space.shape), space.dtype) for key, space in self.policy.obs_space.items()}
        carry = self.policy.initial(1)
        for k in range(steps):
            carry, _, _ = self.policy.policy(carry, {**blank, "is_first": np.array([k == 0])}, mode="eval")

    def reset(self) -> None:
        import torch
        torch.manual_seed(self.seed + self.episodes)
        self.episodes += 1
        self.carry = self.policy.initial(1)
        self._first = True

    def act(self, obs: AgentObservation) -> np.ndarray:
        inputs = {"proprio": obs.proprio()[None], "is_first": np.array([obs.is_first or self._first])}
        for key in self.keys:
            if key == "proprio":
                continue
            if obs.depth is None or key not in obs.depth:
                raise ValueError(f"the checkpoint needs the depth input {key!r}, which is not available")
            inputs[key] = np.asarray(obs.depth[key])[None]
        self._first = False
        self.carry, action, _ = self.policy.policy(self.carry, inputs, mode="eval")
        action = action.detach().float().cpu().numpy() if hasattr(action, "detach") else np.asarray(action)
        try:
            action = finite_action(action, self.action_dim)
        except NonFiniteAction as err:
            # the recurrent state it came from is dropped: the next step starts afresh, as an episode does
            self.carry, self._first = self.policy.initial(1), True
            raise NonFiniteAction(f"DreamerV3 policy: {err}") from None
        return np.clip(action, -1.0, 1.0).astype(np.float32)
