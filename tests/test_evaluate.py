"""The evaluation protocol (regolith_policy.evaluation, scripts/evaluate.py): agents and tools from the
command line, the same episodes for every agent, Table 1's normalization on hand values, the files,
bad input (exit code 2), and an interrupted run that --resume finishes."""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import private_regolith_cache

from regolith_policy import evaluation as ev
from regolith_policy.evaluation import AgentSpec, EvaluationError, Settings
from regolith_sim.procedural import HELDOUT_PROCEDURAL_SEEDS, MANUAL_DESIGNS, is_training_seed

REPO = Path(__file__).resolve().parents[1]
SCRIPT = REPO / "scripts/evaluate.py"
sys.path.insert(0, str(REPO / "scripts"))
# a few particles on one terrain, short episodes: the protocol, not the physics
TINY = Settings(particles=200, episode_seconds=0.3, iterations=2, terrain="seed:0", device="cpu", envs=2)
TINY_ARGS = ["--particles", "200", "--episode-seconds", "0.3", "--iterations", "2", "--terrain", "seed:0",
             "--device", "cpu", "--envs", "2", "--no-progress"]


@pytest.fixture(scope="module", autouse=True)
def private_cache(tmp_path_factory):
    yield from private_regolith_cache(tmp_path_factory)


@pytest.fixture(scope="module")
def osc_part_checkpoint(tmp_path_factory) -> Path:
    """An untrained DreamerV3 (debug preset) acting in osc-part's 12 dimensions, exported."""
    from regolith_policy.dreamer import Agent, Space, make_config
    agent = Agent({"proprio": Space((23,), "float32")}, 12, make_config("debug"), device="cpu")
    return agent.export_policy(tmp_path_factory.mktemp("ckpt") / "policy.safetensors")


def cli(*args, cwd=None) -> subprocess.CompletedProcess:
    env = dict(os.environ, MUJOCO_GL="disable", PYTHONUNBUFFERED="1")
    return subprocess.run([sys.executable, str(SCRIPT), *args], env=env, capture_output=True, text=True,
                          timeout=600, cwd=cwd)


def test_agents_and_modes_from_their_names(osc_part_checkpoint):
    assert ev.parse_agent("scripted") == AgentSpec("scripted", "adaptive")
    assert ev.parse_agent("random:ik") == AgentSpec("random", "ik")
    assert ev.parse_agent("base=scripted:osc-part").label == "base"
    spec = ev.parse_agent(f"{osc_part_checkpoint}")
    assert spec.kind == "dreamer" and spec.mode == ""  # the checkpoint's own, read when it loads
    (loaded,), policies = ev.load_agents([spec], "cpu")
    assert loaded.mode == "osc-part" and loaded.label in policies and loaded.paper_row == "osc-part"
    assert ev.parse_agent(f"specialist={osc_part_checkpoint}").paper_row == "specialist"
    assert AgentSpec("scripted", "ik").paper_row is None  # the paper has no scripted or random row
    for bad, match in (("dreamer", "unknown agent"), ("scripted:fast", "unknown mode"),
                       ("random:visual", "depth"), ("runs/none/policy.safetensors", "unknown agent")):
        with pytest.raises(EvaluationError, match=match):
            ev.parse_agent(bad)
    with pytest.raises(EvaluationError, match="incompatible checkpoint"):
        ev.load_agents([ev.parse_agent(f"{osc_part_checkpoint}:adaptive")], "cpu")
    with pytest.raises(EvaluationError, match="one label"):
        ev.load_agents([ev.parse_agent("scripted"), ev.parse_agent("scripted:adaptive")], "cpu")


def test_the_held_out_set_and_the_episodes_every_agent_meets():
    tools = ev.resolve_tools(["heldout"])
    assert tools == [*HELDOUT_PROCEDURAL_SEEDS, *MANUAL_DESIGNS] and len(tools) == 8
    assert not any(is_training_seed(s) for s in HELDOUT_PROCEDURAL_SEEDS.values())  # never seen in training
    assert ev.resolve_tools(["heldout", "specialist", "pcg_a"]) == tools + ["specialist"]
    assert ev.resolve_tools(["seed:12"]) == ["seed:12"]
    with pytest.raises(EvaluationError, match="unknown tool 'spoon'"):
        ev.resolve_tools(["spoon"])
    jobs = ev.make_jobs(["pcg_a", "flat_shovel"], 3, seed=5)
    assert [(j.tool, j.episode) for j in jobs][:4] == [("pcg_a", 0), ("pcg_a", 1), ("pcg_a", 2), ("flat_shovel", 0)]
    # an episode's seed depends on (base seed, tool, episode) only: not on the agent, the tool list or N
    assert ev.make_jobs(["flat_shovel"], 5, seed=5)[:3] == jobs[3:]
    assert len({j.seed for j in jobs}) == 6 and ev.make_jobs(["pcg_a"], 1, seed=6)[0].seed != jobs[0].seed


def row(agent, tool, episode, volume, dust, jerk, **extra):
    base = {k: 0.0 for k in ev.ROW_FIELDS}
    return dict(base, agent=agent, kind="dreamer", mode="x", tool=tool, episode=episode, seed=episode,
                terrain="seed:0", excavated_volume=volume, dust=dust, jerk_mean_squared=jerk, **extra)


