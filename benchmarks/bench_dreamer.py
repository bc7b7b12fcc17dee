"""DreamerV3 speed (not a test): deployed-policy step latency and training throughput.

(1) Latency of one deployed policy step at batch 1 (encoder + RSSM posterior step + actor, from
    numpy observation to numpy action), median over many steps after warm-up, for paper_proprio
    (23 floats) and paper_visual (+ two 128x128 depth maps). Targets: < 5 ms on CPU, < 1 ms on CUDA.
(2) Training throughput of paper_proprio: env steps per second including training at train
    ratio 256 (16 x 64 batches: 4 updates every 16 env steps) with 16 synthetic envs producing
    the excavation observation shapes. Target: >= 60 env steps/s on CUDA.
On CUDA each figure is taken in three variants: 'eager' (--compile off: plain PyTorch), 'graph'
(CUDA graphs of the whole update and of the policy step) and 'compiled' (--compile on:
torch.compile'd RSSM steps inside those CUDA graphs).

    python benchmarks/bench_dreamer.py --device cuda --out $OUT/dreamer_cuda.json   # GPU, ~6 min
    python benchmarks/bench_dreamer.py --device cpu             # CPU latency of the paper presets
    python benchmarks/bench_dreamer.py --device cpu --preset debug --quick   # smoke run, seconds
Writes benchmarks/results/dreamer_<device>.json (device name, torch version, date).
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / 'regolith_policy'))   # runnable without the ROS workspace overlay

from regolith_policy.dreamer import PAPER_SPACES, Policy, Trainer, make_config, memory_report, parameter_counts  # noqa: E402
from regolith_policy.dreamer.agent import UPDATE_PHASES  # noqa: E402
from regolith_policy.dreamer.int8 import cpu_flags  # noqa: E402

RESULTS = ROOT / 'benchmarks' / 'results'


class SyntheticExcavationEnv:
    """Vectorized env with the excavation observation shapes and 15 s (750-step) episodes; random
    content (the benchmark measures compute, not learning)."""

    def __init__(self, num_envs: int, space: dict, act_dim: int, seed: int = 0, length: int = 750):
        self.num_envs, self.length = num_envs, length
        self.single_observation_space = space
        self.single_action_space = type('Box', (), {'shape': (act_dim,)})()
        self.rng = np.random.default_rng(seed)
        self.t = np.zeros(num_envs, int)

    def _obs(self, first, last):
        E = self.num_envs
        obs = {}
        for key, s in self.single_observation_space.items():
            if s.dtype == 'uint8':
                obs[key] = self.rng.integers(0, 256, (E, *s.shape), np.uint8)
            else:
                obs[key] = self.rng.standard_normal((E, *s.shape), np.float32)
        obs.update(reward=self.rng.standard_normal(E).astype(np.float32) * (~first),
                   is_first=first, is_last=last, is_terminal=np.zeros(E, bool))
        return obs

    def reset(self):
        self.t[:] = 0
        return self._obs(np.ones(self.num_envs, bool), np.zeros(self.num_envs, bool))

    def step(self, action):
        assert action.shape == (self.num_envs, self.single_action_space.shape[0])
        first = self.t >= self.length
        self.t = np.where(first, 0, self.t + 1)
        return self._obs(first, self.t >= self.length)


def cpu_isa() -> list[str]:
    """The vector instructions that decide the CPU figures (int8 and bf16 kernels): the 2-core
    machine is not the same CPU every session."""
    wanted = ('avx2', 'avx512f', 'avx512_vnni', 'avx_vnni', 'avx512_bf16', 'amx_bf16', 'amx_int8')
    return sorted(f for f in cpu_flags() if f in wanted)


def sync(device):
    if device.type == 'cuda':
        torch.cuda.synchronize()


VARIANTS = {'eager': {'run.compile': False, 'run.cuda_graph': False},
            'graph': {'run.compile': False, 'run.cuda_graph': True},
            'compiled': {'run.compile': True, 'run.cuda_graph': True},
            # CPU acting only: int8 weights and bf16 autocast (Policy.to_low_precision)
            'low_precision': {'run.compile': False, 'run.cuda_graph': False}}


def latency(preset: str, space: dict, act_dim: int, device: torch.device, variant: str,
            steps: int, warmup: int) -> dict:
    overrides = VARIANTS[variant]
    cfg = make_config(preset, overrides)
    policy = Policy(space, act_dim, cfg, device=device, prior=False)   # what an export loads
    policy.net.eval()
    if variant == 'low_precision':
        policy.to_low_precision()
    env = SyntheticExcavationEnv(1, space, act_dim)
    obs = env.reset()
    carry = policy.initial(1)
    t_start = time.perf_counter()
    for _i in range(warmup):
        carry, action, _ = policy.policy(carry, obs, 'eval')
        obs = env.step(action)
    warm_s = time.perf_counter() - t_start
    times = []
    for _i in range(steps):
        obs = env.step(action)
        t0 = time.perf_counter()
        carry, action, _ = policy.policy(carry, obs, 'eval')   # returns numpy: includes the sync
        times.append(time.perf_counter() - t0)
    ms = np.array(times) * 1e3
    result = {'median_ms': round(float(np.median(ms)), 3), 'p90_ms': round(float(np.percentile(ms, 90)), 3),
              'mean_ms': round(float(ms.mean()), 3), 'steps': steps,
              'inference_params': policy.parameter_counts()['inference'],
              'warmup_s': round(warm_s, 1)}
    if variant == 'eager':
        # the arithmetic of one step (torch's FLOP counter sees float ops only, so the float model):
        # what a device must sustain to meet a latency target
        from torch.utils.flop_counter import FlopCounterMode  # noqa: PLC0415
        with FlopCounterMode(display=False) as counter:
            policy.policy(carry, obs, 'eval')
        flops = counter.get_total_flops()
        result['gflop_per_step'] = round(flops / 1e9, 3)
        result['achieved_gflop_per_s'] = round(flops / 1e6 / float(np.median(ms)), 1)
    return result


def throughput(preset: str, device: torch.device, variant: str, seconds: float, envs: int,
               train_ratio: float, quick: bool) -> dict:
    space, act_dim = PAPER_SPACES['paper_proprio']
    overrides = {**VARIANTS[variant], 'run.envs': envs,
                 'run.train_ratio': train_ratio, 'run.log_every': 10 ** 9, 'run.save_every': 0,
                 'replay.capacity': 200_000}
    cfg = make_config(preset, overrides)
    env = SyntheticExcavationEnv(envs, space, act_dim)
    with tempfile.TemporaryDirectory() as logdir:
        trainer = Trainer(env, cfg, logdir, resume=False, device=device)
        B, T = cfg.run.batch_size, cfg.run.batch_length
        t0 = time.perf_counter()
        # Fill the replay with one batch worth of steps, then do the warm-up updates (compile,
        # graph capture) before timing.
        trainer.run((T + 2) * envs)
        warm_updates = 2 if quick else 8
        while trainer.updates < warm_updates:
            trainer.run(trainer.step + envs)
        sync(device)
        warm_s = time.perf_counter() - t0
        # Time the loop: policy + env + replay + updates at the train ratio.
        s0, u0, t1 = trainer.step, trainer.updates, time.perf_counter()
        timing = {'policy': 0.0, 'train': 0.0}
        policy_fn, train_fn = trainer.agent.policy, trainer.agent.train

        def timed(name, fn):
            def wrapper(*a, **k):
                t = time.perf_counter()
                out = fn(*a, **k)
                timing[name] += time.perf_counter() - t
                return out
            return wrapper
        trainer.agent.policy, trainer.agent.train = timed('policy', policy_fn), timed('train', train_fn)
        while time.perf_counter() - t1 < seconds:
            trainer.run(trainer.step + envs)
        sync(device)
        dt = time.perf_counter() - t1
        steps, updates = trainer.step - s0, trainer.updates - u0
    return {'env_steps_per_s': round(steps / dt, 2), 'updates_per_s': round(updates / dt, 2),
            'ms_per_update': round(timing['train'] / max(updates, 1) * 1e3, 2),
            'ms_per_policy_step': round(timing['policy'] / max(steps / envs, 1) * 1e3, 2),
            'other_ms_per_env_step': round((dt - timing['train'] - timing['policy']) / steps * 1e3, 3),
            'env_steps': steps, 'updates': updates, 'seconds': round(dt, 1),
            'warmup_s': round(warm_s, 1), 'train_ratio': train_ratio, 'envs': envs,
            'batch': [B, T]}


def profile_update(preset: str, device: torch.device, variant: str, updates: int = 3) -> dict:
    """What limits an update: kernels launched per update and the GPU time of the busiest kinds,
    from torch.profiler over `updates` updates after warm-up (paper_proprio shapes, 16 x 64 batch)."""
    from torch.profiler import ProfilerActivity, profile
    space, act_dim = PAPER_SPACES['paper_proprio']
    cfg = make_config(preset, {**VARIANTS[variant], 'run.envs': 16, 'run.log_every': 10 ** 9,
                               'run.save_every': 0, 'replay.capacity': 200_000})
    env = SyntheticExcavationEnv(16, space, act_dim)
    with tempfile.TemporaryDirectory() as logdir:
        trainer = Trainer(env, cfg, logdir, resume=False, device=device)
        trainer.run((cfg.run.batch_length + 2) * 16)
        batch = trainer.replay.sample(cfg.run.batch_size)
        for _ in range(6):   # warm-up, compile and graph capture
            trainer.agent.train(batch, trainer.replay)
        sync(device)
        activities = [ProfilerActivity.CPU] + ([ProfilerActivity.CUDA] if device.type == 'cuda' else [])
        t0 = time.perf_counter()
        with profile(activities=activities) as prof:
            for _ in range(updates):
                trainer.agent.train(batch, trainer.replay)
            sync(device)
        wall_ms = (time.perf_counter() - t0) / updates * 1e3
    events = prof.events()
    # A CPU-side range (record_function, the optimizer's step) also appears on the GPU timeline as
    # a span from its first kernel to its last: count kernels, not those spans (2026-12-21's H100
    # profile did, see dreamer_cuda_profile.json's note).
    ranges = annotation_names(events)
    kernels = [e for e in events if e.device_type.name == 'CUDA' and e.name not in ranges
               and not getattr(e, 'is_user_annotation', False)]
    busy_ms = sum(e.device_time for e in kernels) / 1e3 / updates
    by_name: dict[str, list] = {}
    for e in kernels:
        entry = by_name.setdefault(e.name[:90], [0.0, 0])
        entry[0] += e.device_time / 1e3 / updates
        entry[1] += 1 / updates
    top = sorted(by_name.items(), key=lambda kv: -kv[1][0])[:25]
    return {'wall_ms_per_update': round(wall_ms, 2), 'gpu_busy_ms_per_update': round(busy_ms, 2),
            'kernels_per_update': round(len(kernels) / updates),
            'phases_ms': phase_times(events, ranges, updates, device.type == 'cuda', busy_ms),
            'top_kernels': [{'name': n, 'ms': round(t, 3), 'launches': round(c)} for n, (t, c) in top]}


def annotation_names(events) -> set[str]:
    """Names of the CPU-side user ranges: the agent's phases and torch's own (Optimizer.step#...)."""
    return {e.name for e in events if e.device_type.name == 'CPU' and getattr(e, 'is_user_annotation', False)
            } | set(UPDATE_PHASES)


def phase_times(events, ranges: set[str], updates: int, cuda: bool, busy_ms: float) -> dict:
    """Milliseconds per update in each of the agent's UPDATE_PHASES: on CUDA the GPU time of the
    kernels each phase's range launched, on a CPU the range's CPU time. The backward pass runs in
    the autograd engine's own thread on CUDA, outside its range: there it is the GPU time that the
    other phases leave (`derived`). Ranges recorded inside a CUDA graph capture replay without
    them: a graphed variant reports none (profile the eager or a compiled one). `ranges`: the
    annotation_names of `events`."""
    def kernel_us(e):   # the kernels under e, without the GPU-side spans of e or the ranges in it
        return (sum(k.duration for k in e.kernels if k.name not in ranges)
                + sum(kernel_us(c) for c in e.cpu_children))

    times = dict.fromkeys(UPDATE_PHASES, 0.0)
    for e in events:
        if e.name in times and e.device_type.name == 'CPU':
            times[e.name] += (kernel_us(e) if cuda else e.cpu_time_total) / 1e3 / updates
    out = {name.split('/', 1)[1]: round(ms, 3) for name, ms in times.items()}
    if not any(out.values()):
        return {}
    if cuda:
        out['backward'] = round(busy_ms - sum(v for k, v in out.items() if k != 'backward'), 3)
        out['derived'] = ['backward']
    return out


def learn_check(device: torch.device, variant: str, steps: int) -> dict:
    """The CUDA code paths learn, not only run: the debug preset on the point-to-target task of
    tests/test_dreamer_learning.py (random target per episode), return before and after."""
    sys.path.insert(0, str(ROOT / 'tests'))
    from test_dreamer_learning import PointEnv

    from regolith_policy.dreamer import evaluate
    torch.manual_seed(0)
    cfg = make_config('debug', {**VARIANTS[variant], 'loss.horizon': 20})
    with tempfile.TemporaryDirectory() as logdir:
        trainer = Trainer(PointEnv(cfg.run.envs, seed=0), cfg, logdir, resume=False, device=device)
        before = evaluate(trainer.agent, PointEnv(8, seed=123), 16)['mean']
        t0 = time.perf_counter()
        out = trainer.run(steps)
        dt = time.perf_counter() - t0
        after = evaluate(trainer.agent, PointEnv(8, seed=123), 16)['mean']
    return {'before': round(before, 2), 'after': round(after, 2), 'updates': out['updates'],
            'env_steps': steps, 'seconds': round(dt, 1), 'optimum_about': -5.0}


def device_name(device: torch.device) -> str:
    if device.type == 'cuda':
        return torch.cuda.get_device_name(device)
    try:
        for line in Path('/proc/cpuinfo').read_text().splitlines():
            if line.startswith('model name'):
                return line.split(':', 1)[1].strip() + f' ({os.cpu_count()} cores)'
    except OSError:
        pass
    return platform.processor() or 'cpu'


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--device', default='auto', help='cpu, cuda or auto')
    ap.add_argument('--preset', default=None,
                    help='model preset for every part (default: paper_proprio / paper_visual)')
    ap.add_argument('--parts', default=None,
                    help='comma list: latency, throughput, profile (kernels per update), learn (the '
                         'debug agent learns a toy task); default latency,throughput (CPU with the '
                         'paper presets: latency)')
    ap.add_argument('--learn-steps', type=int, default=4000)
    ap.add_argument('--compile', default=None, choices=['on', 'off', 'both'],
                    help="shortcut: on = 'compiled', off = 'eager', both = 'eager,compiled'")
    ap.add_argument('--variants', default='eager,graph,compiled',
                    help='comma list of eager, graph, compiled (CUDA only; CPU runs eager and, for '
                         'latency, low_precision)')
    ap.add_argument('--seconds', type=float, default=None, help='throughput timing window')
    ap.add_argument('--latency-steps', type=int, default=None)
    ap.add_argument('--envs', type=int, default=16)
    ap.add_argument('--train-ratio', type=float, default=256.0)
    ap.add_argument('--threads', type=int, default=0, help='CPU threads (0: torch default)')
    ap.add_argument('--quick', action='store_true', help='few steps: a smoke run')
    ap.add_argument('--out', default=None, help='JSON path (default results/dreamer_<device>.json)')
    args = ap.parse_args(argv)

    device = torch.device('cuda' if args.device == 'auto' and torch.cuda.is_available()
                          else ('cpu' if args.device == 'auto' else args.device))
    if args.threads:
        torch.set_num_threads(args.threads)
    if device.type == 'cuda':
        torch.backends.cuda.matmul.allow_tf32 = True
        torch.backends.cudnn.allow_tf32 = True
    cuda = device.type == 'cuda'
    variants = args.variants.split(',')
    if args.compile:
        variants = {'on': ['compiled'], 'off': ['eager'], 'both': ['eager', 'compiled']}[args.compile]
    if not cuda:
        variants = ['eager', 'low_precision']
    assert all(v in VARIANTS for v in variants), variants
    training_variants = [v for v in variants if v != 'low_precision']   # that one only acts
    parts = (args.parts or ('latency,throughput' if cuda or args.preset else 'latency')).split(',')
    lat_steps = args.latency_steps or (30 if args.quick else (1000 if cuda else 300))
    seconds = args.seconds or (3.0 if args.quick else (30.0 if cuda else 20.0))

    result = {
        'benchmark': 'DreamerV3 deployed-policy latency (batch 1) and training throughput',
        'date': datetime.datetime.now(datetime.timezone.utc).isoformat(timespec='seconds'),
        'device': device_name(device), 'device_type': device.type,
        'torch': torch.__version__, 'python': platform.python_version(),
        'cpu_threads': torch.get_num_threads(), 'cpu_isa': cpu_isa(),
        'load_average_1_5_15min': [round(x, 2) for x in os.getloadavg()],
        'targets': {'latency_ms': 1.0 if cuda else 5.0, 'throughput_env_steps_per_s': 60.0},
        'command': ' '.join(['python', 'benchmarks/bench_dreamer.py', *(argv or sys.argv[1:])]),
    }
    result['parameters'] = {p: parameter_counts(make_config(args.preset or p), *PAPER_SPACES[p])
                            for p in PAPER_SPACES}
    result['replay_memory_2.5M'] = {
        p: memory_report(*PAPER_SPACES[p], make_config(args.preset or p)) for p in PAPER_SPACES}
    print(json.dumps({'device': result['device'], 'torch': result['torch']}))
    for p, counts in result['parameters'].items():
        print(f"{p}: {counts['total'] / 1e6:.1f}M params, {counts['inference'] / 1e6:.1f}M to act; "
              f"replay 2.5M transitions {result['replay_memory_2.5M'][p]['total_gib']} GiB")

    out = Path(args.out) if args.out else RESULTS / f'dreamer_{device.type}.json'
    out.parent.mkdir(parents=True, exist_ok=True)

    def save():  # after every figure, so a run stopped at a time limit keeps what it measured
        out.write_text(json.dumps(result, indent=2) + '\n')

    def attempt(fn, *a):
        try:
            return fn(*a)
        except Exception as e:  # noqa: BLE001 - record and go on with the other variants
            import traceback
            traceback.print_exc()
            return {'error': f'{type(e).__name__}: {e}'[:500]}

    if 'latency' in parts:
        result['latency'] = {}
        for p, (space, act_dim) in PAPER_SPACES.items():
            preset = args.preset or p
            result['latency'][p] = {}
            for v in variants:
                r = attempt(latency, preset, space, act_dim, device, v, lat_steps,
                            10 if args.quick else 50)
                result['latency'][p][v] = r | {'preset': preset}
                save()
                print(f"latency {p} ({preset}) {v}: median {r.get('median_ms')} ms, "
                      f"p90 {r.get('p90_ms')} ms (warm-up {r.get('warmup_s')} s) {r.get('error', '')}",
                      flush=True)

    if 'throughput' in parts:
        result['throughput'] = {}
        preset = args.preset or 'paper_proprio'
        for v in training_variants:
            r = attempt(throughput, preset, device, v, seconds, args.envs, args.train_ratio,
                        args.quick)
            result['throughput'][v] = r | {'preset': preset}
            save()
            print(f"throughput {preset} {v}: {r.get('env_steps_per_s')} env steps/s, "
                  f"{r.get('updates_per_s')} updates/s, {r.get('ms_per_update')} ms/update, "
                  f"{r.get('ms_per_policy_step')} ms/policy step (warm-up {r.get('warmup_s')} s) "
                  f"{r.get('error', '')}", flush=True)

    if 'profile' in parts:
        result['profile'] = {}
        preset = args.preset or 'paper_proprio'
        for v in training_variants:
            r = attempt(profile_update, preset, device, v)
            result['profile'][v] = r | {'preset': preset}
            save()
            print(f"profile {preset} {v}: {r.get('wall_ms_per_update')} ms/update wall, GPU busy "
                  f"{r.get('gpu_busy_ms_per_update')} ms, {r.get('kernels_per_update')} kernels "
                  f"{r.get('error', '')}", flush=True)
            if r.get('phases_ms'):
                print('    phases (ms per update): ' + ', '.join(
                    f'{k} {v}' for k, v in r['phases_ms'].items() if k != 'derived'))
            for k in r.get('top_kernels', [])[:8]:
                print(f"    {k['ms']:8.3f} ms  {k['launches']:5d}x  {k['name']}")

    if 'learn' in parts:
        result['learn'] = {}
        for v in training_variants:
            r = attempt(learn_check, device, v, args.learn_steps)
            result['learn'][v] = r
            save()
            print(f"learn debug/point-to-target {v}: return {r.get('before')} -> {r.get('after')} "
                  f"in {r.get('updates')} updates, {r.get('seconds')} s {r.get('error', '')}",
                  flush=True)

    save()
    print(f'wrote {out}')
    return result


if __name__ == '__main__':
    main()
