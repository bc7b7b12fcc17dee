#!/usr/bin/env python3
"""What limits the particle-particle contact pass: variants of GranularSolver's _particle_contacts
timed on one real state (the benchmark's settled pile dug by the plate, 16 envs x 100k on a GPU).

The pass visits about 10 listed neighbours per particle and reads, for each, its position and, for
the 6 or so in contact, its inverse mass, contact count and start-of-substep position: four arrays,
so four cache sectors per contact. The variants ask which of these costs matter:
  solver:      the solver's own kernel (launched with the solver's arguments)
  packed:      the neighbour's data in two vec4 arrays, (x, inverse mass) and (x_prev, count):
               two sectors per contact instead of four
  split-2/4:   2 or 4 threads per particle, each visiting every 2nd/4th slot, partial sums out
               (more threads in flight for a latency-bound loop; the sums would be added in order
               by the next kernel, which is not timed here)
  packed+split-2
  two-phase:   the solver's kernel in two loops: the reach test first, then the contact work over
               the neighbours in reach
  block-64/128/512: the solver's kernel with other thread-block sizes (default 256)
Every variant is checked against the solver's corrections (within 1% of the largest) before it is timed.
The variants are near-copies of the solver's kernel by design, each changing one thing; none is used
by the solver (results/contact_kernel_cuda.json says why).

    python benchmarks/bench_contact_kernel.py --device cuda:0 --out benchmarks/results/contact_kernel_cuda.json
"""

from __future__ import annotations

import argparse
import datetime
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "regolith_sim"))
sys.path.insert(0, str(ROOT / "benchmarks"))

import warp as wp  # noqa: E402
from bench_granular import DT, make_solver  # noqa: E402

from regolith_sim import granular  # noqa: E402
from regolith_sim.granular import contacts  # noqa: E402

wp.set_module_options({"enable_backward": False, "fast_math": True})


@wp.func
def _pair_correction(xi: wp.vec3, dxi: wp.vec3, wi: float, ci: int, xj: wp.vec3, dxj: wp.vec3, wj: float,
                     cj: int, contact_dist: float, cohesion_gap: float, cohesion_pull: float, mu_s: float,
                     mu_k: float, relaxation: float):
    """i's correction from j and whether they touch (the solver's expressions, shock propagation off)."""
    d = xi - xj
    dist = wp.length(d)
    normal = d / dist
    scale = wp.min(relaxation / float(wp.max(wp.max(ci, cj), 1)), 1.0)
    share = float(0.0)
    if wi > 0.0:
        share = 1.0 / (1.0 + wj / wi)
    if dist < contact_dist:
        penetration = contact_dist - dist
        rel = dxi - dxj
        corr = normal * penetration + contacts._friction_correction(rel, normal, penetration, mu_s, mu_k)
        return corr * (share * scale), 1
    gap = dist - contact_dist
    return -normal * (wp.min(cohesion_pull, gap) * share * scale), 0


