"""DreamerV3 learns: the debug preset on a tiny vectorized point-to-target task improves its
return clearly within about a minute on one CPU core."""

from __future__ import annotations

import os
import time

import numpy as np
import pytest
import torch

from regolith_policy.dreamer import Space, Trainer, evaluate, make_config


class PointEnv:
    """Vectorized, auto-resetting: move a 2-D point (pos += 0.2 a, clipped to [-1, 1]) to a target.
    obs 'state' = (pos, target); reward = -|pos - target| on arrival; 25-step episodes (truncated,
    never terminal). `target` fixes the target; None draws one per episode."""

    def __init__(self, num_envs=4, length=25, seed=0, target=None):
        self.num_envs, self.length, self.fixed = num_envs, length, target
        self.rng = np.random.default_rng(seed)
        self.single_observation_space = {'state': Space((4,), 'float32')}
        self.single_action_space = type('Box', (), {'shape': (2,)})()
        self.pos = np.zeros((num_envs, 2))
        self.target = np.zeros((num_envs, 2))
        self.t = np.zeros(num_envs, int)
        self.done = np.ones(num_envs, bool)

    def _obs(self, reward, first, last):
        dist = np.linalg.norm(self.pos - self.target, axis=1)
        return {'state': np.concatenate([self.pos, self.target], 1).astype(np.float32),
                'reward': reward.astype(np.float32), 'is_first': first, 'is_last': last,
                'is_terminal': np.zeros(self.num_envs, bool), 'log/dist': dist}

    def _reset(self, m):
        self.pos[m] = self.rng.uniform(-1, 1, (m.sum(), 2))
        self.target[m] = self.rng.uniform(-1, 1, (m.sum(), 2)) if self.fixed is None else self.fixed
        self.t[m] = 0
        self.done[m] = False

    def reset(self):
        m = np.ones(self.num_envs, bool)
        self._reset(m)
        return self._obs(np.zeros(self.num_envs), m.copy(), np.zeros(self.num_envs, bool))

    def step(self, action):
        action = np.clip(np.asarray(action, np.float64), -1, 1)
        first = self.done.copy()            # these envs ignore the action and start anew
        live = ~first
        self.pos[live] = np.clip(self.pos[live] + 0.2 * action[live], -1, 1)
        self.t[live] += 1
        reward = np.where(first, 0.0, -np.linalg.norm(self.pos - self.target, axis=1))
        if first.any():
            self._reset(first)
        last = (self.t >= self.length) & live
        self.done = last.copy()
        return self._obs(reward, first, last)


@pytest.mark.parametrize('actor_grad', ['reinforce', 'backprop'])
def test_debug_preset_learns_point_to_target(tmp_path, actor_grad):
    torch.set_num_threads(1)
    torch.manual_seed(0)
    target = (0.6, 0.6)
    # 25-step episodes: a 20-step horizon (gamma 0.95) instead of 333 lets the critic converge in
    # the few hundred updates a CI minute allows; everything else is the debug preset.
    cfg = make_config('debug', {'loss.horizon': 20, 'run.seed': 0, 'loss.actor_grad': actor_grad})
    trainer = Trainer(PointEnv(cfg.run.envs, seed=0, target=target), cfg, tmp_path)
    before = evaluate(trainer.agent, PointEnv(8, seed=123, target=target), 16)['mean']
    t0 = time.perf_counter()
    out = trainer.run(1200)
    after = evaluate(trainer.agent, PointEnv(8, seed=123, target=target), 16)['mean']
    print(f'return {before:.1f} -> {after:.1f} after {out["updates"]} updates, '
          f'{time.perf_counter() - t0:.0f} s')
    # A random policy scores about -25, the best possible about -5.
    assert after > before + 8, (before, after)
    assert trainer.plot().exists()


@pytest.mark.skipif(not os.environ.get('REGOLITH_SLOW_TESTS'),
                    reason='2-5 minutes on a shared CPU; set REGOLITH_SLOW_TESTS=1')
def test_debug_preset_learns_random_targets(tmp_path):
    """The harder variant: a new target every episode, so the policy must read it from the
    observation. Measured here: about -27 -> -6 (optimum about -5) in 5000 env steps."""
    torch.set_num_threads(1)
    torch.manual_seed(0)
    cfg = make_config('debug', {'loss.horizon': 20, 'run.seed': 0})
    trainer = Trainer(PointEnv(cfg.run.envs, seed=0), cfg, tmp_path)
    before = evaluate(trainer.agent, PointEnv(8, seed=123), 16)['mean']
    trainer.run(5000)
    after = evaluate(trainer.agent, PointEnv(8, seed=123), 16)['mean']
    assert after > before + 12, (before, after)
