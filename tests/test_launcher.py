"""The graph launcher: its configuration (extends, overrides, what it tells the simulator to wait for),
every parameter checked before any node starts, how a graph ends, and DDS discovery kept on this
machine unless the user opts in to several hosts."""

from __future__ import annotations

import os
import shutil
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


def test_the_foxglove_switch_runs_the_bridge_which_the_simulator_never_waits_for(tmp_path):
    off = load_config(CONFIG / "graph.yaml")
    assert off["graph"]["foxglove"] is False and off["nodes"]["foxglove_bridge"]["enabled"] is False
    on = load_config(CONFIG / "graph.yaml", parse_overrides(["graph.foxglove=true", "foxglove_bridge.port=9001"]))
    bridge = on["nodes"]["foxglove_bridge"]
    assert bridge["enabled"] is True and bridge["parameters"] == {"port": 9001, "address": "127.0.0.1"}
    # not a state listener: the simulator waits for the same nodes with or without it
    assert simulator_parameters(on, tmp_path)["wait_for_subscribers"] == \
        simulator_parameters(off, tmp_path)["wait_for_subscribers"]
    # a file without the section gets the default node; every config extending graph.yaml has the switch
    bare = tmp_path / "bare.yaml"
    bare.write_text("graph: {foxglove: true}\nnodes: {simulator: {package: regolith_sim, executable: simulator}}\n")
    assert load_config(bare)["nodes"]["foxglove_bridge"] == {
        "package": "regolith_bringup", "executable": "foxglove_bridge", "enabled": True}
    # ... whose parameters can be set like any node's
    assert load_config(bare, {"foxglove_bridge": {"port": 9002}})["nodes"]["foxglove_bridge"]["parameters"] == {
        "port": 9002}
    for name in ("train.yaml", "visual.yaml", "train_visual.yaml"):
        assert load_config(CONFIG / name, {"graph": {"foxglove": True}})["nodes"]["foxglove_bridge"]["enabled"]
    with pytest.raises(ConfigError, match="graph.foxglove must be true or false"):
        load_config(CONFIG / "graph.yaml", {"graph": {"foxglove": "yes"}})
    from regolith_bringup.launcher import check_parameters
    with pytest.raises(ConfigError, match="foxglove_bridge"):
        check_parameters(load_config(CONFIG / "graph.yaml", {"graph": {"foxglove": True},
                                                             "foxglove_bridge": {"port": 70000}}))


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


# --- checked before anything starts ----------------------------------------------------------------

# issue 24's list: each used to be accepted (or to fail only after the nodes were up)
BAD_SETTINGS = [
    ("simulator.particles=0", "'particles' = 0"),
    ("simulator.physics_rate_hz=0.0", "'physics_rate_hz' = 0.0"),
    ("simulator.pointcloud_rate=0.0", "'pointcloud_rate' = 0.0"),
    ("simulator.metrics_rate=0", "'metrics_rate' = 0"),
    ("simulator.episode_duration=-1.0", "'episode_duration' = -1.0"),
    ("simulator.tool=no_such_tool", "'tool' = 'no_such_tool'"),
    ("simulator.terrain=seed:xyz", "'terrain' = 'seed:xyz'"),
    ("simulator.no_such_param=1", "'no_such_param' = 1 is not allowed: simulator has no such parameter"),
    ("controller.command_rate_hz=0.0", "'command_rate_hz' = 0.0"),
    ("controller.control_rate_hz=250.0", "controller's 'control_rate_hz' was renamed 'physics_rate_hz'"),
    ("controller.kp_max=[1, 2]", "'kp_max' = [1, 2]"),
    ("depth_camera.front.fov_deg=0", "'front.fov_deg' = 0"),
    ("policy.agent=dreamer", "'checkpoint' = '' is not allowed: agent 'dreamer' needs an existing checkpoint"),
    ("recorder.output=/proc/forbidden/bag", "'output' = '/proc/forbidden/bag'"),
    ("simulator.particles=[1,2", "the value '[1,2' is not YAML"),
]


@pytest.mark.parametrize("setting, expected", BAD_SETTINGS, ids=[s for s, _ in BAD_SETTINGS])
def test_a_bad_parameter_stops_the_graph_before_any_node_starts(setting, expected, tmp_path, monkeypatch, capsys):
    from regolith_bringup import launcher
    monkeypatch.chdir(tmp_path)
    started = []
    monkeypatch.setattr(launcher.Graph, "start", lambda self: started.append(self))
    assert launcher.main([str(CONFIG / "graph.yaml"), "--set", setting]) == 2
    err = capsys.readouterr().err
    assert expected in err and err.count("\n") == 1 and "Traceback" not in err, err
    assert not started and list(tmp_path.iterdir()) == []  # nothing ran, no bag folder


