#!/usr/bin/env python3
"""Granular solver throughput: particle-substeps per second and real-time factor.

Two scenes, each with a tool (a 6 x 6 x 2 cm plate) sweeping through the pile at 0.2 m/s, so every
kernel (particle contacts, neighbour rebuilds, tool coupling) does real work:
  collapse: a collapsing pyramid pile (the paper's spawn: every particle moves and collides; the
            worst case for neighbour lists)
  settled:  a settled pile (what an episode starts from, settled once and copied to every
            environment), the plate digging into its flank
  rest:     the settled pile left alone, the plate held still 20 cm above it (an episode's
            pile away from where its tool digs; the best case for sleeping particles)
Reported per configuration:
  steps/s (250 Hz physics steps), particle-substeps/s (= steps/s x substeps x particles x envs; each
  substep runs `iterations` contact iterations), real-time factor (simulated s per wall s).

    python benchmarks/bench_granular.py                      # the CPU set: 1 env x {5k, 20k}
    python benchmarks/bench_granular.py --device cuda:0      # the GPU set: {1, 16} envs x 100k
    python benchmarks/bench_granular.py --envs 4 --particles 20000 --steps 100
    python benchmarks/bench_granular.py --device cuda:0 --scene settled --lists adaptive always

Writes benchmarks/results/granular_<device>.json (or --out).
"""

from __future__ import annotations

import argparse
import datetime
import itertools
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "regolith_sim"))

import warp as wp  # noqa: E402

from regolith_sim.granular import GranularConfig, GranularSolver, TerrainGrid, ToolGeometry  # noqa: E402
from regolith_sim.pile import PileConfig, settled_pile, spawn_pyramid  # noqa: E402

DT = 1.0 / 250.0
SKIP = {"on": True, "off": False, "auto": None}  # --skip-quiet: GranularConfig.skip_quiet


def plate_tool(voxel=0.002) -> ToolGeometry:
    lo, hi = np.array([-0.03, -0.03, -0.01]), np.array([0.03, 0.03, 0.01])
    origin = lo - 0.01
    n = np.ceil((hi + 0.01 - origin) / voxel).astype(int) + 1
    axes = [origin[k] + voxel * np.arange(n[k]) for k in range(3)]
    p = np.stack(np.meshgrid(*axes, indexing="ij"), -1)
    c, h = (lo + hi) / 2, (hi - lo) / 2
    q = np.abs(p - c) - h
    sdf = np.linalg.norm(np.maximum(q, 0), axis=-1) + np.minimum(q.max(-1), 0)
    return ToolGeometry(origin=origin, voxel=voxel, values=sdf.astype(np.float32))


def make_solver(device: str, envs: int, particles: int, substeps: int, iterations: int, graph: bool,
                margin: float = GranularConfig.neighbor_margin, lists: str = "auto", scene: str = "collapse",
                list_steps: int = GranularConfig.neighbor_steps, cell_ratio: float = GranularConfig.grid_cell_ratio,
                spatial_sort: bool = GranularConfig.spatial_sort, skip_quiet: bool = GranularConfig.skip_quiet,
                keep_lists: bool = GranularConfig.keep_resting_lists, grid_dim: int = GranularConfig.hash_grid_dim):
    """The benchmark scene; returns (solver, poses(k) -> the tool poses of step k)."""
    config = GranularConfig(particles_per_env=particles, substeps=substeps, iterations=iterations,
                            cuda_graph=graph, neighbor_rebuild=lists, neighbor_margin=margin,
                            neighbor_steps=list_steps, grid_cell_ratio=cell_ratio, spatial_sort=spatial_sort,
                            skip_quiet=skip_quiet, keep_resting_lists=keep_lists, hash_grid_dim=grid_dim)
    terrain = TerrainGrid(origin=np.array([-0.3, -0.6]), cell=0.005, heights=np.full((241, 281), -0.15, np.float32))
    solver = GranularSolver(config, envs, [terrain] * envs, device=device)
    solver.set_material(1500.0, 0.9, 0.1)
    solver.set_gravity(1.625)
    if scene == "collapse":
        rng = np.random.default_rng(0)
        pos, vel = zip(*[spawn_pyramid(PileConfig(), particles, config.radius, terrain, rng) for _ in range(envs)])
        pos, vel = np.stack(pos), np.stack(vel)
        x0, z = 0.35, float(np.percentile(pos[0][:, 2], 90)) - 0.02
    elif scene in ("settled", "rest"):
        # settled with the solver's default lists for the device, so every configuration digs one pile
        one, v_one, _ = settled_pile(PileConfig(), GranularConfig(particles_per_env=particles), terrain, DT, seed=0,
                                     device=device)
        pos, vel = np.stack([one] * envs), np.stack([v_one] * envs)
        # from outside the pile's foot into its flank, 3 cm above the bed's 40th height percentile
        x0, z = float(one[:, 0].min()) - 0.04, float(np.percentile(one[:, 2], 40)) + 0.03
        if scene == "rest":
            x0, z = float(one[:, 0].mean()), float(one[:, 2].max()) + 0.2
    else:
        raise ValueError(f"unknown scene {scene!r}")
    solver.set_state(pos, vel)
    solver.set_tools([plate_tool()] * envs)

    speed = 0.0 if scene == "rest" else 0.2

    def poses(k):
        p = np.array([x0 + speed * DT * k, 0.0, z])
        return [(p, np.array([0.0, 0.0, 0.0, 1.0]), np.array([speed, 0.0, 0.0]), np.zeros(3), p)] * envs

    return solver, poses


