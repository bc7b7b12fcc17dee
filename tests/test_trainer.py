"""The trainer node through the graph (config/train.yaml): DreamerV3 collects from the lockstep
simulator and controller, trains, checkpoints and resumes; the policy node then acts with what it
exported. A tiny model and 0.4 s episodes, so it fits CI on 2 cores."""

from __future__ import annotations

import csv
import re
import subprocess
from pathlib import Path

import conftest
import pytest

REPO = Path(__file__).resolve().parents[1]
CONFIG = REPO / "ros2_ws/src/regolith_bringup/config"
SIM = ["simulator.particles=300", "simulator.iterations=2", "simulator.episode_duration=0.4",
       "simulator.pointcloud_rate=5.0", "simulator.episode_start_delay=0.3", "simulator.tool=specialist",
       "simulator.seed=0"]
TINY = "{run: {batch_size: 4, batch_length: 8, train_ratio: 16}}"


def graph(config: str, sets: list[str], env: dict, timeout: float = 300) -> subprocess.CompletedProcess:
    cmd = ["ros2", "run", "regolith_bringup", "graph", str(CONFIG / config)]
    for s in sets:
        cmd += ["--set", s]
    return subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def env(tmp_path_factory) -> dict:
    import os
    return dict(os.environ, ROS_DOMAIN_ID=str(next(conftest._domain_ids)), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
                PYTHONUNBUFFERED="1", REGOLITH_CACHE=str(tmp_path_factory.mktemp("cache")))


def test_trainer_learns_from_the_graph_checkpoints_resumes_and_the_policy_node_acts(env, tmp_path):
    logdir = tmp_path / "run"
    sets = [*SIM, f"trainer.logdir={logdir}", "trainer.preset=debug", f"trainer.config={TINY}",
            "trainer.steps=60", "trainer.checkpoint_every=40", f"recorder.output={tmp_path / 'bag_train'}"]
    first = graph("train.yaml", sets, env)
    out = first.stdout + first.stderr
    assert first.returncode == 0, out[-4000:]
    assert "trainer finished (exit code 0)" in out, out[-4000:]
    stopped = re.search(r"stopped at step (\d+) \((\d+) updates, (\d+) episodes\)", out)
    assert stopped, out[-4000:]
    step, updates, episodes = (int(g) for g in stopped.groups())
    assert step == 60 and updates > 0
    assert episodes >= 2  # 20 control steps per episode, the first and the next through the graph
    for name in ("checkpoint.safetensors", "policy.safetensors", "config.json", "scalars.csv", "curve.png"):
        assert (logdir / name).is_file(), name
    with open(logdir / "scalars.csv", newline="") as f:
        keys = {row["key"] for row in csv.DictReader(f)}
    assert "episode/score" in keys and any(k.startswith("train/") for k in keys), keys
    assert "0 commands missed in lockstep" in out  # lockstep held while the agent trained

    # Resume: the counters and the weights come back from the checkpoint, it goes on to 80 steps.
    second = graph("train.yaml", [s for s in sets if not s.startswith(("trainer.steps", "recorder.output"))]
                   + ["trainer.steps=80", f"recorder.output={tmp_path / 'bag_resume'}"], env)
    out2 = second.stdout + second.stderr
    assert second.returncode == 0, out2[-4000:]
    assert "from step 60 to 80" in out2, out2[-4000:]
    assert "stopped at step 80" in out2

    # The policy node acts with the exported policy in the default graph.
    demo = graph("graph.yaml", [*SIM, "depth_camera.enabled=false", "policy.agent=dreamer",
                                f"policy.checkpoint={logdir / 'policy.safetensors'}",
                                f"recorder.output={tmp_path / 'bag_demo'}"], env)
    out3 = demo.stdout + demo.stderr
    assert demo.returncode == 0, out3[-4000:]
    assert "episode 1 done" in out3 and "0 missed and 0 rejected" in out3, out3[-4000:]
    acted = re.search(r"\[policy\].* (\d+) actions \((\d+) skipped", out3)
    assert acted and int(acted.group(1)) >= 20 and int(acted.group(2)) == 0, out3[-4000:]


def test_trainer_refuses_a_missing_logdir_and_an_incompatible_checkpoint(env, tmp_path):
    no_logdir = graph("train.yaml", [*SIM, "trainer.preset=debug", "trainer.steps=10", "recorder.enabled=false"], env,
                      timeout=120)
    # refused by the launcher's check, before any node starts
    assert no_logdir.returncode == 2 and "'logdir' = '' is not allowed: required" in no_logdir.stderr
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "checkpoint.safetensors").write_bytes(b"not a checkpoint")
    corrupt = graph("train.yaml", [*SIM, "trainer.preset=debug", "trainer.steps=10", f"trainer.logdir={bad}",
                                   "recorder.enabled=false"], env, timeout=120)
    out = corrupt.stdout + corrupt.stderr
    assert "cannot resume from" in out, out[-3000:]
    assert (bad / "checkpoint.safetensors").read_bytes() == b"not a checkpoint"  # nothing overwritten


def test_visual_trainer_learns_from_the_graph_cameras(env, tmp_path):
    """train_visual.yaml: the trainer's observations include both cameras' images (the export asks
    for them), rendered by the depth camera node at every tick of the lockstep graph."""
    logdir = tmp_path / "visual"
    sets = [*(s for s in SIM if not s.startswith("simulator.pointcloud_rate")), f"trainer.logdir={logdir}",
            "trainer.preset=debug", f"trainer.config={TINY}", "trainer.steps=30", "recorder.enabled=false"]
    result = graph("train_visual.yaml", sets, env)
    out = result.stdout + result.stderr
    assert result.returncode == 0 and "stopped at step 30" in out, out[-4000:]
    assert "0 commands missed in lockstep" in out and "no cloud stamped" not in out
    from regolith_policy.dreamer import load_policy
    policy = load_policy(logdir / "policy.safetensors", device="cpu")
    assert set(policy.obs_space) == {"proprio", "depth0", "depth1"}
    assert tuple(policy.obs_space["depth0"].shape) == (128, 128, 1)
