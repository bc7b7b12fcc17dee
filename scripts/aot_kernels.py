#!/usr/bin/env python3
"""Compiles the project's Warp modules ahead of time for a CUDA architecture, into Warp's kernel
cache (WARP_CACHE_PATH, else Warp's default), without a GPU: Warp's NVRTC runs on any host.

    WARP_CACHE_PATH=.stage/kernels python scripts/aot_kernels.py --arch 90    # H100 / H200

A GPU process pointed at that cache (same WARP_CACHE_PATH, same warp version) finds the modules
compiled and skips NVRTC. scripts/stage_device.sh uses it.
"""

from __future__ import annotations

import argparse
import importlib
import shutil
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "regolith_sim"))

import warp as wp  # noqa: E402

MODULES = ("regolith_sim.granular", "regolith_sim.render.raycast")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--arch", type=int, nargs="+", default=[90], help="CUDA architectures (90: Hopper)")
    args = parser.parse_args()
    wp.config.quiet = True
    wp.init()
    start = time.perf_counter()
    for name in MODULES:
        importlib.import_module(name)
        for arch in args.arch:
            # which of the two a GPU process loads depends on its driver: stage both
            for use_ptx in (False, True):
                for path in wp.compile_aot_module(name, arch=arch, use_ptx=use_ptx):
                    print(f"{name}: {Path(path).name}")
    cache = Path(wp.config.kernel_cache_dir)
    for module_dir in cache.glob("wp_*"):
        if not any(module_dir.glob("*.cubin")) and not any(module_dir.glob("*.ptx")):
            shutil.rmtree(module_dir)  # only CPU objects: no use on the GPU machine
    print(f"compiled in {time.perf_counter() - start:.1f} s into {cache}")


if __name__ == "__main__":
    main()
