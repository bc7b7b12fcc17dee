"""Bring the graph up from one YAML file, on pip and native ROS 2 installs alike (no launch_ros).

    ros2 run regolith_bringup graph --ros-args -p config:=<file.yaml>     (or: graph <file.yaml>)

The file:

    graph:
      use_sim_time: true          # every node but the simulator
      required: [simulator]       # when one of these exits, the graph is shut down
      stop_order: [policy, controller, depth_camera, simulator, recorder]   # recorder last
      state_listeners: [controller, policy, recorder]   # the simulator waits for them (and for
      command_sources: [policy]                         # an osc_command writer of these)
      foxglove: false             # true: the foxglove_bridge node serves the graph live to Foxglove
    nodes:
      simulator:                  # the node's name; also its section in the parameters file
        package: regolith_sim
        executable: simulator
        enabled: true
        parameters: {mode: lockstep, particles: 3000}
      ...

Each node is started as its own process with `ros2 run <package> <executable> --ros-args -r
__node:=<name> --params-file <generated file>`: the real ros2 on a native install, the project's pip
`ros2` otherwise, so every node starts exactly as a user would start it by hand. Ctrl-C (SIGINT) or
SIGTERM stops the graph cleanly: SIGINT to each node in stop order, then SIGTERM, then SIGKILL after
grace periods. A node that exits with code 2 (the project's nodes do on bad parameters or a bad
checkpoint) stops the whole graph, and the graph then exits with 2 too; one that dies otherwise
leaves the rest running; when every node has exited the graph ends. Node output is prefixed with the
node's name.

Before anything starts, every parameter of every enabled node of the project is checked against its
node's rules (regolith_sim.nodes.parameters: unknown names, types, ranges, choices): a bad one is
reported in one line and the launcher exits with 2. DDS discovery stays on this machine
(ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST) unless ROS_AUTOMATIC_DISCOVERY_RANGE is set: set it to
SUBNET to run nodes on several hosts. A recorder with `output: ""` records to a timestamped
rosbag2_<date-time> folder in the working directory, as `ros2 bag record` does; the launcher names
it, and removes it again if nothing was simulated (no /clock message: a graph that aborted). A file may
start with `extends: <other
file>` (relative to it): its mappings are laid over that file's, e.g. config/train.yaml over graph.yaml.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import yaml

CONFIG_ERROR_EXIT = 2  # what the project's nodes exit with on bad parameters or a bad checkpoint
# (package, executable) -> module and name of the node's parameter rules (regolith_sim.nodes.parameters)
NODE_RULES = {
    ("regolith_sim", "simulator"): ("regolith_sim.nodes.parameters", "SIMULATOR"),
    ("regolith_sim", "depth_camera"): ("regolith_sim.nodes.parameters", "DEPTH_CAMERA"),
    ("regolith_osc_controller", "controller"): ("regolith_osc_controller.nodes.parameters", "CONTROLLER"),
    ("regolith_policy", "policy"): ("regolith_policy.nodes.parameters", "POLICY"),
    ("regolith_policy", "trainer"): ("regolith_policy.nodes.parameters", "TRAINER"),
    ("regolith_bringup", "recorder"): ("regolith_bringup.nodes.parameters", "RECORDER"),
    ("regolith_bringup", "foxglove_bridge"): ("regolith_bringup.nodes.parameters", "FOXGLOVE_BRIDGE"),
}
DEFAULT_STOP_ORDER = ["foxglove_bridge", "policy", "controller", "depth_camera", "simulator", "recorder"]
# graph.foxglove: true runs this node (a section of that name in the file is used instead, if any)
FOXGLOVE_NODE = {"package": "regolith_bringup", "executable": "foxglove_bridge"}


class ConfigError(ValueError):
    pass


def merged(base: dict, changes: dict) -> dict:
    """base with changes laid over it, mapping by mapping (lists and values are replaced)."""
    out = dict(base)
    for key, value in changes.items():
        out[key] = merged(out[key], value) if isinstance(value, dict) and isinstance(out.get(key), dict) else value
    return out


def read_config(path: Path, _seen: tuple = ()) -> dict:
    """One graph file; `extends: <file>` (relative to this one) lays it over another."""
    path = Path(path).resolve()
    if path in _seen:
        raise ConfigError(f"graph config {path} extends itself (through {[str(p) for p in _seen]})")
    try:
        config = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as err:
        raise ConfigError(f"cannot read graph config {path}: {err}") from None
    if isinstance(config, dict) and "extends" in config:
        base = read_config(path.parent / str(config.pop("extends")), _seen + (path,))
        config = merged(base, config)
    return config


def load_config(path: Path, overrides: dict | None = None) -> dict:
    config = read_config(path)
    if not isinstance(config, dict) or not isinstance(config.get("nodes"), dict):
        raise ConfigError(f"{path}: needs a 'nodes' mapping")
    for name, node in config["nodes"].items():
        if not isinstance(node, dict) or "package" not in node or "executable" not in node:
            raise ConfigError(f"{path}: node {name!r} needs 'package' and 'executable'")
    overrides = dict(overrides or {})
    if "graph" in overrides:  # graph.foxglove=true and the like
        config["graph"] = {**(config.get("graph") or {}), **overrides.pop("graph")}
    foxglove = (config.get("graph") or {}).get("foxglove")
    if foxglove is not None:  # the switch decides whether the bridge runs (its section, or the default one)
        if not isinstance(foxglove, bool):
            raise ConfigError(f"graph.foxglove must be true or false, not {foxglove!r}")
        config["nodes"].setdefault("foxglove_bridge", dict(FOXGLOVE_NODE))["enabled"] = foxglove
    for name, params in overrides.items():
        if name not in config["nodes"]:
            raise ConfigError(f"override for unknown node {name!r}")
        params = dict(params)
        if "enabled" in params:  # node.enabled=false switches a node off; the rest are parameters
            config["nodes"][name]["enabled"] = bool(params.pop("enabled"))
        config["nodes"][name].setdefault("parameters", {}).update(params)
    return config


def parameters_file(config: dict, directory: Path) -> Path:
    """One ROS 2 parameters file with a section per node (node_name: ros__parameters: ...)."""
    path = directory / "graph_parameters.yaml"
    path.write_text(yaml.safe_dump(node_sections(config), sort_keys=False))
    return path


def node_sections(config: dict) -> dict:
    """{node_name: {ros__parameters: ...}}. The simulator is told how many enabled nodes listen to
    its joint states (graph.state_listeners), so it starts only once all of them, the recorder
    included, are there (and the policy's commands)."""
    graph = config.get("graph", {})
    listeners = [n for n in graph.get("state_listeners", []) if config["nodes"].get(n, {}).get("enabled", True)
                 and n in config["nodes"]]
    sections = {}
    for name, node in config["nodes"].items():
        params = dict(node.get("parameters") or {})
        if graph.get("use_sim_time", True) and name != "simulator":
            params.setdefault("use_sim_time", True)
        if name == "simulator" and listeners:
            params.setdefault("wait_for_subscribers", len(listeners))
            params.setdefault("wait_for_recorder", "recorder" in listeners)
            if "recorder" in listeners:
                params.setdefault("recorder_node", "recorder")  # the launcher names each node by its key
            params.setdefault("wait_for_policy", any(n in listeners for n in graph.get("command_sources", ["policy"])))
        sections[name] = {"ros__parameters": params}
    return sections


def check_parameters(config: dict) -> None:
    """Every parameter of every enabled node of the project's, as the node would get it, checked
    against that node's rules before anything starts (nodes of other packages are not checked)."""
    import importlib

    from regolith_ros.parameters import ParameterError

    sections = node_sections(config)
    errors = []
    for name, node in config["nodes"].items():
        where = NODE_RULES.get((node["package"], node["executable"]))
        if where is None or not node.get("enabled", True):
            continue
        rules = getattr(importlib.import_module(where[0]), where[1])
        try:
            rules.validate(sections[name]["ros__parameters"])
        except ParameterError as err:
            errors.append(f"{name}: {err}")
    if errors:
        raise ConfigError("\n[graph] ".join(errors))


def is_recorder(node: dict) -> bool:
    return (node.get("package"), node.get("executable")) == ("regolith_bringup", "recorder")


def name_bags(config: dict) -> list[Path]:
    """Each enabled recorder with output "" gets the timestamped folder it would have chosen itself,
    as an absolute path, so that the launcher knows where its bag is; returns those paths."""
    from regolith_bringup.recording import default_bag_name

    named = []
    for node in config["nodes"].values():
        params = node.setdefault("parameters", {}) if is_recorder(node) and node.get("enabled", True) else None
        if params is not None and not params.get("output"):
            params["output"] = str(Path(default_bag_name()).resolve())
            named.append(Path(params["output"]))
    return named


def remove_if_nothing_simulated(bag: Path, log) -> None:
    """A bag the launcher named and that holds no /clock message (the graph aborted before the
    simulator stepped) is removed instead of left in the working directory."""
    import shutil

    try:
        meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
        counts = {t["topic_metadata"]["name"]: t["message_count"] for t in meta["topics_with_message_count"]}
    except (OSError, KeyError, TypeError, yaml.YAMLError):
        return  # not closed properly (or never made): nothing to judge it by, left alone
    if counts.get("/clock", 0) == 0:
        shutil.rmtree(bag, ignore_errors=True)
        log(f"[graph] removed {bag}: nothing was simulated (no /clock message)")


def node_environment() -> dict:
    """The nodes' environment: this one, unbuffered, and with the package's Fast DDS profile
    (config/fastdds.xml: faster discovery at start-up) unless a profile is chosen already."""
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    # DDS discovery on this machine only unless the user chose (SUBNET: several hosts): otherwise any
    # host on the subnet with the same domain id could publish efforts to the arm or reset it
    if not env.get("ROS_AUTOMATIC_DISCOVERY_RANGE"):
        env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    if not env.get("FASTRTPS_DEFAULT_PROFILES_FILE") and not env.get("FASTDDS_DEFAULT_PROFILES_FILE"):
        try:
            from ament_index_python.packages import get_package_share_directory
            profile = Path(get_package_share_directory("regolith_bringup")) / "config" / "fastdds.xml"
        except (ImportError, LookupError):  # not installed as a package (PackageNotFoundError is a KeyError)
            profile = None
        if profile is not None and profile.is_file():
            env["FASTRTPS_DEFAULT_PROFILES_FILE"] = str(profile)
    return env


class Graph:
    def __init__(self, config: dict, log=print):
        self.config = config
        self.log = log
        self.procs: dict[str, subprocess.Popen] = {}
        self._threads: list[threading.Thread] = []
        self._tmp = tempfile.TemporaryDirectory(prefix="regolith_graph_")
        self.params_path = parameters_file(config, Path(self._tmp.name))

    def start(self) -> None:
        for name, node in self.config["nodes"].items():
            if not node.get("enabled", True):
                continue
            cmd = ["ros2", "run", node["package"], node["executable"], "--ros-args", "-r", f"__node:={name}",
                   "--params-file", str(self.params_path)]
            proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, start_new_session=True,
                                    env=node_environment())
            self.procs[name] = proc
            thread = threading.Thread(target=self._pump, args=(name, proc), daemon=True)
            thread.start()
            self._threads.append(thread)
            self.log(f"[graph] started {name}: {' '.join(cmd[:4])} (pid {proc.pid})")

    def _pump(self, name: str, proc: subprocess.Popen) -> None:
        for line in iter(proc.stdout.readline, b""):
            self.log(f"[{name}] {line.decode(errors='replace').rstrip()}")

    def wait(self, stop: threading.Event) -> str | None:
        """Until a required node exits, a node refuses its configuration, every node has exited, or
        stop is set; returns why."""
        required = set(self.config.get("graph", {}).get("required", ["simulator"]))
        while not stop.is_set():
            if all(proc.poll() is not None for proc in self.procs.values()):
                return "every node has exited"
            for name, proc in self.procs.items():
                rc = proc.poll()
                if rc is None:
                    continue
                if name in required:
                    return f"{name} finished (exit code {rc})"
                if rc == CONFIG_ERROR_EXIT:
                    return f"{name} refused its configuration (exit code {rc}): the graph cannot run without it"
                if rc != 0:
                    self.log(f"[graph] {name} exited with code {rc}; the rest of the graph keeps running")
                    self.procs = {n: p for n, p in self.procs.items() if n != name}
                    break
            time.sleep(0.1)
        return "stop requested"

    def shutdown(self, grace: float = 8.0) -> dict[str, int]:
        order = self.config.get("graph", {}).get("stop_order", DEFAULT_STOP_ORDER)
        names = [n for n in order if n in self.procs] + [n for n in self.procs if n not in order]
        codes = {}
        for name in names:
            proc = self.procs[name]
            for sig, wait in ((signal.SIGINT, grace), (signal.SIGTERM, 3.0), (signal.SIGKILL, 3.0)):
                if proc.poll() is not None:
                    break
                try:
                    os.killpg(proc.pid, sig)
                except ProcessLookupError:
                    break
                try:
                    proc.wait(timeout=wait)
                except subprocess.TimeoutExpired:
                    self.log(f"[graph] {name} did not stop on {signal.Signals(sig).name}")
            codes[name] = proc.wait()
        for thread in self._threads:
            thread.join(timeout=1.0)
        self._tmp.cleanup()
        return codes