@wp.kernel
def _packed(neighbors: wp.array(dtype=wp.int32), neighbor_count: wp.array(dtype=wp.int32),
            extra_count: wp.array(dtype=wp.int32), max_neighbors: int, extra_slots: int,
            pos_w: wp.array(dtype=wp.vec4), prev_c: wp.array(dtype=wp.vec4), friction: wp.array(dtype=float),
            cohesion: wp.array(dtype=float), gravity: wp.array(dtype=wp.vec3), h2: float, n_per_env: int,
            radius: float, cohesion_gap: float, kinetic_ratio: float, relaxation: float, groups: int,
            delta: wp.array(dtype=wp.vec3), counts: wp.array(dtype=wp.int32)):
    t = wp.tid()
    n = neighbor_count.shape[0]
    i = t % n
    g = t // n
    e = i // n_per_env
    a = pos_w[i]
    b = prev_c[i]
    xi = wp.vec3(a[0], a[1], a[2])
    wi = a[3]
    ci = int(b[3])
    dxi = xi - wp.vec3(b[0], b[1], b[2])
    mu_s = friction[e]
    cohesion_pull = cohesion[e] * wp.length(gravity[e]) * h2
    contact_dist = 2.0 * radius
    correction = wp.vec3()
    touching = int(0)
    own = neighbor_count[i]
    for k in range(g, own + wp.min(extra_count[i], extra_slots), groups):
        slot = k
        if k >= own:
            slot = max_neighbors + k - own
        j = neighbors[slot * n + i]
        aj = pos_w[j]
        xj = wp.vec3(aj[0], aj[1], aj[2])
        dist = wp.length(xi - xj)
        if dist >= contact_dist + cohesion_gap or dist < 1.0e-9:
            continue
        wj = aj[3]
        if wi + wj == 0.0:
            continue
        bj = prev_c[j]
        c, touch = _pair_correction(xi, dxi, wi, ci, xj, xj - wp.vec3(bj[0], bj[1], bj[2]), wj, int(bj[3]),
                                    contact_dist, cohesion_gap, cohesion_pull, mu_s, kinetic_ratio * mu_s,
                                    relaxation)
        if touch == 0 and cohesion_pull <= 0.0:
            c = wp.vec3()
        correction += c
        touching += touch
    delta[g * n + i] = correction
    counts[g * n + i] = touching


@wp.kernel
def _split(neighbors: wp.array(dtype=wp.int32), neighbor_count: wp.array(dtype=wp.int32),
           extra_count: wp.array(dtype=wp.int32), max_neighbors: int, extra_slots: int,
           x: wp.array(dtype=wp.vec3), x_prev: wp.array(dtype=wp.vec3), inv_mass: wp.array(dtype=float),
           counts_prev: wp.array(dtype=wp.int32), friction: wp.array(dtype=float),
           cohesion: wp.array(dtype=float), gravity: wp.array(dtype=wp.vec3), h2: float, n_per_env: int,
           radius: float, cohesion_gap: float, kinetic_ratio: float, relaxation: float, groups: int,
           delta: wp.array(dtype=wp.vec3), counts: wp.array(dtype=wp.int32)):
    t = wp.tid()
    n = neighbor_count.shape[0]
    i = t % n
    g = t // n
    e = i // n_per_env
    xi = x[i]
    wi = inv_mass[i]
    ci = counts_prev[i]
    dxi = xi - x_prev[i]
    mu_s = friction[e]
    cohesion_pull = cohesion[e] * wp.length(gravity[e]) * h2
    contact_dist = 2.0 * radius
    correction = wp.vec3()
    touching = int(0)
    own = neighbor_count[i]
    for k in range(g, own + wp.min(extra_count[i], extra_slots), groups):
        slot = k
        if k >= own:
            slot = max_neighbors + k - own
        j = neighbors[slot * n + i]
        xj = x[j]
        dist = wp.length(xi - xj)
        if dist >= contact_dist + cohesion_gap or dist < 1.0e-9:
            continue
        wj = inv_mass[j]
        if wi + wj == 0.0:
            continue
        c, touch = _pair_correction(xi, dxi, wi, ci, xj, xj - x_prev[j], wj, counts_prev[j], contact_dist,
                                    cohesion_gap, cohesion_pull, mu_s, kinetic_ratio * mu_s, relaxation)
        if touch == 0 and cohesion_pull <= 0.0:
            c = wp.vec3()
        correction += c
        touching += touch
    delta[g * n + i] = correction
    counts[g * n + i] = touching


_vec16i = wp.types.vector(length=16, dtype=wp.int32)


