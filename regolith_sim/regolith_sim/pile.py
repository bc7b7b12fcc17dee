"""The regolith pile: pyramid spawn above the terrain, settling, and an on-disk cache of the result.

As in the paper: particles start on a lattice filling a square pyramid above the terrain, with
initial velocities U(-0.5, 0.5) m/s in x and y and U(-0.5, 0) in z, and fall and settle under
gravity until the median speed drops below 0.01 m/s (or 300 s of simulated time). The settled state
depends only on what went into it, so it is cached on disk under a hash of all of that and restored
at every reset; episode-level domain randomization (material, gravity) applies after the restore.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
from pathlib import Path

import numpy as np

from regolith_sim.granular import GranularConfig, GranularSolver, Pedestal, TerrainGrid

CACHE_VERSION = 4  # bump when the solver or the spawn changes what a settled pile looks like


@dataclasses.dataclass(frozen=True)
class PileConfig:
    center: tuple = (0.5, 0.0)  # m, world x, y of the pyramid's axis
    aspect: float = 1.0  # pyramid height / half base (1: 45 degree faces)
    lattice_spacing: float = 2.1  # in particle radii
    drop_gap: float = 0.002  # m between the terrain's highest point under the footprint and the base
    initial_speed_xy: float = 0.5  # m/s: U(-a, a)
    initial_speed_z: float = 0.5  # m/s: U(-a, 0)
    settle_median_speed: float = 0.01  # m/s
    settle_min_time: float = 0.5  # s, before the speed criterion may stop settling
    settle_max_time: float = 300.0  # s
    # Pile formation can use shock propagation (granular/contacts.py), which stiffens stacks under the Jacobi
    # solve. The episode solver runs without it, so a second phase lets the pile come to rest under the
    # episode's own solver, until the 99th percentile speed is below rest_speed (or rest_max_time).
    # Off (0, 1/m): with 20-60 a 10k-particle pile at mu 0.3 rests as steep as one at mu 0.9 (about
    # 19 deg; benchmarks/results/solver_settings.json), so friction would no longer set the angle.
    settle_shock_propagation: float = 0.0
    rest_speed: float = 0.0005  # m/s
    rest_min_time: float = 1.0  # s
    rest_max_time: float = 30.0  # s
    # nominal material and gravity of the settling run
    density: float = 1500.0
    friction: float = 0.9
    cohesion: float = 0.1
    gravity: float = 1.625


def spawn_pyramid(config: PileConfig, n: int, radius: float, terrain: TerrainGrid,
                  rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """n particle positions on a lattice filling a square pyramid above the terrain, and velocities."""
    spacing = config.lattice_spacing * radius
    cx, cy = config.center

    def lattice(half_base: float) -> np.ndarray:
        height = config.aspect * half_base
        layers = []
        for k in range(int(height / spacing) + 1):
            z = k * spacing
            half = half_base * (1.0 - z / height) - radius
            if half < 0:
                break
            g = np.arange(-half, half + 1e-12, spacing)
            gx, gy = np.meshgrid(g, g, indexing="ij")
            layers.append(np.column_stack([gx.ravel(), gy.ravel(), np.full(gx.size, z)]))
        return np.concatenate(layers) if layers else np.zeros((0, 3))

    # smallest pyramid holding n lattice points (bisection on the half base)
    lo, hi = spacing, spacing
    while len(lattice(hi)) < n:
        hi *= 1.5
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if len(lattice(mid)) < n else (lo, mid)
    points = lattice(hi)
    points = points[np.lexsort((points[:, 1], points[:, 0], points[:, 2]))][:n]  # bottom-up, top trimmed

    half_base = hi
    xs = np.linspace(cx - half_base, cx + half_base, 9)
    ys = np.linspace(cy - half_base, cy + half_base, 9)
    gx, gy = np.meshgrid(xs, ys)
    base_z = terrain_height(terrain, gx.ravel(), gy.ravel()).max() + radius + config.drop_gap
    positions = points + np.array([cx, cy, base_z])
    positions[:, :2] += rng.uniform(-0.05 * radius, 0.05 * radius, (n, 2))  # break the lattice symmetry
    velocities = np.column_stack([
        rng.uniform(-config.initial_speed_xy, config.initial_speed_xy, n),
        rng.uniform(-config.initial_speed_xy, config.initial_speed_xy, n),
        rng.uniform(-config.initial_speed_z, 0.0, n)])
    return positions, velocities


def terrain_height(terrain: TerrainGrid, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Bilinear height, clamped at the patch border (the same interpolation as the solver's)."""
    ny, nx = terrain.heights.shape
    u = np.clip((np.asarray(x) - terrain.origin[0]) / terrain.cell, 0, nx - 1)
    w = np.clip((np.asarray(y) - terrain.origin[1]) / terrain.cell, 0, ny - 1)
    i0 = np.minimum(np.floor(u).astype(int), nx - 2)
    j0 = np.minimum(np.floor(w).astype(int), ny - 2)
    fx, fy = u - i0, w - j0
    h = terrain.heights.astype(np.float64)
    h0 = h[j0, i0] + (h[j0, i0 + 1] - h[j0, i0]) * fx
    h1 = h[j0 + 1, i0] + (h[j0 + 1, i0 + 1] - h[j0 + 1, i0]) * fx
    return h0 + (h1 - h0) * fy


