"""Timing of the procedural tool and terrain generators on the CPU (one core).

Prints the figures and writes benchmarks/results/procedural_cpu.json. Also sweeps many seeds for
mesh validity (the tests sweep fewer to stay fast).

    python benchmarks/bench_procedural.py [--tools 200] [--terrains 50] [--sdf-tools 3]
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

# One core, as the issue asks: pin this process and its BLAS/TBB threads before numpy loads.
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")
if hasattr(os, "sched_setaffinity"):
    os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})

import numpy as np  # noqa: E402
from machine import cpu_name  # noqa: E402

from regolith_sim.procedural import mesh, scoop, terrain  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results" / "procedural_cpu.json"


def stats(seconds: list[float]) -> dict:
    arr = np.asarray(seconds)
    return {"n": len(arr), "mean_s": float(arr.mean()), "median_s": float(np.median(arr)),
            "p95_s": float(np.percentile(arr, 95)), "max_s": float(arr.max())}


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tools", type=int, default=200, help="seeds to generate (timing + validity)")
    parser.add_argument("--terrains", type=int, default=50)
    parser.add_argument("--sdf-tools", type=int, default=3)
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args(argv)

    scoop.tool_from_seed(10**9)  # warm-up: imports, manifold3d's first call
    sample_s, build_s, total_s, faces, valid = [], [], [], [], 0
    for seed in range(args.tools):
        scoop.layout._layout.cache_clear()  # time the full path, no cached layouts
        t0 = time.perf_counter()
        params = scoop.sample_tool_params(np.random.default_rng(seed))
        t1 = time.perf_counter()
        tool = scoop.generate_tool(params, name=f"seed:{seed}")
        t2 = time.perf_counter()
        sample_s.append(t1 - t0)
        build_s.append(t2 - t1)
        total_s.append(t2 - t0)
        faces.append(len(tool.faces))
        check = mesh.check_mesh(tool.vertices, tool.faces)
        valid += (check.watertight and check.consistently_oriented and check.n_components == 1
                  and check.signed_volume > 0)

    terrain_s = []
    for seed in range(args.terrains):
        t0 = time.perf_counter()
        terrain.terrain_from_seed(seed)
        terrain_s.append(time.perf_counter() - t0)
    sample_terrain = terrain.terrain_from_seed(0)
    t0 = time.perf_counter()
    field = sample_terrain.to_mujoco_hfield()
    hfield_s = time.perf_counter() - t0

    sdf = {}
    for resolution in (0.004, 0.002):
        seconds = []
        for seed in range(args.sdf_tools):
            tool = scoop.tool_from_seed(seed)
            t0 = time.perf_counter()
            grid = tool.sdf(resolution=resolution)
            seconds.append(time.perf_counter() - t0)
        sdf[f"{resolution * 1000:g}mm"] = {**stats(seconds), "grid_shape_last": list(grid.shape)}

    tool = scoop.tool_from_seed(0)
    points = np.random.default_rng(0).uniform(*tool.bounds(), (1000, 3))
    t0 = time.perf_counter()
    tool.signed_distance(points)
    signed_distance_s = time.perf_counter() - t0

    result = {
        "benchmark": "procedural tools and terrains (regolith_sim.procedural), CPU, one core",
        "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "machine": {"cpu": cpu_name(), "cores_used": 1, "cores_available": os.cpu_count(),
                    "platform": platform.platform(), "python": sys.version.split()[0],
                    "numpy": np.__version__, "load_average_1min": os.getloadavg()[0]},
        "tool_sample_params": stats(sample_s),
        "tool_generate_mesh": stats(build_s),
        "tool_from_seed_total": stats(total_s),
        "tool_faces": {"mean": float(np.mean(faces)), "max": int(np.max(faces))},
        "tool_meshes_valid": f"{valid}/{args.tools}",
        "terrain_from_seed": {**stats(terrain_s),
                              "grid_shape": list(sample_terrain.heights.shape)},
        "terrain_to_mujoco_hfield_s": hfield_s,
        "one_tool_plus_one_terrain_mean_s": statistics.mean(total_s) + statistics.mean(terrain_s),
        "tool_sdf_grid": sdf,
        "tool_signed_distance_1000_points_s": signed_distance_s,
        "hfield_size": list(field.size),
    }
    print(json.dumps(result, indent=2))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {args.out}")
    return result


if __name__ == "__main__":
    main()