@wp.kernel
def _two_phase(neighbors: wp.array(dtype=wp.int32), neighbor_count: wp.array(dtype=wp.int32),
               extra_count: wp.array(dtype=wp.int32), max_neighbors: int, extra_slots: int,
               x: wp.array(dtype=wp.vec3), x_prev: wp.array(dtype=wp.vec3), inv_mass: wp.array(dtype=float),
               counts_prev: wp.array(dtype=wp.int32), friction: wp.array(dtype=float),
               cohesion: wp.array(dtype=float), gravity: wp.array(dtype=wp.vec3), h2: float, n_per_env: int,
               radius: float, cohesion_gap: float, kinetic_ratio: float, relaxation: float,
               delta: wp.array(dtype=wp.vec3), counts: wp.array(dtype=wp.int32)):
    """The solver's pass in two loops: first the reach test over the list, collecting the neighbours in reach
    (16 at most: the check against the solver fails if more were), then the contact work over those
    only, so a warp runs the contact branch as often as its most crowded thread has contacts instead
    of at every list position where any of its threads has one."""
    i = wp.tid()
    n = neighbor_count.shape[0]
    e = i // n_per_env
    xi = x[i]
    wi = inv_mass[i]
    ci = counts_prev[i]
    mu_s = friction[e]
    mu_k = kinetic_ratio * mu_s
    cohesion_pull = cohesion[e] * wp.length(gravity[e]) * h2
    dxi = xi - x_prev[i]
    contact_dist = 2.0 * radius
    reach = contact_dist + cohesion_gap
    reach2 = reach * reach
    in_reach = _vec16i()
    m = int(0)
    own = neighbor_count[i]
    for k in range(own + wp.min(extra_count[i], extra_slots)):
        slot = k
        if k >= own:
            slot = max_neighbors + k - own
        j = neighbors[slot * n + i]
        d = xi - x[j]
        d2 = wp.dot(d, d)
        if d2 < reach2 and d2 >= 1.0e-18 and m < 16:
            in_reach[m] = j
            m += 1
    correction = wp.vec3()
    n_contacts = int(0)
    for q in range(m):
        j = in_reach[q]
        wj = inv_mass[j]
        if wi + wj == 0.0:
            continue
        xj = x[j]
        d = xi - xj
        d2 = wp.dot(d, d)
        inv_dist = 1.0 / wp.sqrt(d2)
        dist = d2 * inv_dist
        normal = d * inv_dist
        weight = wp.min(relaxation / float(wp.max(wp.max(ci, counts_prev[j]), 1)), 1.0) * wi / (wi + wj)
        if dist < contact_dist:
            n_contacts += 1
            penetration = contact_dist - dist
            rel = dxi - (xj - x_prev[j])
            corr = normal * penetration + contacts._friction_correction(rel, normal, penetration, mu_s, mu_k)
            correction += corr * weight
        elif cohesion_pull > 0.0:
            correction -= normal * (wp.min(cohesion_pull, dist - contact_dist) * weight)
    delta[i] = correction
    counts[i] = n_contacts


@wp.kernel
def _pack(x: wp.array(dtype=wp.vec3), x_prev: wp.array(dtype=wp.vec3), inv_mass: wp.array(dtype=float),
          counts: wp.array(dtype=wp.int32), pos_w: wp.array(dtype=wp.vec4), prev_c: wp.array(dtype=wp.vec4)):
    i = wp.tid()
    p, q = x[i], x_prev[i]
    pos_w[i] = wp.vec4(p[0], p[1], p[2], inv_mass[i])
    prev_c[i] = wp.vec4(q[0], q[1], q[2], float(counts[i]))