def settle(solver: GranularSolver, dt: float, percentile: float, speed: float, min_time: float,
           max_time: float, progress=None) -> dict:
    """Step the solver (no tools) until, in every environment, the given percentile of particle
    speeds is below `speed` (checked every 0.1 s, not before min_time), or max_time."""
    t = 0.0
    steps = 0
    check_every = max(1, int(round(0.1 / dt)))
    level = np.full(solver.num_envs, np.inf)
    while t < max_time:
        solver.step(dt)
        t += dt
        steps += 1
        if steps % check_every == 0:
            level = np.percentile(np.linalg.norm(solver.velocities(), axis=2), percentile, axis=1)
            if progress is not None:
                progress(t, float(level.max()))
            if t >= min_time and np.all(level < speed):
                break
    return {"time": t, "speed": level.tolist(), "steps": steps}


def cache_dir() -> Path:
    root = os.environ.get("REGOLITH_CACHE") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache"), "regolith_sim")
    return Path(root) / "piles"


def pile_key(config: PileConfig, granular: GranularConfig, terrain: TerrainGrid, pedestal: Pedestal,
             dt: float, seed: int) -> str:
    """Hash of everything that determines a settled pile."""
    h = hashlib.sha256()
    h.update(json.dumps({"version": CACHE_VERSION, "pile": dataclasses.asdict(config),
                         "granular": dataclasses.asdict(granular), "pedestal": dataclasses.asdict(pedestal),
                         "dt": dt, "seed": seed, "terrain_origin": np.asarray(terrain.origin).tolist(),
                         "terrain_cell": terrain.cell}, sort_keys=True, default=str).encode())
    h.update(np.ascontiguousarray(terrain.heights, dtype=np.float32).tobytes())
    return h.hexdigest()[:32]


def settled_pile(config: PileConfig, granular: GranularConfig, terrain: TerrainGrid, dt: float, seed: int,
                 pedestal: Pedestal = Pedestal(), device: str | None = None, use_cache: bool = True,
                 progress=None) -> tuple[np.ndarray, np.ndarray, dict]:
    """Positions and velocities (N, 3) of a settled pile on this terrain, from the cache if there."""
    key = pile_key(config, granular, terrain, pedestal, dt, seed)
    path = cache_dir() / f"{key}.npz"
    if use_cache and path.is_file():
        try:
            with np.load(path) as data:
                info = json.loads(str(data["info"]))
                return data["positions"], data["velocities"], dict(info, cached=True, path=str(path))
        except (OSError, ValueError, KeyError):
            path.unlink(missing_ok=True)  # unreadable cache entry: settle again
    positions, velocities = spawn_pyramid(config, granular.particles_per_env, granular.radius, terrain,
                                          np.random.default_rng(seed))
    info = {"key": key}
    # phase 1, the paper's criterion (median speed), with shock propagation; phase 2, rest
    phases = (("settle", dataclasses.replace(granular, shock_propagation=config.settle_shock_propagation),
               50.0, config.settle_median_speed, config.settle_min_time, config.settle_max_time),
              ("rest", granular, 99.0, config.rest_speed, config.rest_min_time, config.rest_max_time))
    for name, solver_config, percentile, speed, min_time, max_time in phases:
        solver = GranularSolver(solver_config, 1, [terrain], pedestal=pedestal, device=device)
        solver.set_material(config.density, config.friction, config.cohesion)
        solver.set_gravity(config.gravity)
        solver.set_state(positions, velocities)
        info[name] = settle(solver, dt, percentile, speed, min_time, max_time,
                            None if progress is None else (lambda t, v, n=name: progress(n, t, v)))
        positions, velocities = solver.positions()[0], solver.velocities()[0]
    if use_cache:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(f".tmp{os.getpid()}.npz")
        np.savez(tmp, positions=positions, velocities=velocities, info=json.dumps(info))
        os.replace(tmp, path)  # atomic: a killed run never leaves a half-written cache entry
    return positions, velocities, dict(info, cached=False, path=str(path))
