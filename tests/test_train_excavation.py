"""scripts/train_excavation.py, the in-process excavation training run (no ROS): a tiny DreamerV3 trains
on two short-episode environments, checkpoints, resumes from its checkpoint, exports the policy, and
scores it against the scripted baseline on the paper's metrics; and the comparison on hand values."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SCRIPT = REPO / "scripts/train_excavation.py"
sys.path.insert(0, str(REPO / "scripts"))

TINY = ["--preset", "debug", "--envs", "2", "--particles", "300", "--episode-seconds", "0.6",
        "--sim-device", "cpu", "--set", "run.batch_size=4", "--set", "run.batch_length=8",
        "--set", "run.train_ratio=16", "--eval-episodes", "2"]


def train(out: Path, steps: int, cache: Path) -> dict:
    env = dict(os.environ, MUJOCO_GL="disable", REGOLITH_CACHE=str(cache), PYTHONUNBUFFERED="1")
    result = subprocess.run([sys.executable, str(SCRIPT), *TINY, "--steps", str(steps), "--out", str(out)],
                            env=env, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-3000:]
    return json.loads((out / "summary.json").read_text())


def test_trains_checkpoints_resumes_and_scores_both_agents(tmp_path):
    out = tmp_path / "run"
    first = train(out, 60, tmp_path / "cache")
    assert first["resumed_at_step"] == 0 and first["step"] == 60 and first["updates"] > 0
    for name in ("checkpoint.safetensors", "policy.safetensors", "scalars.csv", "config.json"):
        assert (out / name).is_file(), name
    second = train(out, 100, tmp_path / "cache")
    assert second["resumed_at_step"] == 60 and second["step"] == 100
    assert second["updates"] > first["updates"]
    evaluation = second["evaluation"]
    for agent in ("dreamer", "scripted"):
        episodes = evaluation[agent]
        assert len(episodes) == 2
        for metrics in episodes:
            assert metrics["excavated_volume"] >= 0.0 and metrics["dust"] >= 0.0
            assert metrics["jerk_mean_squared"] > 0.0   # both agents moved the arm
            # the return is the sum of the logged terms: none left out of the log, none counted twice
            assert abs(metrics["return"] - sum(metrics["reward_terms"].values())) < 1e-2 + 1e-4 * abs(metrics["return"])
            assert metrics["return"] != 0.0
    mean = evaluation["mean"]
    assert mean["excavated_volume"]["dreamer"] == sum(e["excavated_volume"] for e in evaluation["dreamer"]) / 2


def test_compare_takes_each_metric_the_right_way():
    from train_excavation import compare
    dreamer = [{"excavated_volume": 0.03, "dust": 0.5, "jerk_mean_squared": 10.0, "return": -5.0}]
    scripted = [{"excavated_volume": 0.02, "dust": 0.6, "jerk_mean_squared": 20.0, "return": 2.0},
                {"excavated_volume": 0.02, "dust": 0.6, "jerk_mean_squared": 20.0, "return": 4.0}]
    out = compare(dreamer, scripted)
    assert out["return"] == {"dreamer": -5.0, "scripted": 3.0}   # reported, not part of the verdict
    assert out["beats_scripted"] and all(out[k]["dreamer_wins"] for k in ("excavated_volume", "dust"))
    worse_jerk = [dict(dreamer[0], jerk_mean_squared=30.0)]
    out = compare(worse_jerk, scripted)
    assert not out["jerk_mean_squared"]["dreamer_wins"] and not out["beats_scripted"]
    assert out["excavated_volume"]["dreamer_wins"]
