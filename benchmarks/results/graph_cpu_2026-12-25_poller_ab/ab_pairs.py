#!/usr/bin/env python3
"""Paired A/B of one graph variant: this checkout against another (set up with scripts/setup.sh),
alternating the order each pair (bench_graph.over_topics: 3000 particles, 2 iterations, 5 s).

    python benchmarks/results/graph_cpu_2026-12-25_poller_ab/ab_pairs.py PAIRS OUT.json core|full BASELINE_DIR
"""
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))  # benchmarks/
import bench_graph as bg  # noqa: E402

pairs, out, full, baseline = int(sys.argv[1]), sys.argv[2], sys.argv[3] == "full", Path(sys.argv[4]).resolve()
bg.over_topics(1.0, 3000, 2, False, 78)  # warm: pile and SDF caches, kernels
res, cpu = {"new": [], "base": []}, {"new": [], "base": []}
for r in range(pairs):
    for v in (["new", "base"] if r % 2 == 0 else ["base", "new"]):
        sps, cores = bg.over_topics(5.0, 3000, 2, full, 78, None if v == "new" else baseline)
        res[v].append(sps)
        cpu[v].append({k: round(1e3 * c / sps, 2) for k, c in cores.items()})
        print(r, v, round(sps, 1), cpu[v][-1], flush=True)
ratios = [a / b for a, b in zip(res["new"], res["base"])]
print("median new", np.median(res["new"]), "base", np.median(res["base"]), "paired ratio median", np.median(ratios))
json.dump({"steps_per_s": res, "cpu_ms_per_step": cpu, "paired_ratios": ratios}, open(out, "w"), indent=1)