def test_the_shipped_graphs_pass_the_checks(tmp_path):
    from regolith_bringup.launcher import check_parameters
    check_parameters(load_config(CONFIG / "graph.yaml"))
    (tmp_path / "policy.safetensors").write_bytes(b"")  # visual.yaml's agent needs one (README)
    check_parameters(load_config(CONFIG / "visual.yaml",
                                 {"policy": {"checkpoint": str(tmp_path / "policy.safetensors")}}))
    for name in ("train.yaml", "train_visual.yaml"):
        check_parameters(load_config(CONFIG / name, {"trainer": {"logdir": "runs/x"}}))


# --- with real processes: a tiny package of shell-script nodes -------------------------------------

@pytest.fixture
def script_nodes(tmp_path, ros_env):
    """A package `regolith_test_nodes` whose executables are the given shell scripts; returns (env,
    add(name, script))."""
    prefix = tmp_path / "prefix"
    (prefix / "share/ament_index/resource_index/packages").mkdir(parents=True)
    (prefix / "share/ament_index/resource_index/packages/regolith_test_nodes").write_text("")
    (prefix / "lib/regolith_test_nodes").mkdir(parents=True)

    def add(name, script):
        path = prefix / "lib/regolith_test_nodes" / name
        path.write_text("#!/bin/bash\n" + script)
        path.chmod(0o755)
    env = dict(ros_env, AMENT_PREFIX_PATH=f"{prefix}:{ros_env['AMENT_PREFIX_PATH']}")
    env.pop("ROS_AUTOMATIC_DISCOVERY_RANGE")
    return env, add


def graph_file(tmp_path, nodes: dict, required=()) -> Path:
    path = tmp_path / "graph.yaml"
    path.write_text(yaml.safe_dump({"graph": {"required": list(required), "state_listeners": []}, "nodes": nodes}))
    return path


def test_a_graph_ends_when_every_node_has_exited_and_its_nodes_discover_on_localhost(tmp_path, script_nodes):
    env, add = script_nodes
    add("done", 'echo "range=$ROS_AUTOMATIC_DISCOVERY_RANGE"; exit 0\n')
    nodes = {"a": {"package": "regolith_test_nodes", "executable": "done"},
             "b": {"package": "regolith_test_nodes", "executable": "done"}}
    run = subprocess.run(["ros2", "run", "regolith_bringup", "graph", str(graph_file(tmp_path, nodes))], env=env,
                         capture_output=True, text=True, timeout=60)  # (it used to wait for Ctrl-C forever)
    assert run.returncode == 0 and "shutting down: every node has exited" in run.stdout, run.stdout + run.stderr
    assert run.stdout.count("range=LOCALHOST") == 2 and "DDS discovery: LOCALHOST" in run.stdout, run.stdout
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "SUBNET"  # the multi-host opt-in is passed on as it is
    run = subprocess.run(["ros2", "run", "regolith_bringup", "graph", str(graph_file(tmp_path, nodes))], env=env,
                         capture_output=True, text=True, timeout=60)
    assert run.stdout.count("range=SUBNET") == 2, run.stdout


def test_a_node_refusing_its_configuration_ends_the_graph_with_2_and_leaves_no_bag(tmp_path, script_nodes):
    """What the checks cannot see (a checkpoint that exists but does not load, say) still makes the
    node exit with 2: the graph exits with 2 too, and the bag it named for the recorder, which
    recorded nothing simulated, is removed rather than left in the working directory."""
    env, add = script_nodes
    add("refuse", 'sleep 4; echo "[refuse] cannot start: a bad checkpoint"; exit 2\n')
    nodes = {"recorder": {"package": "regolith_bringup", "executable": "recorder",
                          "parameters": {"output": "", "all_topics": True}},
             "picky": {"package": "regolith_test_nodes", "executable": "refuse"}}
    work = tmp_path / "work"
    work.mkdir()
    run = subprocess.run(["ros2", "run", "regolith_bringup", "graph", str(graph_file(tmp_path, nodes))], env=env,
                         cwd=work, capture_output=True, text=True, timeout=90)
    out = run.stdout + run.stderr
    assert run.returncode == 2 and "picky refused its configuration (exit code 2)" in out, out
    assert "Recording to" in out and "nothing was simulated (no /clock message)" in out, out
    assert list(work.iterdir()) == [], out


