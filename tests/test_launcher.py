"""The graph launcher's configuration: extends, overrides, and what it tells the simulator to wait for."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from regolith_bringup.launcher import ConfigError, load_config, parameters_file, parse_overrides

CONFIG = Path(__file__).resolve().parents[1] / "ros2_ws/src/regolith_bringup/config"


def simulator_parameters(config: dict, tmp_path: Path) -> dict:
    return yaml.safe_load(parameters_file(config, tmp_path).read_text())["simulator"]["ros__parameters"]


def test_train_yaml_extends_the_default_graph(tmp_path):
    base, train = load_config(CONFIG / "graph.yaml"), load_config(CONFIG / "train.yaml")
    assert train["nodes"]["policy"]["enabled"] is False and train["graph"]["required"] == ["trainer"]
    # laid over, mapping by mapping: changed keys replaced, the rest kept from graph.yaml
    sim, base_sim = train["nodes"]["simulator"]["parameters"], base["nodes"]["simulator"]["parameters"]
    assert sim["episodes"] == 0 and sim["tool"] == "" and sim["particles"] == base_sim["particles"]
    assert train["nodes"]["simulator"]["package"] == "regolith_sim"
    assert train["nodes"]["controller"]["parameters"]["mode"] == base["nodes"]["controller"]["parameters"]["mode"]
    # the simulator waits for the enabled joint_states listeners and for the trainer's commands
    params = simulator_parameters(train, tmp_path)
    assert params["wait_for_subscribers"] == 3  # controller, trainer, recorder (depth camera disabled)
    assert params["wait_for_policy"] is True and params["wait_for_recorder"] is True
    assert params["recorder_node"] == "recorder"
    base_params = simulator_parameters(load_config(CONFIG / "graph.yaml", parse_overrides(
        ["policy.enabled=false", "recorder.enabled=false"])), tmp_path)
    assert base_params["wait_for_subscribers"] == 2 and base_params["wait_for_policy"] is False


def test_overrides_are_yaml_and_bad_files_are_clear_errors(tmp_path):
    assert parse_overrides(["trainer.config={run: {train_ratio: 64}}", "simulator.particles=300"]) == {
        "trainer": {"config": {"run": {"train_ratio": 64}}}, "simulator": {"particles": 300}}
    with pytest.raises(ConfigError, match="node.param=value"):
        parse_overrides(["particles=3"])
    loop = tmp_path / "a.yaml"
    loop.write_text("extends: a.yaml\nnodes: {}\n")
    with pytest.raises(ConfigError, match="extends itself"):
        load_config(loop)
    missing = tmp_path / "b.yaml"
    missing.write_text("extends: nowhere.yaml\nnodes: {}\n")
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(missing)
    with pytest.raises(ConfigError, match="unknown|not in|no node"):
        load_config(CONFIG / "graph.yaml", {"planner": {"rate": 1}})


def test_the_nodes_get_the_packages_fast_dds_profile_unless_one_is_chosen(monkeypatch):
    from regolith_bringup.launcher import node_environment
    monkeypatch.delenv("FASTRTPS_DEFAULT_PROFILES_FILE", raising=False)
    monkeypatch.delenv("FASTDDS_DEFAULT_PROFILES_FILE", raising=False)
    profile = Path(node_environment()["FASTRTPS_DEFAULT_PROFILES_FILE"])
    assert profile.name == "fastdds.xml" and profile.read_bytes() == (CONFIG / "fastdds.xml").read_bytes()
    monkeypatch.setenv("FASTRTPS_DEFAULT_PROFILES_FILE", "/somewhere/mine.xml")
    assert node_environment()["FASTRTPS_DEFAULT_PROFILES_FILE"] == "/somewhere/mine.xml"


def test_the_fast_dds_profile_parses(tmp_path):
    """Fast DDS ignores a profile it cannot parse, saying so only on stderr: a node started with
    ours must print no XML error (and one with a broken profile does, so the check can fail)."""
    broken = tmp_path / "broken.xml"
    broken.write_text((CONFIG / "fastdds.xml").read_text().replace("<sec>0</sec>", "<sec>soon</sec>"))
    script = "import rclpy; rclpy.init(); rclpy.create_node('profile_check'); rclpy.shutdown()"
    for profile, fails in ((CONFIG / "fastdds.xml", False), (broken, True)):
        env = dict(os.environ, FASTRTPS_DEFAULT_PROFILES_FILE=str(profile))
        run = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, timeout=60)
        assert run.returncode == 0, run.stderr
        assert ("XMLPARSER" in run.stdout + run.stderr) is fails, run.stdout + run.stderr