def timed(launch, device, repeats: int) -> float:
    launch()
    wp.synchronize_device(device)
    t0 = time.perf_counter()
    for _ in range(repeats):
        launch()
    wp.synchronize_device(device)
    return (time.perf_counter() - t0) / repeats * 1e3


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--envs", type=int, default=16)
    parser.add_argument("--particles", type=int, default=100_000)
    parser.add_argument("--repeats", type=int, default=200)
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()
    wp.init()
    cfg = granular.GranularConfig()
    solver, poses = make_solver(args.device, args.envs, args.particles, cfg.substeps, cfg.iterations, True,
                                lists="adaptive", scene="settled")
    for k in range(20):
        solver.step(DT, poses(k))
    dev = solver.device
    n = solver.num_envs * solver.n_per_env
    h = DT / cfg.substeps
    solver.quiet.zero_()  # every particle's contacts, as the variants (which know no quiet particles) do
    args_solver = solver._contact_args(h, solver.counts_prev, solver.counts)
    reference = wp.zeros(n, dtype=wp.vec3, device=dev)
    args_solver[-2] = reference  # the solver's own delta is left alone
    lists = [solver.neighbors, solver.neighbor_count, solver.extra_count, cfg.max_neighbors, solver.extra_slots]
    physics = [solver.friction, solver.cohesion, solver.gravity, h * h / cfg.iterations, solver.n_per_env, cfg.radius,
               cfg.cohesion_range * cfg.radius, cfg.kinetic_friction_ratio, cfg.relaxation]
    pos_w = wp.zeros(n, dtype=wp.vec4, device=dev)
    prev_c = wp.zeros(n, dtype=wp.vec4, device=dev)
    wp.launch(_pack, n, [solver.x, solver.x_prev, solver.inv_mass, solver.counts_prev, pos_w, prev_c], device=dev)
    wp.launch(contacts._particle_contacts, n, args_solver, device=dev)
    expected = reference.numpy()
    scale = float(np.abs(expected).max())

    variants = {"solver": lambda bd=256: wp.launch(contacts._particle_contacts, n, args_solver, device=dev,
                                                   block_dim=bd)}
    outputs = {}
    two_phase_delta = wp.zeros(n, dtype=wp.vec3, device=dev)
    outputs["two-phase"] = two_phase_delta
    variants["two-phase"] = lambda: wp.launch(
        _two_phase, n, [*lists, solver.x, solver.x_prev, solver.inv_mass, solver.counts_prev, *physics,
                        two_phase_delta, wp.zeros(n, dtype=wp.int32, device=dev)], device=dev)
    for groups in (2, 4):
        delta = wp.zeros(groups * n, dtype=wp.vec3, device=dev)
        counts = wp.zeros(groups * n, dtype=wp.int32, device=dev)
        outputs[f"split-{groups}"] = delta
        variants[f"split-{groups}"] = (lambda g=groups, d=delta, c=counts: wp.launch(
            _split, g * n, [*lists, solver.x, solver.x_prev, solver.inv_mass, solver.counts_prev, *physics, g, d, c],
            device=dev))
    for groups, name in ((1, "packed"), (2, "packed+split-2")):
        delta = wp.zeros(groups * n, dtype=wp.vec3, device=dev)
        counts = wp.zeros(groups * n, dtype=wp.int32, device=dev)
        outputs[name] = delta
        variants[name] = (lambda g=groups, d=delta, c=counts: wp.launch(
            _packed, g * n, [*lists, pos_w, prev_c, *physics, g, d, c], device=dev))
    results = []
    for name, launch in variants.items():
        launch()
        if name in outputs:
            got = outputs[name].numpy().reshape(-1, n, 3).sum(axis=0)
            error = float(np.abs(got - expected).max() / scale)
            # other arithmetic (the packed and split variants keep the solver's earlier expressions;
            # fast math's approximate roots differ) differs by up to 1e-3 of the largest correction on
            # a GPU; a wrong variant would differ by its whole size
            if error > 1e-2:
                raise SystemExit(f"{name}: corrections differ from the solver's by {error:.2e} (relative)")
        ms = timed(launch, dev, args.repeats)
        results.append({"variant": name, "ms_per_pass": ms})
        print(f"{name:16s} {ms * 1e3:8.1f} us per pass", flush=True)
    for bd in (64, 128, 512):
        ms = timed(lambda b=bd: variants["solver"](b), dev, args.repeats)
        results.append({"variant": f"block-{bd}", "ms_per_pass": ms})
        print(f"{'block-' + str(bd):16s} {ms * 1e3:8.1f} us per pass", flush=True)
    listed = float(solver.neighbor_count.numpy().mean() + solver.extra_count.numpy().mean())
    touching = float(solver.counts_prev.numpy().mean())
    print(f"{listed:.1f} listed and {touching:.1f} touching per particle")
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps({"benchmark": "contact_kernel", "date": datetime.date.today().isoformat(),
                                        "device_name": dev.name, "envs": args.envs, "particles_per_env": args.particles,
                                        "listed_per_particle": listed, "touching_per_particle": touching,
                                        "results": results}, indent=2))


if __name__ == "__main__":
    main()