def test_env_sh_keeps_discovery_on_this_machine_unless_chosen():
    env_sh = Path(__file__).resolve().parents[1] / "env.sh"
    show = f'source "{env_sh}" >/dev/null && echo "$ROS_AUTOMATIC_DISCOVERY_RANGE"'
    env = {k: v for k, v in os.environ.items() if k != "ROS_AUTOMATIC_DISCOVERY_RANGE"}
    assert subprocess.run(["bash", "-c", show], env=env, capture_output=True, text=True).stdout == "LOCALHOST\n"
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "SUBNET"
    assert subprocess.run(["bash", "-c", show], env=env, capture_output=True, text=True).stdout == "SUBNET\n"


def test_the_launchers_default_is_localhost_unless_set(monkeypatch):
    from regolith_bringup.launcher import node_environment
    monkeypatch.delenv("ROS_AUTOMATIC_DISCOVERY_RANGE", raising=False)
    assert node_environment()["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "")
    assert node_environment()["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "SUBNET")
    assert node_environment()["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "SUBNET"


PROBE = r'''
import sys, time, rclpy
from std_msgs.msg import String
role, seconds = sys.argv[1], float(sys.argv[2])
rclpy.init()
node = rclpy.create_node("probe_" + role)
got = []
if role == "talk":
    pub = node.create_publisher(String, "/probe", 10)
else:
    node.create_subscription(String, "/probe", lambda m: got.append(m.data), 10)
end = time.time() + seconds
while time.time() < end and not got:
    if role == "talk":
        pub.publish(String(data="from another host"))
    rclpy.spin_once(node, timeout_sec=0.1)
print("heard the other host" if got else "heard nothing", flush=True)
rclpy.shutdown()
'''


@pytest.fixture
def two_hosts():
    """Two network namespaces joined by a veth pair: two hosts of one subnet, as DDS sees them
    (root only; nothing of this machine's own network is touched)."""
    if os.geteuid() != 0 or shutil.which("ip") is None:
        pytest.skip("needs root and iproute2 for network namespaces")
    a, b = f"rg{os.getpid()}a", f"rg{os.getpid()}b"
    commands = [f"ip netns add {a}", f"ip netns add {b}", f"ip link add v{a} type veth peer name v{b}",
                f"ip link set v{a} netns {a}", f"ip link set v{b} netns {b}",
                f"ip -n {a} addr add 10.213.0.1/24 dev v{a}", f"ip -n {b} addr add 10.213.0.2/24 dev v{b}",
                f"ip -n {a} link set v{a} up", f"ip -n {b} link set v{b} up",
                f"ip -n {a} link set lo up", f"ip -n {b} link set lo up"]
    try:
        for command in commands:
            if subprocess.run(command.split(), capture_output=True).returncode != 0:
                pytest.skip(f"cannot make network namespaces here ({command})")
        yield a, b
    finally:
        for ns in (a, b):
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)


def test_graph_nodes_are_not_reachable_from_another_host_unless_opted_in(tmp_path, script_nodes, two_hosts):
    """A publisher on another host of the subnet (same domain id) reaches a graph's node only when the
    graph was started with ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET; by default (unset) it does not."""
    env, add = script_nodes
    host_a, host_b = two_hosts
    probe = tmp_path / "probe.py"
    probe.write_text(PROBE)
    add("listen", f'exec "{sys.executable}" "{probe}" listen 6\n')
    graph = graph_file(tmp_path, {"listener": {"package": "regolith_test_nodes", "executable": "listen"}})
    talker = subprocess.Popen(["ip", "netns", "exec", host_a, "env", "ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET",
                               sys.executable, str(probe), "talk", "60"], env=env, stdout=subprocess.DEVNULL)
    graphs = {}
    for choice in ("", "SUBNET"):  # unset, and the documented opt-in
        graph_env = dict(env, ROS_AUTOMATIC_DISCOVERY_RANGE=choice) if choice else env
        graphs[choice] = subprocess.Popen(["ip", "netns", "exec", host_b, "ros2", "run", "regolith_bringup", "graph",
                                           str(graph)], env=graph_env, stdout=subprocess.PIPE, text=True)
    try:
        outs = {choice: proc.communicate(timeout=60)[0] for choice, proc in graphs.items()}
    finally:
        talker.terminate()
        talker.wait(10)
    assert "DDS discovery: LOCALHOST" in outs[""] and "[listener] heard nothing" in outs[""], outs[""]
    assert "[listener] heard the other host" in outs["SUBNET"], outs["SUBNET"]  # the test can tell