def test_table_1_normalizes_dust_and_jerk_by_the_ik_agents_mean():
    """By hand: ik's dust on the two held-out tools' 4 episodes is 10, 20, 30, 40 (mean 25), its jerk
    2, 2, 4, 4 (mean 3); adaptive's dust 5, 5, 15, 25 -> 0.2, 0.2, 0.6, 1.0 (mean 0.5), jerk 3 each
    -> 1.0. The specialist's tool counts apart from Table 1."""
    specs = [AgentSpec("dreamer", "ik", "ik.safetensors", "ik"),
             AgentSpec("dreamer", "adaptive", "a.safetensors", "adaptive"),
             AgentSpec("dreamer", "adaptive", "s.safetensors", "specialist")]
    rows = [row("ik", "pcg_a", 0, 0.1, 10, 2), row("ik", "pcg_a", 1, 0.3, 20, 2),
            row("ik", "flat_shovel", 0, 0.2, 30, 4), row("ik", "flat_shovel", 1, 0.2, 40, 4),
            row("adaptive", "pcg_a", 0, 0.4, 5, 3), row("adaptive", "pcg_a", 1, 0.4, 5, 3),
            row("adaptive", "flat_shovel", 0, 0.1, 15, 3), row("adaptive", "flat_shovel", 1, 0.3, 25, 3),
            row("ik", "specialist", 0, 9.0, 999, 99), row("adaptive", "specialist", 0, 0.12, 1, 1),
            row("specialist", "specialist", 0, 0.15, 1, 1), row("ik", "pcg_a", 2, 5.0, 500, 50)]  # episode 2: not asked
    rows += [row(s, t, e, 0.0, 1, 1) for s in ("specialist",) for t in ("pcg_a", "flat_shovel") for e in (0, 1)]
    rows += [row(s, "specialist", 1, 0.15, 1, 1) for s in ("ik", "adaptive", "specialist")]
    assert ev.reference_agent(specs, None) == "ik"
    summary = ev.summarize(rows, specs, ["pcg_a", "flat_shovel", "specialist"], 2, "ik")
    assert summary["table_tools"] == ["pcg_a", "flat_shovel"]
    ik, adaptive = summary["agents"]["ik"]["heldout"], summary["agents"]["adaptive"]["heldout"]
    assert ik["episodes"] == 4 and ik["excavated_volume"]["mean"] == pytest.approx(0.2)
    assert ik["dust_normalized"]["mean"] == pytest.approx(1.0)
    assert ik["jerk_mean_squared_normalized"]["mean"] == pytest.approx(1.0)
    assert ik["dust_normalized"]["std"] == pytest.approx(np.std([0.4, 0.8, 1.2, 1.6]))
    assert adaptive["dust_normalized"]["mean"] == pytest.approx(0.5)
    assert adaptive["dust_normalized"]["std"] == pytest.approx(np.std([0.2, 0.2, 0.6, 1.0]))
    assert adaptive["jerk_mean_squared_normalized"]["mean"] == pytest.approx(1.0)
    assert adaptive["excavated_volume"]["mean"] == pytest.approx(0.3)
    # per tool, by the same held-out mean (one scale across tools)
    assert summary["agents"]["adaptive"]["tools"]["flat_shovel"]["dust_normalized"]["mean"] == pytest.approx(0.8)
    check = summary["specialist_check"]
    assert check["ran"] and check["measured_l"]["specialist"]["role"] == "specialist"
    assert check["measured_l"]["adaptive"]["role"] == "generalist"
    assert check["measured_l"]["adaptive"]["mean"] == pytest.approx(0.135)
    table = ev.table_markdown(summary, TINY, 2)
    assert "| | paper: ik + PCG tools | 0.13 ± 0.03 | 1.00 ± 0.03 | 1.00 ± 0.68 |" in table
    assert "| | paper: adaptive + PCG tools | 0.14 ± 0.07 | 0.94 ± 0.04 | 0.44 ± 0.17 |" in table
    assert "| | paper: specialist (adaptive, one static tool) |" in table
    assert "| adaptive | DreamerV3, adaptive (measured, n = 4) | 0.300 ± 0.122 | 0.50 ± 0.33 | 1.00 ± 0.00 |" in table
    assert "Paper: specialist 0.15 ± 0.06 L, generalist 0.12 ± 0.04 L." in table
    raw = ev.summarize(rows, specs[1:], ["pcg_a"], 2, None)  # no ik agent: nothing to divide by
    assert raw["agents"]["adaptive"]["heldout"]["dust_normalized"] is None
    assert "dust and jerk are raw" in ev.table_markdown(raw, TINY, 2)


