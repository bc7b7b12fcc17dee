"""Training loop over a vectorized environment, checkpoints and resume, CSV logs and the plot.

Environment API (gymnasium-like, vectorized over E envs, auto-reset):
    env.num_envs: int
    env.single_observation_space: dict or gymnasium Dict of per-env spaces (shape, dtype)
    env.single_action_space: Box with shape (A,) in [-1, 1]
    env.reset() -> obs;  env.step(action (E, A) float32 in [-1, 1]) -> obs
obs is a dict of (E, ...) arrays: the observation keys (vectors float, symlogged by the agent;
images uint8 (E, H, W, C) or float in [0, 1]), 'reward' (E,) float, 'is_first', 'is_last',
'is_terminal' (E,) bool, and any 'log/<name>' keys (ignored by the agent, summed per episode in
the logs). After a step with is_last, the next step() ignores its action for that env and returns
the first observation of a new episode (is_first True, reward 0).

    trainer = Trainer(env, make_config('debug'), logdir)
    trainer.run(steps=20_000)          # resumes from logdir/checkpoint.safetensors if present

Train ratio = replayed steps per env step, so each env step owes train_ratio / (B * T) updates
(256 / (16 * 64) = 1/4: 4 updates every 16 env steps).
"""

from __future__ import annotations

import csv
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

from .agent import Agent
from .config import Config
from .models import FLAGS, agent_space
from .replay import Replay

CHECKPOINT = 'checkpoint.safetensors'


def env_spaces(env) -> tuple[dict, int]:
    space = getattr(env, 'single_observation_space', None) or env.observation_space
    space = dict(getattr(space, 'spaces', space))
    act = getattr(env, 'single_action_space', None) or env.action_space
    return agent_space(space), int(act.shape[-1])


class CSVLogger:
    """Long-format scalars (step, key, value): new keys can appear at any time."""

    def __init__(self, path: Path):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        new = not self.path.exists()
        self.file = open(self.path, 'a', newline='')
        self.writer = csv.writer(self.file)
        if new:
            self.writer.writerow(['step', 'key', 'value'])

    def write(self, step: int, scalars: dict) -> None:
        for key, value in scalars.items():
            self.writer.writerow([step, key, f'{float(value):.6g}'])
        self.file.flush()

    def close(self):
        self.file.close()


