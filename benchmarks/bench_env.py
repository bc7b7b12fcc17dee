#!/usr/bin/env python3
"""The whole in-process excavation environment (regolith_policy.env.ExcavationEnv: MuJoCo arms,
Pinocchio OSC controllers, Warp particles, the task's rewards), without a learner: control steps per
second over all environments, the real-time factor (simulated s per wall s), and where a step's
wall time goes.

Each control step (50 Hz) runs 5 physics steps (250 Hz); per physics step the particles' step is
queued on their device (particles launch), each environment's controller computes its torques
meanwhile (controllers), the host then waits for the tool wrenches (particles wait: the device time
the controllers did not hide; on the CPU the particles run inside the launch) and each MuJoCo arm
steps (arms); the task's per-step and per-control-step work (rewards, observations) is the rest. Actions are uniform in
[-1, 1] (seeded): what the arms do does not matter for the cost, only that the tools move.
One named terrain for every environment, so the pile is settled once (and cached).

    python benchmarks/bench_env.py --device cpu --envs 2 --particles 3000 --substeps 4 --iterations 2
    python benchmarks/bench_env.py --device cuda:0 --envs 16 --particles 100000 --substeps 2 --iterations 4

Writes benchmarks/results/env_<cpu|cuda>.json (or --out).
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import datetime
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
for package in ("regolith_contract", "regolith_sim", "regolith_osc_controller", "regolith_policy"):
    sys.path.insert(0, str(ROOT / package))

from machine import cpu_name  # noqa: E402

from regolith_policy.env import EnvConfig, ExcavationEnv  # noqa: E402
from regolith_sim.granular import GranularConfig  # noqa: E402
from regolith_sim.simulation import SimConfig  # noqa: E402

CONTROL_RATE_HZ = 50.0


def timed(totals: dict, name: str, fn):
    """fn, adding its wall time on the host to totals[name] (a CUDA launch returns before the device
    is done: the rest of the particles' time shows in the call that waits for their wrench)."""
    def wrapper(*args, **kwargs):
        t0 = time.perf_counter()
        out = fn(*args, **kwargs)
        totals[name] += time.perf_counter() - t0
        return out
    return wrapper


def run(device: str, envs: int, particles: int, substeps: int, iterations: int, steps: int, warmup: int,
        seed: int = 0) -> dict:
    granular = dataclasses.replace(GranularConfig(), particles_per_env=particles, substeps=substeps,
                                   iterations=iterations)
    config = EnvConfig(sim=SimConfig(num_envs=envs, granular=granular, device=device), seed=seed, terrain="seed:0")
    t0 = time.perf_counter()
    env = ExcavationEnv(config)
    env.reset()
    setup_s = time.perf_counter() - t0
    rng = np.random.default_rng(seed)

    def actions():
        return rng.uniform(-1.0, 1.0, (envs, env.action_dim))

    for _ in range(warmup):  # first steps: kernel loading, CUDA graph capture, the first list builds
        env.step(actions())
    totals = collections.defaultdict(float)
    sim = env.task.sim
    sim.granular.launch_step = timed(totals, "particles launch", sim.granular.launch_step)
    sim.granular.step_wrench = timed(totals, "particles wait", sim.granular.step_wrench)
    for arm in sim.arms:
        arm.step = timed(totals, "arms", arm.step)
    for ctl in env.controllers:
        ctl.compute = timed(totals, "controllers", ctl.compute)
    t0 = time.perf_counter()
    for _ in range(steps):
        env.step(actions())
    wall = time.perf_counter() - t0
    control_steps_per_s = steps / wall
    shares = {name: round(t / wall, 4) for name, t in totals.items()}
    shares["task and the rest"] = round(1.0 - sum(shares.values()), 4)
    return {"device": device, "envs": envs, "particles_per_env": particles, "substeps": substeps,
            "iterations": iterations, "skip_quiet": sim.granular.skip_quiet, "steps": steps, "warmup": warmup,
            "setup_s": round(setup_s, 1), "wall_s": round(wall, 2),
            "env_steps_per_s": round(envs * control_steps_per_s, 2),
            "real_time_factor": round(control_steps_per_s / CONTROL_RATE_HZ, 4),
            "ms_per_physics_step": round(1e3 * wall / (steps * env.task.physics_per_control), 3),
            "wall_shares": shares}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", default="cpu", help="the particles' Warp device")
    ap.add_argument("--envs", type=int, nargs="+", default=[2])
    ap.add_argument("--particles", type=int, default=3000)
    ap.add_argument("--substeps", type=int, default=GranularConfig.substeps)
    ap.add_argument("--iterations", type=int, nargs="+", default=[GranularConfig.iterations])
    ap.add_argument("--steps", type=int, default=50, help="timed control steps")
    ap.add_argument("--warmup", type=int, default=10, help="control steps before timing")
    ap.add_argument("--out", type=Path)
    args = ap.parse_args(argv)
    import warp as wp
    wp.init()
    results = []
    for envs in args.envs:
        for iterations in args.iterations:
            r = run(args.device, envs, args.particles, args.substeps, iterations, args.steps, args.warmup)
            results.append(r)
            print(f"{args.device} {envs} env x {args.particles} particles, {args.substeps} x {iterations}: "
                  f"{r['env_steps_per_s']:.1f} env steps/s, real-time factor {r['real_time_factor']:.3f} "
                  f"({r['ms_per_physics_step']:.2f} ms a physics step; wall shares "
                  + ", ".join(f"{k} {v:.0%}" for k, v in r["wall_shares"].items()) + ")", flush=True)
    cuda = "cuda" in args.device
    out = args.out or ROOT / "benchmarks" / "results" / f"env_{'cuda' if cuda else 'cpu'}.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({
        "benchmark": "env (benchmarks/bench_env.py)",
        "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "device_name": wp.get_device(args.device).name, "host": platform.node(), "cpu": cpu_name(),
        "results": results}, indent=1))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