def test_bad_input_exits_with_code_2(osc_part_checkpoint, tmp_path, capsys):
    import evaluate
    broken = tmp_path / "broken.safetensors"
    broken.write_bytes(b"not a checkpoint")
    cases = {("--agents", "dreamer"): "unknown agent 'dreamer'",
             ("--agents", "runs/none/policy.safetensors"): "unknown agent",
             ("--agents", str(broken)): "cannot load DreamerV3 checkpoint",
             ("--agents", f"{osc_part_checkpoint}:adaptive"): "incompatible checkpoint",
             ("--tools", "spoon"): "unknown tool 'spoon'",
             ("--episodes", "0"): "--episodes must be >= 1",
             ("--particles", "0"): "--particles must be >= 1",
             ("--terrain", "mars"): "unknown terrain"}
    for args, message in cases.items():
        assert evaluate.main([*TINY_ARGS, "--out", str(tmp_path / "out"), *args]) == 2, args
        err = capsys.readouterr().err
        assert message in err, (args, err)
    assert not (tmp_path / "out" / "episodes.csv").exists()  # refused before anything ran


def test_a_run_writes_its_files_and_resume_finishes_an_interrupted_one(tmp_path, monkeypatch, osc_part_checkpoint):
    out = tmp_path / "eval"
    specs = [ev.parse_agent("scripted"), ev.parse_agent("random:ik"), ev.parse_agent(f"net={osc_part_checkpoint}")]
    tools = ["pcg_a", "flat_shovel"]
    calls = []
    real = ev.run_episodes

    def interrupted(spec, jobs, settings, policies=None, on_batch=None, progress=None):
        calls.append(spec.label)
        if len(calls) == 2:  # the second agent's first batch is written, then the run is stopped
            def stop(batch):
                on_batch(batch)
                raise KeyboardInterrupt
            return real(spec, jobs, settings, policies, stop, progress)
        return real(spec, jobs, settings, policies, on_batch, progress)

    monkeypatch.setattr(ev, "run_episodes", interrupted)
    with pytest.raises(KeyboardInterrupt):
        ev.evaluate(specs, tools, 2, TINY, out, show_progress=False)
    written = ev.read_rows(out / "episodes.csv")
    assert [(r["agent"], r["tool"], r["episode"]) for r in written] == \
        [("scripted:adaptive", t, e) for t in tools for e in (0, 1)] + [("random:ik", "pcg_a", e) for e in (0, 1)]
    with open(out / "episodes.csv", "a") as f:
        f.write("random:ik,random,ik,flat_shovel,0,123,seed:0,1500")  # a row cut short by the kill
    with pytest.raises(EvaluationError, match="--resume"):  # a new run must not mix with the old
        ev.evaluate(specs, tools, 2, TINY, out, show_progress=False)
    with pytest.raises(EvaluationError, match="particles 200 -> 300"):
        ev.evaluate(specs, tools, 2, Settings(**{**TINY.__dict__, "particles": 300}), out, resume=True,
                    show_progress=False)
    monkeypatch.setattr(ev, "run_episodes", real)
    calls.clear()
    summary = ev.evaluate(specs, tools, 2, TINY, out, resume=True, show_progress=False, command="test")
    rows = ev.read_rows(out / "episodes.csv")
    assert len(rows) == 12 and rows[:6] == written  # the first run's episodes kept as they were
    by_agent = {}
    for r in rows:
        by_agent.setdefault(r["agent"], []).append((r["tool"], r["episode"], r["seed"], r["terrain"], r["density"]))
    assert by_agent["scripted:adaptive"] == by_agent["random:ik"] == by_agent["net"]  # the same episodes
    for r in rows:
        assert r["jerk_mean_squared"] > 0 and r["dust"] >= 0 and np.isfinite(r["dust_paper"])
        # the return is the sum of the logged terms (float32 steps): none left out, none counted twice
        assert abs(r["return"] - sum(r[t] for t in ev.REWARD_TERMS)) < 1e-2 + 1e-4 * abs(r["return"])
    assert summary["normalized_by"] == "random:ik"  # the ik agent
    assert summary["agents"]["net"]["mode"] == "osc-part" and summary["agents"]["net"]["heldout"]["episodes"] == 4
    assert summary["configuration"]["particles"] == 200 and summary["commit"]
    on_disk = json.loads((out / "summary.json").read_text())
    assert on_disk["agents"]["scripted:adaptive"]["tools"]["pcg_a"]["episodes"] == 2
    assert "paper: osc-part + PCG tools" in (out / "table.md").read_text()
    assert (out / "tool_study.png").stat().st_size > 10_000
    with open(out / "episodes.csv") as f:
        assert next(csv.reader(f)) == list(ev.ROW_FIELDS)


def test_the_command_line_runs_and_reports_an_interruption(tmp_path, monkeypatch):
    result = cli(*TINY_ARGS, "--agents", "scripted", "--tools", "pcg_a", "--episodes", "1", "--out", str(tmp_path))
    assert result.returncode == 0, result.stderr[-3000:]
    assert "| scripted:adaptive | scripted baseline, adaptive (measured, n = 1) |" in result.stdout
    assert {"episodes.csv", "summary.json", "table.md", "tool_study.png", "run.json"} <= \
        {p.name for p in tmp_path.iterdir()}
    import evaluate

    def stopped(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(evaluate, "evaluate", stopped)
    assert evaluate.main([*TINY_ARGS, "--out", str(tmp_path / "x")]) == evaluate.INTERRUPTED