def read_scalars(path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    series = defaultdict(lambda: ([], []))
    with open(path, newline='') as f:
        for row in csv.DictReader(f):
            s = series[row['key']]
            s[0].append(int(row['step']))
            s[1].append(float(row['value']))
    return {k: (np.array(x), np.array(y)) for k, (x, y) in series.items()}


def plot_curve(logdir, key: str = 'episode/score', out: str = 'curve.png',
               reference: dict | None = None, x_scale: float = 1.0, xlabel: str = 'env steps',
               title: str | None = None, ylim: tuple | None = None) -> Path:
    """Learning curve from logdir/scalars.csv (episodes and a moving average); `reference` maps a
    label to (steps, scores) drawn for comparison (e.g. published numbers: a line, or a star for a
    single point). `x_scale` multiplies the logged steps (e.g. by the action repeat for frames)."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    logdir = Path(logdir)
    series = read_scalars(logdir / 'scalars.csv')
    fig, ax = plt.subplots(figsize=(6, 3.5), dpi=120)
    if key in series:
        x, y = series[key]
        x = x * x_scale
        ax.plot(x, y, '.', alpha=0.3, ms=3, label='episodes')
        k = max(1, len(y) // 20)
        if len(y) >= k:
            smooth = np.convolve(y, np.ones(k) / k, mode='valid')
            ax.plot(x[k - 1:], smooth, label=f'mean of {k}')
    for label, (rx, ry) in (reference or {}).items():
        ax.plot(rx, ry, 'k*' if len(rx) == 1 else 'k--', ms=12, label=label)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(key)
    if title:
        ax.set_title(title)
    if ylim:
        ax.set_ylim(*ylim)
    ax.grid(alpha=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8)
    fig.tight_layout()
    path = logdir / out
    fig.savefig(path)
    plt.close(fig)
    return path


class Trainer:
    def __init__(self, env, config: Config, logdir, resume: bool = True, device=None):
        self.env, self.config = env, config
        self.logdir = Path(logdir)
        self.logdir.mkdir(parents=True, exist_ok=True)
        obs_space, act_dim = env_spaces(env)
        self.num_envs = int(env.num_envs)
        self.agent = Agent(obs_space, act_dim, config, device=device)
        m = config.model
        self.replay = Replay(self.agent.obs_space, act_dim, config, self.num_envs,
                             latent=(m.deter, m.stoch), seed=config.run.seed)
        run = config.run
        self.ratio = run.train_ratio / (run.batch_size * run.batch_length)   # updates per step
        self.step = 0            # env steps over all envs
        self.updates = 0
        self.owed = 0.0          # fractional updates not yet done
        self.episodes = 0
        if resume and (self.logdir / CHECKPOINT).exists():
            self.load(self.logdir / CHECKPOINT)
        config.save(self.logdir / 'config.json')
        self.logger = CSVLogger(self.logdir / 'scalars.csv')
        self._obs = None
        self._carry = None
        self._ep = None

    # --- loop ------------------------------------------------------------------------------------

    def run(self, steps: int, progress: bool = False) -> dict:
        """Collect and train until `steps` env steps in total (counted over all envs). Returns
        the counters and the episodes finished meanwhile: their scores and, for each, the env
        step count at which it ended (`score_steps`, what scalars.csv logs it at)."""
        run = self.config.run
        if self._obs is None:
            self._obs = self.env.reset()
            self._carry = self.agent.initial(self.num_envs)
            self._ep = {'score': np.zeros(self.num_envs), 'length': np.zeros(self.num_envs, int),
                        'logs': defaultdict(lambda: np.zeros(self.num_envs))}
        train_metrics = defaultdict(list)
        last_log = self.step
        t0, s0 = time.perf_counter(), self.step
        scores, score_steps = [], []
        min_steps = max(run.train_start, run.batch_size * run.batch_length)
        bar = None
        if progress:
            from tqdm import tqdm
            bar = tqdm(total=steps, initial=self.step, unit='step')
        while self.step < steps:
            obs = self._obs
            self._carry, action, out = self.agent.policy(self._carry, obs, 'train')
            self.replay.add({**{k: obs[k] for k in (*self.agent.obs_space, *FLAGS)},
                             'action': action, **out})
            self._obs = obs = self.env.step(action)
            finished = self._track(obs)
            self.step += self.num_envs
            scores += finished
            score_steps += [self.step] * len(finished)
            if self.replay.ready(min_steps):
                self.owed += self.ratio * self.num_envs
                while self.owed >= 1.0:
                    metrics = self.agent.train(self.replay.sample(run.batch_size), self.replay)
                    for k, v in metrics.items():
                        train_metrics[k].append(v)
                    self.owed -= 1.0
                    self.updates += 1
            if bar is not None:
                bar.update(self.num_envs)
            if self.step - last_log >= run.log_every or self.step >= steps:
                dt = time.perf_counter() - t0
                scalars = {f'train/{k}': float(np.mean(v)) for k, v in train_metrics.items()}
                scalars.update({'fps': (self.step - s0) / max(dt, 1e-9), 'updates': self.updates,
                                'replay/size': len(self.replay),
                                'replay/online_samples': self.replay.stats['online_samples']})
                self.logger.write(self.step, scalars)
                train_metrics.clear()
                last_log = self.step
            if run.save_every and self.step % run.save_every < self.num_envs:
                self.save()
        if bar is not None:
            bar.close()
        return {'step': self.step, 'updates': self.updates, 'episodes': self.episodes,
                'scores': scores, 'score_steps': score_steps, 'seconds': time.perf_counter() - t0}

    def _track(self, obs: dict) -> list[float]:
        """Episode score/length and summed `log/` keys; logs each finished episode."""
        ep = self._ep
        first, last = np.asarray(obs['is_first']), np.asarray(obs['is_last'])
        for key in ('score', 'length'):
            ep[key][first] = 0
        for key in ep['logs']:
            ep['logs'][key][first] = 0
        ep['score'] += np.where(first, 0.0, np.asarray(obs['reward'], np.float64))
        ep['length'] += ~first
        for key, value in obs.items():
            if key.startswith('log/'):
                ep['logs'][key] += np.asarray(value, np.float64).reshape(self.num_envs, -1).sum(-1)
        finished = []
        for i in np.flatnonzero(last):
            scalars = {'episode/score': ep['score'][i], 'episode/length': ep['length'][i]}
            scalars.update({f'episode/{k[4:]}': v[i] for k, v in ep['logs'].items()})
            self.logger.write(self.step + self.num_envs, scalars)
            finished.append(float(ep['score'][i]))
            self.episodes += 1
        return finished

    # --- checkpoints -----------------------------------------------------------------------------

    def save(self, path=None, replay: bool | None = None) -> Path:
        path = Path(path or self.logdir / CHECKPOINT)
        extra = {'step': self.step, 'updates': self.updates, 'owed': self.owed,
                 'episodes': self.episodes}
        self.agent.save(path, extra)
        if self.config.run.save_replay if replay is None else replay:
            self.replay.save(path.with_name('replay.npz'))
        return path

    def load(self, path) -> None:
        """Resume: parameters, optimizer, normalizer and counters; the replay if saved beside."""
        extra = self.agent.load(path)
        self.step, self.updates = int(extra.get('step', 0)), int(extra.get('updates', 0))
        self.owed, self.episodes = float(extra.get('owed', 0.0)), int(extra.get('episodes', 0))
        replay_file = Path(path).with_name('replay.npz')
        if replay_file.exists():
            self.replay.load(replay_file)

    def export(self, path=None) -> Path:
        return self.agent.export_policy(path or self.logdir / 'policy.safetensors')

    def plot(self) -> Path:
        return plot_curve(self.logdir)


def evaluate(policy, env, episodes: int, mode: str = 'eval', max_steps: int = 100_000) -> dict:
    """Mean score of `episodes` finished episodes of `policy` (a Policy or Agent) on `env`."""
    obs = env.reset()
    carry = policy.initial(env.num_envs)
    score = np.zeros(env.num_envs)
    scores = []
    for _ in range(max_steps):
        carry, action, _ = policy.policy(carry, obs, mode)
        obs = env.step(action)
        first = np.asarray(obs['is_first'])
        score[first] = 0
        score += np.where(first, 0.0, np.asarray(obs['reward'], np.float64))
        scores += [float(score[i]) for i in np.flatnonzero(obs['is_last'])]
        if len(scores) >= episodes:
            break
    return {'mean': float(np.mean(scores[:episodes])), 'scores': scores[:episodes]}
