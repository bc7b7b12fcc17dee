"""Angle of repose against the granular solver's settings (not a test): which substeps x iterations
(x over-relaxation) still hold a pile's flanks, the physics side of the speed trade-off that
bench_granular.py measures.

For each setting and seed a pile is formed and settled (pile.settled_pile, the test's 1000-particle
pile on a flat floor) at mu = 0.3 and 0.9, and the flank angle measured as in
tests/test_granular.py::test_angle_of_repose_grows_with_friction (which asks for 22-50 degrees at
mu = 0.9 and 5 more than at mu = 0.3).

    python benchmarks/bench_solver_settings.py --device cuda:0 --settings 4x4 3x2 2x4 3x2r1.5
    python benchmarks/bench_solver_settings.py --device cpu --settings 4x4 --seeds 0   # minutes
A setting is SxI or SxIrW (W: GranularConfig.relaxation). Writes benchmarks/results/solver_settings_<device>.json.
"""

from __future__ import annotations

import argparse
import datetime
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "regolith_sim"))
sys.path.insert(0, str(ROOT / "tests"))


def parse_setting(text: str) -> dict:
    relax = 1.0
    if "r" in text:
        text, r = text.split("r")
        relax = float(r)
    s, i = (int(v) for v in text.split("x"))
    return {"substeps": s, "iterations": i, "relaxation": relax}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--settings", nargs="+", default=["4x4", "4x2", "3x2"])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--particles", type=int, default=1000)
    ap.add_argument("--settle-shock", type=float, nargs="+", default=[0.0],
                    help="PileConfig.settle_shock_propagation (1/m) of the forming phase; the rest phase runs without")
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)

    import numpy as np
    import warp as wp
    from test_granular import DT, flank_angle, flat_terrain

    from regolith_sim.granular import GranularConfig
    from regolith_sim.pile import PileConfig, settled_pile

    wp.config.quiet = True
    wp.set_device(args.device)
    rows = []
    labels = []
    for text, shock in [(t, k) for t in args.settings for k in args.settle_shock]:
        setting = parse_setting(text)
        label = text if shock == 0 else f"{text} shock {shock:g}"
        labels.append(label)
        for seed in args.seeds:
            row = {"setting": label, **setting, "settle_shock_propagation": shock, "seed": seed}
            t0 = time.perf_counter()
            for mu in (0.3, 0.9):
                granular = GranularConfig(particles_per_env=args.particles, **setting)
                pile = PileConfig(friction=mu, aspect=2.0, settle_shock_propagation=shock)
                positions, _, _ = settled_pile(pile, granular, flat_terrain(), DT, seed=seed, use_cache=False)
                row[f"angle_mu{mu}"] = round(float(flank_angle(positions)), 2)
            row["seconds"] = round(time.perf_counter() - t0, 1)
            row["passes_test"] = bool(22.0 < row["angle_mu0.9"] < 50.0 and row["angle_mu0.9"] > row["angle_mu0.3"] + 5)
            rows.append(row)
            print(f"{label:8s} seed {seed}: {row['angle_mu0.3']:5.1f} deg at mu 0.3, {row['angle_mu0.9']:5.1f} at 0.9"
                  f"  ({'passes' if row['passes_test'] else 'FAILS'} the test's bounds, {row['seconds']} s)",
                  flush=True)
    summary = {}
    for text in labels:
        a = np.array([r["angle_mu0.9"] for r in rows if r["setting"] == text])
        summary[text] = {"angle_mu0.9_mean": round(float(a.mean()), 2), "angle_mu0.9_min": round(float(a.min()), 2),
                         "passes": sum(r["passes_test"] for r in rows if r["setting"] == text), "of": len(a)}
    out = (Path(args.out) if args.out
           else ROOT / "benchmarks" / "results" / f"solver_settings_{args.device.split(':')[0]}.json")
    out.parent.mkdir(parents=True, exist_ok=True)
    result = {"benchmark": "angle of repose against solver settings", "date": datetime.datetime.now(
        datetime.timezone.utc).isoformat(timespec="seconds"), "device": wp.get_device(args.device).name,
        "command": "python " + " ".join([Path(sys.argv[0]).as_posix(), *(argv or sys.argv[1:])]),
        "particles": args.particles, "rows": rows, "summary": summary}
    out.write_text(json.dumps(result, indent=1) + "\n")
    print(json.dumps(summary, indent=1))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