def run(config_path: Path, overrides: dict | None = None, log=print) -> int:
    config = load_config(config_path, overrides)
    check_parameters(config)
    bags = name_bags(config)
    env = node_environment()
    log(f"[graph] DDS discovery: {env['ROS_AUTOMATIC_DISCOVERY_RANGE']}"
        + (" (this machine only; ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET for several hosts)"
           if env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST" else ""))
    graph = Graph(config, log)
    stop = threading.Event()
    previous = {sig: signal.signal(sig, lambda *_: stop.set()) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        graph.start()
        reason = graph.wait(stop)
        log(f"[graph] shutting down: {reason}")
    finally:
        codes = graph.shutdown()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    log("[graph] stopped: " + ", ".join(f"{n} rc={c}" for n, c in codes.items()))
    for bag in bags:
        remove_if_nothing_simulated(bag, log)
    if CONFIG_ERROR_EXIT in codes.values():
        return CONFIG_ERROR_EXIT  # a node refused its configuration: as the node itself says
    return 0 if all(c in (0, -signal.SIGINT, 130) for c in codes.values()) else 1


def parse_overrides(items: list[str]) -> dict:
    """node.param=value (value parsed as YAML) -> {node: {param: value}}."""
    out: dict = {}
    for item in items:
        key, sep, value = item.partition("=")
        node, dot, param = key.partition(".")
        if not sep or not dot:
            raise ConfigError(f"override {item!r} is not node.param=value")
        try:
            out.setdefault(node, {})[param] = yaml.safe_load(value)
        except yaml.YAMLError as err:
            problem = getattr(err, "problem", None) or str(err).splitlines()[0]
            raise ConfigError(f"override {item!r}: the value {value!r} is not YAML ({problem})") from None
    return out


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    config_arg = None
    if "--ros-args" in argv:  # ros2 run ... --ros-args -p config:=file.yaml
        ros_args = argv[argv.index("--ros-args") + 1:]
        argv = argv[:argv.index("--ros-args")]
        for i, arg in enumerate(ros_args):
            if arg == "-p" and i + 1 < len(ros_args) and ros_args[i + 1].startswith("config:="):
                config_arg = ros_args[i + 1].split(":=", 1)[1]
    parser = argparse.ArgumentParser(prog="graph", description="Bring the regolith graph up from a YAML file.")
    parser.add_argument("config", nargs="?", help="graph YAML (default: the installed config/graph.yaml)")
    parser.add_argument("--set", action="append", default=[], metavar="NODE.PARAM=VALUE",
                        help="override a node parameter (repeatable)")
    args = parser.parse_args(argv)
    path = args.config or config_arg
    if path is None:
        from ament_index_python.packages import get_package_share_directory
        path = Path(get_package_share_directory("regolith_bringup")) / "config" / "graph.yaml"
    try:
        return run(Path(path), parse_overrides(args.set))
    except ConfigError as err:
        print(f"[graph] {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