def cell_candidates(positions: np.ndarray, width: float, dim: int | None) -> float:
    """Mean number of particles in the 27 cells around each particle's own on a periodic lattice of
    dim^3 cells of this width (what a list build's query visits for a query radius up to the width),
    or on an unbounded lattice (dim None): the difference is what cells a period apart add."""
    cells = np.floor(positions / width).astype(np.int64)
    cells -= cells.min(0) - 1
    span = int(cells.max()) + 2

    def key(c):
        if dim is not None:
            c = c % dim
        return (c[:, 2] * span + c[:, 1]) * span + c[:, 0]

    occupied, counts = np.unique(key(cells), return_counts=True)
    total = np.zeros(len(cells))
    for offset in itertools.product((-1, 0, 1), repeat=3):
        k = key(cells + np.array(offset))
        at = np.minimum(np.searchsorted(occupied, k), len(occupied) - 1)
        total += np.where(occupied[at] == k, counts[at], 0)
    return float(total.mean())


def run(device: str, envs: int, particles: int, steps: int, substeps: int, iterations: int, graph: bool,
        margin: float, lists: str, scene: str, list_steps: int, cell_ratio: float, spatial_sort: bool,
        skip_quiet: bool = GranularConfig.skip_quiet,
        keep_lists: bool = GranularConfig.keep_resting_lists, grid_dim: int = GranularConfig.hash_grid_dim) -> dict:
    solver, poses = make_solver(device, envs, particles, substeps, iterations, graph, margin, lists, scene,
                                list_steps, cell_ratio, spatial_sort, skip_quiet, keep_lists, grid_dim)
    start = solver.env_positions(0)  # one environment's (all start alike)
    warmup = max(5, steps // 10)
    # the lists' quality: contacts they miss, checked after every warm-up step (the collapse's most
    # violent part) and after 10 steps past the timed ones
    unlisted = 0
    for k in range(warmup):
        solver.step(DT, poses(k))
        unlisted += solver.unlisted_contacts()
    width = 1.0 / solver.grid.inv_width  # the cells of the last build
    candidates = {"grid": cell_candidates(start, width, solver.grid.dim),
                  "unaliased": cell_candidates(start, width, None)}
    wp.synchronize_device(device)
    t0 = time.perf_counter()
    for k in range(warmup, warmup + steps):
        solver.step(DT, poses(k))
    wp.synchronize_device(device)
    wall = time.perf_counter() - t0
    steps_per_s = steps / wall
    quiet_at_end = float(solver.quiet.numpy().mean())  # skipped in the last substep (skip_quiet)
    kept_at_end = float(solver.keep.numpy().mean())  # kept their lists at the last build
    device_steps_per_s = None
    if solver._graphs:
        # the captured steps replayed alone: the device's rate, without the host's work between steps
        t0 = time.perf_counter()
        for _ in range(steps):
            solver.advance(DT)
        wp.synchronize_device(device)
        device_steps_per_s = steps / (time.perf_counter() - t0)
    listed = solver.neighbor_count.numpy().mean() + solver.extra_count.numpy().mean()
    for k in range(warmup + steps, warmup + steps + 10):
        solver.step(DT, poses(k))
        unlisted += solver.unlisted_contacts()
    return {"device": device, "scene": scene, "envs": envs, "particles_per_env": particles, "substeps": substeps,
            "iterations": iterations, "lists": "adaptive" if solver.adaptive_lists else solver.config.neighbor_rebuild,
            "neighbor_margin": margin, "neighbor_steps": solver.config.neighbor_steps, "grid_cell_ratio": cell_ratio,
            "grid_dim": solver.grid.dim, "cell_width": width, "start_extent": (start.max(0) - start.min(0)).tolist(),
            "start_candidates_per_query": candidates,
            "spatial_sort": spatial_sort, "skip_quiet": solver.skip_quiet, "quiet_at_end": quiet_at_end,
            "keep_resting_lists": keep_lists, "sort_every": solver.config.sort_every, "kept_at_end": kept_at_end,
            "cuda_graph": bool(graph and "cuda" in device), "steps": steps,
            "listed_per_particle": float(listed), "lost_neighbors": solver.lost_neighbors(),
            "unlisted_contacts": unlisted, "unlisted_checked_steps": warmup + 10,
            "wall_s": wall, "steps_per_s": steps_per_s, "device_steps_per_s": device_steps_per_s,
            "particle_substeps_per_s": steps_per_s * substeps * particles * envs,
            "real_time_factor": steps_per_s * DT, "neighbor_builds": solver.neighbor_builds}


def profile(device: str, envs: int, particles: int, steps: int, substeps: int, iterations: int,
            margin: float, lists: str, scene: str, list_steps: int, spatial_sort: bool, skip_quiet: bool,
            keep_lists: bool, grid_dim: int = GranularConfig.hash_grid_dim) -> dict:
    """GPU time per kernel over `steps` steps, launched one by one (no graph) and timed by CUDA
    events (Warp's ScopedTimer): which kernels limit a step."""
    solver, poses = make_solver(device, envs, particles, substeps, iterations, graph=False, margin=margin,
                                lists=lists, scene=scene, list_steps=list_steps, spatial_sort=spatial_sort,
                                skip_quiet=skip_quiet, keep_lists=keep_lists, grid_dim=grid_dim)
    for k in range(5):
        solver.step(DT, poses(k))
    wp.synchronize_device(device)
    with wp.ScopedTimer("granular", cuda_filter=wp.TIMING_ALL, synchronize=True, print=False) as timer:
        for k in range(5, 5 + steps):
            solver.step(DT, poses(k))
    totals: dict[str, list] = {}
    for r in timer.timing_results:
        entry = totals.setdefault(r.name, [0.0, 0])
        entry[0] += r.elapsed
        entry[1] += 1
    gpu_ms = sum(t for t, _ in totals.values())
    kernels = [{"name": name, "ms_per_step": t / steps, "launches_per_step": n / steps, "share": t / gpu_ms}
               for name, (t, n) in sorted(totals.items(), key=lambda kv: -kv[1][0])]
    for k in kernels[:12]:
        print(f"  {k['share'] * 100:5.1f}%  {k['ms_per_step']:7.3f} ms/step  "
              f"{k['launches_per_step']:5.1f}x  {k['name']}")
    return {"scene": scene, "envs": envs, "particles_per_env": particles, "substeps": substeps,
            "iterations": iterations, "lists": lists, "neighbor_margin": margin, "neighbor_steps": list_steps,
            "spatial_sort": spatial_sort, "skip_quiet": solver.skip_quiet, "keep_resting_lists": keep_lists,
            "steps": steps,
            "gpu_ms_per_step": gpu_ms / steps,
            "kernels": kernels}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--envs", type=int, nargs="*")
    parser.add_argument("--particles", type=int, nargs="*")
    parser.add_argument("--steps", type=int)
    parser.add_argument("--substeps", type=int, default=GranularConfig.substeps)
    parser.add_argument("--iterations", type=int, nargs="*", default=[GranularConfig.iterations])
    parser.add_argument("--neighbor-margin", type=float, nargs="*", default=[GranularConfig.neighbor_margin],
                        help="neighbour-list skin in radii (the solver's default unless given)")
    parser.add_argument("--lists", nargs="*", default=["auto"], choices=["auto", "always", "adaptive"],
                        help="neighbour lists (GranularConfig.neighbor_rebuild; auto: adaptive on CUDA)")
    parser.add_argument("--neighbor-steps", type=int, nargs="*", default=[GranularConfig.neighbor_steps],
                        help="adaptive lists: physics steps per list build")
    parser.add_argument("--cell-ratio", type=float, nargs="*", default=[GranularConfig.grid_cell_ratio],
                        help="cell grid width / list radius")
    parser.add_argument("--grid-dim", type=int, nargs="*", default=[GranularConfig.hash_grid_dim],
                        help="cells per axis of each environment's cell grid (GranularConfig.hash_grid_dim; "
                        "0: the solver's choice)")
    parser.add_argument("--spatial-sort", nargs="*", default=["on" if GranularConfig.spatial_sort else "off"],
                        choices=["on", "off"], help="store particles in cell order (GranularConfig.spatial_sort)")
    parser.add_argument("--skip-quiet", nargs="*", default=["auto"], choices=["on", "off", "auto"],
                        help="skip quiet particles (GranularConfig.skip_quiet; auto: on the CPU only)")
    parser.add_argument("--keep-lists", nargs="*", default=["on" if GranularConfig.keep_resting_lists else "off"],
                        choices=["on", "off"], help="resting particles keep their adaptive lists "
                        "(GranularConfig.keep_resting_lists)")
    parser.add_argument("--scene", nargs="*", default=["collapse"], choices=["collapse", "settled", "rest"])
    parser.add_argument("--no-graph", action="store_true", help="CUDA: launch kernels one by one")
    parser.add_argument("--exact-math", action="store_true",
                        help="CUDA: compile the solver's kernels without fast math (its default) for an A/B")
    parser.add_argument("--profile", action="store_true", help="CUDA: GPU time per kernel as well")
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()
    wp.init()
    if args.exact_math:
        import regolith_sim.granular as granular_module  # noqa: PLC0415
        wp.set_module_options({"fast_math": False}, module=granular_module)
    cuda = "cuda" in args.device
    envs = args.envs or ([1, 16] if cuda else [1])
    particles = args.particles or ([100_000] if cuda else [5_000, 20_000])
    steps = args.steps or (300 if cuda else 25)
    results = []
    for scene, e, n, it, lists, margin, k, ratio, dim, sort, skip, keep in itertools.product(
            args.scene, envs, particles, args.iterations, args.lists, args.neighbor_margin, args.neighbor_steps,
            args.cell_ratio, args.grid_dim, args.spatial_sort, args.skip_quiet, args.keep_lists):
        adaptive = lists == "adaptive" or (lists == "auto" and cuda)
        if k != args.neighbor_steps[0] and not adaptive:
            continue  # fixed lists rebuild by their own rule: one run is enough
        r = run(args.device, e, n, steps, args.substeps, it, not args.no_graph, margin, lists, scene, k, ratio,
                sort == "on", SKIP[skip], keep == "on", dim)
        results.append(r)
        skin = (f"skin {margin:g} r" if r["lists"] != "adaptive" else f"adaptive skins, {k} steps a build") \
            + (f", cells {ratio:g} x list radius" if ratio != 1.0 else "") + ("" if sort == "on" else ", unsorted") \
            + (f", {r['grid_dim']}^3 cells" if len(args.grid_dim) > 1 or dim else "") \
            + (f", quiet skipped ({r['quiet_at_end']:.0%} at the end)" if r["skip_quiet"] else ", all solved") \
            + (f", resting lists kept ({r['kept_at_end']:.0%} at the last build)" if keep == "on" and adaptive else "")
        print(f"{args.device} {scene:8s} {e:2d} env x {n:6d} particles, {args.substeps} substeps x {it} it, "
              f"{skin}: {r['steps_per_s']:8.1f} steps/s  {r['particle_substeps_per_s']:.3e} particle-substeps/s  "
              f"real-time factor {r['real_time_factor']:.3f}  ({r['listed_per_particle']:.1f} listed per particle, "
              f"{r['lost_neighbors']} lost, {r['unlisted_contacts']} contacts unlisted in "
              f"{r['unlisted_checked_steps']} steps, "
              f"{r['start_candidates_per_query']['grid']:.0f} candidates a query at the start "
              f"({r['start_candidates_per_query']['unaliased']:.0f} unaliased)"
              + (f"; device alone {r['device_steps_per_s']:.1f} steps/s)" if r["device_steps_per_s"] else ")"),
              flush=True)
    profiles = []
    if args.profile and cuda:
        for e, sort, skip, keep in itertools.product(envs, args.spatial_sort, args.skip_quiet, args.keep_lists):
            print(f"{args.device} {e} env x {particles[-1]} particles, spatial sort {sort}, skip quiet {skip}, "
                  f"keep resting lists {keep}, GPU time per kernel:")
            profiles.append(profile(args.device, e, particles[-1], 20, args.substeps, args.iterations[0],
                                    args.neighbor_margin[0], args.lists[0], args.scene[0], args.neighbor_steps[0],
                                    sort == "on", SKIP[skip], keep == "on", args.grid_dim[0]))
    name = wp.get_device(args.device).name
    out = args.out or ROOT / "benchmarks" / "results" / f"granular_{'cuda' if cuda else 'cpu'}.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"benchmark": "granular", "date": datetime.date.today().isoformat(),
                               "device_name": name, "host": platform.node(), "warp": wp.__version__,
                               "physics_rate_hz": 1 / DT, "fast_math": not args.exact_math, "results": results,
                               **({"profiles": profiles} if profiles else {})}, indent=2))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
