"""Do several DreamerV3 learners in one process, each on its own CUDA stream and thread, update
faster together than one alone (not a test)? Separate processes share a GPU by time slices, so
latency-bound updates (thousands of small kernels) of several runs do not overlap; streams of one
process can. Measures aggregate updates/s of K learners (CUDA graphs, random replay data), K = 1, 2, 4.

    python benchmarks/bench_streams.py --preset 12M --seconds 10 --out $OUT/streams.json
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / 'regolith_policy'))

from regolith_policy.dreamer import Agent, Replay, Space, make_config  # noqa: E402


def learner(preset: str, seed: int, envs: int = 4, steps: int = 2000):
    cfg = make_config(preset, {'run.cuda_graph': True, 'run.compile': False, 'run.envs': envs,
                               'run.seed': seed})
    space = {'state': Space((24,), 'float32')}
    agent = Agent(space, 6, cfg, device='cuda')
    replay = Replay(agent.obs_space, 6, cfg, envs, latent=(cfg.model.deter, cfg.model.stoch), seed=seed)
    rng = np.random.default_rng(seed)
    for t in range(steps // envs):
        replay.add({'state': rng.standard_normal((envs, 24)).astype(np.float32),
                    'reward': rng.random(envs).astype(np.float32), 'is_first': np.full(envs, t == 0),
                    'is_last': np.zeros(envs, bool), 'is_terminal': np.zeros(envs, bool),
                    'action': rng.uniform(-1, 1, (envs, 6)).astype(np.float32)})
    for _ in range(5):   # 3 eager warm-ups, the capture, a replay: on the main thread, one at a time
        agent.train(replay.sample(cfg.run.batch_size), replay)
    torch.cuda.synchronize()
    return agent, replay, cfg.run.batch_size


def timed(learners, seconds: float) -> dict:
    counts = [0] * len(learners)
    stop = time.perf_counter() + seconds

    def work(i):
        agent, replay, batch = learners[i]
        with torch.cuda.stream(torch.cuda.Stream()):
            while time.perf_counter() < stop:
                agent.train(replay.sample(batch), replay)
                counts[i] += 1
    threads = [threading.Thread(target=work, args=(i,)) for i in range(len(learners))]
    t0 = time.perf_counter()
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    wall = time.perf_counter() - t0
    return {'learners': len(learners), 'updates': counts, 'wall_s': round(wall, 2),
            'updates_per_s_total': round(sum(counts) / wall, 2),
            'updates_per_s_each': round(sum(counts) / wall / len(learners), 2)}


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument('--preset', default='12M')
    ap.add_argument('--seconds', type=float, default=10.0)
    ap.add_argument('--counts', default='1,2,4')
    ap.add_argument('--out', type=Path, default=None)
    args = ap.parse_args()
    torch.backends.cuda.matmul.allow_tf32 = True
    counts = [int(k) for k in args.counts.split(',')]
    learners = [learner(args.preset, seed) for seed in range(max(counts))]
    result = {'benchmark': 'DreamerV3 learners on CUDA streams of one process', 'preset': args.preset,
              'device': torch.cuda.get_device_name(), 'torch': torch.__version__,
              'date': time.strftime('%Y-%m-%dT%H:%M:%SZ', time.gmtime()), 'rows': []}
    for k in counts:
        row = timed(learners[:k], args.seconds)
        result['rows'].append(row)
        print(json.dumps(row), flush=True)
    if args.out:
        args.out.write_text(json.dumps(result, indent=2) + '\n')


if __name__ == '__main__':
    main()
