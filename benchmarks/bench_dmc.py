"""DreamerV3 on a standard benchmark (not a test): a DeepMind Control Suite proprioceptive task from
dm_control, under the official DreamerV3 protocol (action repeat 2, 1000-frame episodes, the 12M
model, train ratio 512), scored against the published training returns (shared reference
dreamerv3.md: cartpole_swingup 840 at 250K env frames, ...).

    pip install dm_control                        # a benchmark dependency only (not in CI)
    python benchmarks/bench_dmc.py --task cartpole_swingup --minutes 9 --device cuda --out $OUT/dmc
    python benchmarks/bench_dmc.py --task cartpole_swingup --frames 6000 --preset debug  # CPU smoke run

A wall-clock budget (--minutes) stops a run that has not reached --frames; with --resume, the next
call (same --out, on the same machine: the replay stays there) goes on from the checkpoint, the
replay and the summary, so 250K frames fit calls of 10 minutes. Writes to --out:
scalars.csv (the trainer's log), curve.png (episode return over env frames, the published figure
marked), summary.json (frames, wall time, throughput, the last episodes' returns, an evaluation
of the final policy) and the final checkpoint.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / 'regolith_policy'))   # runnable without the ROS workspace overlay

from regolith_policy.dreamer import Space, Trainer, evaluate, make_config, plot_curve  # noqa: E402

from bench_dreamer import device_name  # noqa: E402

# Official DreamerV3 DMC proprio training returns at 250K env frames (mean of 5 seeds).
PUBLISHED_250K = {'cartpole_swingup': 840, 'reacher_easy': 963, 'walker_walk': 890,
                  'cheetah_run': 481, 'pendulum_swingup': 848, 'cartpole_balance': 976}


class DMCVecEnv:
    """num_envs dm_control environments behind the trainer's vectorized API. Observations are the
    task's arrays flattened into one float32 'state' vector; each agent step repeats the action
    `repeat` times and sums the rewards. An env whose episode ended starts a new one at its next
    step, ignoring that step's action (is_first), as DreamerV3's drivers do."""

    def __init__(self, task: str, num_envs: int, repeat: int = 2, seed: int = 0):
        os.environ.setdefault('MUJOCO_GL', 'disable')   # no rendering: proprioceptive only
        from dm_control import suite
        domain, _, name = task.partition('_')
        if (domain, name) not in suite.ALL_TASKS:
            raise ValueError(f'unknown dm_control task {task!r}')
        self.envs = [suite.load(domain, name, task_kwargs={'random': seed + i}) for i in range(num_envs)]
        self.num_envs, self.repeat = num_envs, repeat
        spec = self.envs[0].action_spec()
        self.low, self.high = spec.minimum.astype(np.float64), spec.maximum.astype(np.float64)
        size = sum(int(np.prod(s.shape)) for s in self.envs[0].observation_spec().values())
        self.single_observation_space = {'state': Space((size,), 'float32')}
        self.single_action_space = type('Box', (), {'shape': spec.shape})()
        self.done = np.ones(num_envs, bool)
        self._state = np.zeros((num_envs, size), np.float32)

    @staticmethod
    def _flat(observation) -> np.ndarray:
        return np.concatenate([np.asarray(v, np.float32).ravel() for v in observation.values()])

    def _obs(self, reward, first, last, terminal):
        return {'state': self._state.copy(), 'reward': reward.astype(np.float32), 'is_first': first,
                'is_last': last, 'is_terminal': terminal}

    def reset(self):
        for i, env in enumerate(self.envs):
            self._state[i] = self._flat(env.reset().observation)
        self.done[:] = False
        n = self.num_envs
        return self._obs(np.zeros(n), np.ones(n, bool), np.zeros(n, bool), np.zeros(n, bool))

    def step(self, action):
        action = np.asarray(action, np.float64).reshape(self.num_envs, -1)
        # the agent acts in [-1, 1]; DMC's bounds are [-1, 1] too, mapped in case a task differs
        action = self.low + (np.clip(action, -1, 1) + 1) / 2 * (self.high - self.low)
        n = self.num_envs
        reward, first = np.zeros(n), self.done.copy()
        last, terminal = np.zeros(n, bool), np.zeros(n, bool)
        for i, env in enumerate(self.envs):
            if first[i]:
                self._state[i] = self._flat(env.reset().observation)
                continue
            for _ in range(self.repeat):
                ts = env.step(action[i])
                reward[i] += ts.reward or 0.0
                if ts.last():
                    break
            self._state[i] = self._flat(ts.observation)
            last[i] = ts.last()
            terminal[i] = ts.last() and ts.discount == 0.0   # DMC tasks end by time limit only
        self.done = last.copy()
        return self._obs(reward, first, last, terminal)


def plot(logdir: Path, task: str, repeat: int) -> Path:
    """Episode return over env frames, the published figure marked."""
    published = PUBLISHED_250K.get(task)
    reference = {f'published DreamerV3 at 250K frames ({published})': ([250_000], [published])} if published else None
    return plot_curve(logdir, reference=reference, x_scale=repeat, xlabel='env frames (agent steps x action repeat)',
                      title=f'DreamerV3 (this implementation), dmc {task}', ylim=(0, 1000))


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--task', default='cartpole_swingup')
    ap.add_argument('--frames', type=int, default=250_000, help='env frames to train for')
    ap.add_argument('--minutes', type=float, default=0.0, help='wall-clock budget (0: none)')
    ap.add_argument('--preset', default='12M')
    ap.add_argument('--envs', type=int, default=4)
    ap.add_argument('--repeat', type=int, default=2)
    ap.add_argument('--train-ratio', type=float, default=512.0)
    ap.add_argument('--cuda-graph', default='on', choices=['on', 'off'])
    ap.add_argument('--compile', default='on', choices=['on', 'off'], help="torch.compile'd RSSM steps (CUDA)")
    ap.add_argument('--device', default='auto')
    ap.add_argument('--seed', type=int, default=0)
    ap.add_argument('--eval-episodes', type=int, default=4)
    ap.add_argument('--checkpoint', action=argparse.BooleanOptionalAction, default=True,
                    help='save the final checkpoint into --out (a 12M one is ~150 MB)')
    ap.add_argument('--resume', action='store_true',
                    help="continue the run in --out (checkpoint, replay and summary; saves them again at the "
                         "end): one run over several calls of a time-limited machine")
    ap.add_argument('--plot-only', action='store_true', help="redraw --out's curve.png and exit")
    ap.add_argument('--out', type=Path, default=ROOT / 'runs' / 'dmc')
    args = ap.parse_args(argv)
    if args.plot_only:
        print(plot(args.out, args.task, args.repeat))
        return {}

    device = torch.device('cuda' if args.device == 'auto' and torch.cuda.is_available()
                          else ('cpu' if args.device == 'auto' else args.device))
    if device.type == 'cuda':
        torch.backends.cuda.matmul.allow_tf32 = True
    torch.manual_seed(args.seed)
    env = DMCVecEnv(args.task, args.envs, args.repeat, args.seed)
    cfg = make_config(args.preset, {'run.envs': args.envs, 'run.train_ratio': args.train_ratio,
                                    'run.seed': args.seed, 'run.log_every': 2000, 'run.save_every': 0,
                                    'run.cuda_graph': args.cuda_graph == 'on',
                                    'run.compile': args.compile == 'on', 'run.save_replay': args.resume})
    args.out.mkdir(parents=True, exist_ok=True)
    out_json = args.out / 'summary.json'
    previous = json.loads(out_json.read_text()) if args.resume and out_json.exists() else {}
    trainer = Trainer(env, cfg, args.out, resume=args.resume, device=device)
    if args.resume and trainer.step and not previous:
        sys.exit(f'{args.out} has a checkpoint but no summary.json to resume from')
    steps = args.frames // args.repeat                     # agent steps over all envs
    deadline = time.monotonic() + args.minutes * 60 if args.minutes else float('inf')
    summary = {'benchmark': f'DreamerV3 on dmc {args.task} (proprio)',
               'date': datetime.datetime.now(datetime.timezone.utc).isoformat(timespec='seconds'),
               'device': device_name(device),
               'torch': torch.__version__, 'preset': args.preset, 'envs': args.envs,
               'action_repeat': args.repeat, 'train_ratio': args.train_ratio,
               'cuda_graph': cfg.run.cuda_graph and device.type == 'cuda',
               'compile': cfg.run.compile and device.type == 'cuda',
               'published_250k_frames': PUBLISHED_250K.get(args.task),
               'command': ' '.join(['python', 'benchmarks/bench_dmc.py', *(argv or sys.argv[1:])])}
    # a resumed run goes on counting where its last call stopped (episodes in progress restart)
    scores = list(previous.get('episode_returns', []))
    prior_wall = float(previous.get('wall_s', 0.0))
    summary['calls'] = int(previous.get('calls', 0)) + 1
    t0 = time.perf_counter()
    while trainer.step < steps and time.monotonic() < deadline:
        chunk = trainer.run(min(steps, trainer.step + 1000 * args.envs))
        scores += chunk['scores']
        wall = prior_wall + time.perf_counter() - t0
        recent = scores[-10:]
        summary.update(frames=trainer.step * args.repeat, updates=trainer.updates, episodes=len(scores),
                       wall_s=round(wall, 1), frames_per_s=round(trainer.step * args.repeat / wall, 1),
                       agent_steps_per_s=round(trainer.step / wall, 1),
                       last10_mean_return=round(float(np.mean(recent)), 1) if recent else None,
                       best_return=round(float(max(scores)), 1) if scores else None,
                       episode_returns=[round(x, 1) for x in scores])
        out_json.write_text(json.dumps(summary, indent=2) + '\n')   # kept if a time limit stops the run
        print(f"{summary['frames']:7d} frames  {len(scores):4d} episodes  last-10 return "
              f"{summary['last10_mean_return']}  {summary['frames_per_s']} frames/s  "
              f"{trainer.updates} updates", flush=True)
    if args.checkpoint or args.resume:
        trainer.save()
    try:
        plot(args.out, args.task, args.repeat)
    except ImportError as e:  # a GPU machine without matplotlib: redraw later with --plot-only
        print(f'no curve.png ({e})')
    if args.eval_episodes:
        ev = evaluate(trainer.agent, DMCVecEnv(args.task, args.eval_episodes, args.repeat, 10_000 + args.seed),
                      args.eval_episodes)
        summary['eval_return'] = {'mean': round(ev['mean'], 1), 'episodes': [round(s, 1) for s in ev['scores']]}
    out_json.write_text(json.dumps(summary, indent=2) + '\n')
    print(json.dumps(summary, indent=2))
    return summary


if __name__ == '__main__':
    main()
