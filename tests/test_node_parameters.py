"""Every node's parameters against its rules (regolith_sim.nodes.parameters): each parameter a node
declares has a rule that takes its default and refuses bad values with one line naming the parameter,
the value and what is allowed; the nodes exit with 2 on one, before they wait for anything; an integer
for a float parameter (YAML and `-p x:=10` write 10 for 10.0) is accepted.

The walk over the declared parameters builds the nodes in this process, the simulator without its
task, the depth camera up to its renderer (after its last declaration)."""

from __future__ import annotations

import importlib
import math
import subprocess
import sys
import time
import types

import pytest
import rclpy
from rclpy.context import Context
from rclpy.node import Node
from rclpy.parameter import Parameter
from test_controller_node import executable

from regolith_bringup.launcher import NODE_RULES
from regolith_osc_controller.nodes.parameters import config_field
from regolith_policy.nodes import parameters as policy_parameters
from regolith_ros import parameters as R
from regolith_sim.nodes import parameters as P


def table(package, exe):
    module, name = NODE_RULES[(package, exe)]
    return getattr(importlib.import_module(module), name)


@pytest.fixture
def context():
    ctx = Context()
    rclpy.init(context=ctx)
    yield ctx
    rclpy.shutdown(context=ctx)


# ------------------------------------------------------------------------------ the declared parameters

class _Stop(Exception):
    """Raised at a node's first heavy step: everything it declares comes before."""


def _stop(*_, **__):
    raise _Stop


def declared(monkeypatch, package, exe, args=()) -> dict:
    """name -> default of every parameter the node declares (given ROS arguments `args`)."""
    if exe == "simulator":
        from regolith_sim.nodes import simulator
        # no task (piles, MuJoCo): the rest of the node is built, whatever it declares after it
        monkeypatch.setattr(simulator, "ExcavationTask",
                            lambda *args, **kwargs: types.SimpleNamespace(physics_per_control=5, dt_control=0.02))
        cls = simulator.SimulatorNode
    elif exe == "depth_camera":
        from regolith_sim.nodes import depth_camera
        monkeypatch.setattr(depth_camera, "DepthRenderer", _stop)
        cls = depth_camera.DepthCameraNode
    elif exe == "controller":
        from regolith_osc_controller.nodes.controller import ControllerNode as cls
    elif exe == "foxglove_bridge":
        from regolith_bringup.nodes import foxglove_bridge
        monkeypatch.setattr(foxglove_bridge, "LiveServer", _stop)  # no WebSocket server: it comes after
        cls = foxglove_bridge.FoxgloveBridgeNode
    else:
        from regolith_policy.nodes.policy import PolicyNode as cls
    seen = {}
    original = Node.declare_parameter

    def record(self, name, value=None, descriptor=None, ignore_override=False):
        seen.setdefault(name, value)
        return original(self, name, value, descriptor, ignore_override)

    monkeypatch.setattr(Node, "declare_parameter", record)
    rclpy.init(args=["test", "--ros-args", *args] if args else None)
    try:
        cls().destroy_node()
    except _Stop:
        pass
    finally:
        rclpy.shutdown()
    monkeypatch.setattr(Node, "declare_parameter", original)
    return seen


NODE_KINDS = [("regolith_sim", "simulator"), ("regolith_sim", "depth_camera"),
              ("regolith_osc_controller", "controller"), ("regolith_policy", "policy"),
              ("regolith_bringup", "foxglove_bridge")]


def bad_values(rule, default) -> list:
    """Values the rule must refuse: of the wrong type always, then out of its range or choices."""
    if isinstance(default, bool):
        out = ["yes", 1]
    elif isinstance(default, int):
        out = ["many", True, 1.5]
    elif isinstance(default, float):
        out = ["fast", True, math.nan, math.inf]
    elif isinstance(default, str):
        out = [3, True, ["a"]]
    elif isinstance(default, (list, tuple)):
        fixed = not isinstance(rule, R.Items) or rule.length is not None  # ControllerConfig's are fixed too
        wrong = [object.__name__] * len(default) if default else [3]  # elements of the wrong type
        out = ["a list?", 3, wrong] + ([list(default[:-1])] if default and fixed else [])
        out += [[]] if isinstance(rule, R.Items) and rule.min_length else []
    else:
        out = []
    if isinstance(rule, R.Number):
        out += [rule.low if rule.low_open else rule.low - 1] if rule.low is not None else []
        out += [rule.high if rule.high_open else rule.high + 1] if rule.high is not None else []
        out += [rule.multiple_of * 1.5] if rule.multiple_of else []
    elif isinstance(rule, R.Choice):
        out += ["no_such_choice"]
    elif rule is P.tool:
        out += ["no_such_tool", "seed:xyz", "seed:-1"]
    elif rule is P.terrain:
        out += ["seed:xyz", "hill"]
    elif rule in (R.frame, R.name, R.device):
        out += ["two words"] + (["gpu"] if rule is R.device else [""])  # "" is the default device
    elif rule is R.joint_names:
        out += [["a"] * 7]  # not distinct
    elif rule is R.identifiers:
        out += [[], ["front", "front"], ["not-an-identifier"]]
    elif isinstance(rule, R.Items) and rule.length == 2:
        out += [[1.0, 2.0, 3.0]]
    elif isinstance(rule, R.Check) and rule.fn is policy_parameters._depth_range:
        out += [[1.5, 0.3], [-1.0, 2.0]]
    return out


@pytest.mark.parametrize("package, exe", NODE_KINDS, ids=[k[1] for k in NODE_KINDS])
def test_every_declared_parameter_has_a_rule_that_takes_its_default_and_refuses_bad_values(
        monkeypatch, package, exe):
    rules = table(package, exe)
    params = declared(monkeypatch, package, exe)
    if exe == "policy":  # the agent's own parameters are declared for that agent only
        params.update(declared(monkeypatch, package, exe, ["-p", "agent:=random"]))
    params = {n: v for n, v in params.items() if n not in R.COMMON}
    assert len(params) >= (7 if exe == "foxglove_bridge" else 10), params
    unruled = [n for n in params if rules.rule(n) is None]
    assert not unruled, f"{exe} declares parameters without a rule: {unruled}"
    for name, default in params.items():
        rule = rules.rule(name)
        if default is None:  # required, no default (a non-default camera's position)
            continue
        accepted = rules.value(name, default)
        assert accepted == (list(default) if isinstance(default, tuple) else default), name
        bad = bad_values(rule, default)
        assert bad, f"{exe}.{name}: no bad value to try"
        for value in bad:
            with pytest.raises(R.ParameterError) as info:
                rules.value(name, value)
            text = str(info.value)
            assert f"parameter {name!r} = {R.show(value)} is not allowed: " in text and "\n" not in text, text
    # and no rule for a parameter the node never declares (a stale or misspelt one)
    conditional = {"policy": {"pile_center", "pile_top", "cpu_low_precision", "seed", "checkpoint"}}.get(exe, set())
    stale = set(rules.rules) - set(params) - conditional
    assert not stale, f"{exe} has rules for parameters it does not declare: {sorted(stale)}"


def test_the_trainer_and_recorder_tables_cover_what_they_read(monkeypatch, tmp_path):
    from regolith_bringup.bag.writer import STORAGE_PRESETS
    from regolith_bringup.nodes.parameters import RECORDER, RecorderConfig
    from regolith_policy.nodes.trainer import DEFAULTS
    from regolith_ros.parameters import config_values
    trainer = table("regolith_policy", "trainer")
    assert set(DEFAULTS) <= set(trainer.rules)
    for name, default in DEFAULTS.items():
        assert trainer.value(name, default) == default, name
        for value in bad_values(trainer.rule(name), default):
            with pytest.raises(R.ParameterError, match=f"parameter '{name}'"):
                trainer.value(name, value)
    with pytest.raises(R.ParameterError, match="'logdir' = '' is not allowed: required"):
        trainer.validate({"preset": "debug"})
    with pytest.raises(R.ParameterError, match="'preset' = 'huge' .*unknown preset"):
        trainer.validate({"logdir": "x", "preset": "huge"})
    with pytest.raises(R.ParameterError, match="'config.run.no_such_key' = 3 .*unknown config key"):
        trainer.validate({"logdir": "x", "config": {"run": {"no_such_key": 3}}})
    assert trainer.validate({"logdir": "x", "config": {"run": {"train_ratio": 64}}})["config.run.train_ratio"] == 64
    assert RECORDER is table("regolith_bringup", "recorder")
    assert set(config_values(RecorderConfig())) == set(RECORDER.rules)
    for name, default in config_values(RecorderConfig()).items():
        assert RECORDER.value(name, default) == default, name
    assert RECORDER.rules["storage_preset_profile"].options == tuple(STORAGE_PRESETS)
    (tmp_path / "exists").mkdir()
    for name, value in [("output", "/proc/forbidden/bag"), ("output", str(tmp_path / "exists")),
                        ("regex", "(unclosed"), ("polling_interval", 0), ("custom_data", ["no_equals_sign"]),
                        ("flush_interval", 0.0), ("no_such_option", True)]:
        with pytest.raises(R.ParameterError, match=f"parameter '{name}'"):
            RECORDER.validate({name: value})
    assert RECORDER.validate({"output": str(tmp_path / "new" / "bag")}) and not (tmp_path / "new").exists()


def test_whole_node_checks(tmp_path):
    """What depends on several parameters: the controller's config as a whole, a dreamer policy's
    checkpoint."""
    controller, policy = table("regolith_osc_controller", "controller"), table("regolith_policy", "policy")
    controller.validate({"kp_min": [200.0] * 6})  # each alone is fine ...
    controller.validate({"kp_max": [150.0] * 6})
    with pytest.raises(R.ParameterError, match="together: need 0 < kp_min <= kp_max"):  # ... not both
        controller.validate({"kp_min": [200.0] * 6, "kp_max": [150.0] * 6})
    with pytest.raises(R.ParameterError, match="'checkpoint' = '/nowhere.safetensors' .*existing checkpoint"):
        policy.validate({"agent": "dreamer", "checkpoint": "/nowhere.safetensors"})
    (tmp_path / "policy.safetensors").write_bytes(b"")
    policy.validate({"agent": "dreamer", "checkpoint": str(tmp_path / "policy.safetensors")})
    assert config_field("mode").allowed.startswith("what")


def test_the_checks_need_no_heavy_imports():
    """The launcher checks a whole graph before starting anything: the tables must not pull in the
    simulator, the renderer or torch."""
    script = ("import importlib, sys\n"
              "from regolith_bringup.launcher import NODE_RULES\n"
              "from regolith_ros.parameters import ParameterError\n"
              "for m, n in NODE_RULES.values():\n"
              "    try: getattr(importlib.import_module(m), n).validate({'logdir': 'x'} if n == 'TRAINER' else {})\n"
              "    except ParameterError as e: print(e)\n"
              "print([m for m in ('rclpy', 'mujoco', 'warp', 'torch', 'pinocchio', 'regolith_sim.simulation')"
              " if m in sys.modules])")
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and out.stdout == "[]\n", out.stdout + out.stderr


# ------------------------------------------------------------------------------ declare()

@pytest.fixture
def node(context):
    overrides = [Parameter("rate", value=10), Parameter("name", value="x"), Parameter("flag", value=True),
                 Parameter("bad_rate", value="fast"), Parameter("bool_rate", value=True),
                 Parameter("label", value="three"), Parameter("particles", value=0),
                 Parameter("pointcloud_rate", value=0), Parameter("tool", value="no_such_tool"),
                 Parameter("metrics_rate", value=2)]
    n = rclpy.create_node("params_under_test", context=context, parameter_overrides=overrides)
    yield n
    n.destroy_node()


def test_declare_coerces_integers_for_floats_and_names_bad_parameters(node):
    value = declare_value = R.declare(node, "rate", 2.5)
    assert declare_value == 10.0 and isinstance(value, float)
    assert R.declare(node, "unset", 2.5) == 2.5
    assert R.declare(node, "name", "default") == "x" and R.declare(node, "flag", False) is True
    with pytest.raises(ValueError, match="'bad_rate' = 'fast' is not allowed: must be a number"):
        R.declare(node, "bad_rate", 1.0)
    with pytest.raises(ValueError, match="'bool_rate' = True is not allowed: must be a number"):
        R.declare(node, "bool_rate", 1.0)
    with pytest.raises(ValueError, match="'label'"):  # an integer parameter does not take a string
        R.declare(node, "label", 3)


def test_declare_checks_by_the_nodes_rules(node):
    sim = P.SIMULATOR
    # the rule decides, whatever type the override has (dynamic typing): one line, never rclpy's
    with pytest.raises(R.ParameterError, match=r"'particles' = 0 is not allowed: must be an integer >= 1"):
        R.declare(node, "particles", 3000, sim)
    with pytest.raises(R.ParameterError, match=r"'pointcloud_rate' = 0 is not allowed: must be a finite number > 0"):
        R.declare(node, "pointcloud_rate", 50.0, sim)
    with pytest.raises(R.ParameterError, match=r"'tool' = 'no_such_tool' is not allowed: .*flat_shovel"):
        R.declare(node, "tool", "", sim)
    assert R.declare(node, "metrics_rate", 1.0, sim) == 2.0
    with pytest.raises(ValueError, match="declares parameter 'unruled', which has no rule"):
        R.declare(node, "unruled", 1.0, sim)


def test_init_reports_a_missing_or_broken_params_file_in_one_line(tmp_path):
    with pytest.raises(ValueError, match=r"^--params-file /nowhere/p.yaml: no such file$"):
        R.init(["x", "--ros-args", "--params-file", "/nowhere/p.yaml"], context=Context())
    broken = tmp_path / "p.yaml"
    broken.write_text("simulator: {ros__parameters: {particles: [1, 2}}\n")
    with pytest.raises(ValueError, match="not a readable YAML file") as info:
        R.init(["x", "--ros-args", "--params-file", str(broken)], context=Context())
    assert "\n" not in str(info.value)


# ------------------------------------------------------------------------------ real processes

def start(package, exe, *params, env):
    cmd = [sys.executable, executable(package, exe), "--ros-args"]
    for p in params:
        cmd += ["--params-file", p[len("@"):]] if p.startswith("@") else ["-p", p]
    return subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


# each node once, side by side: every one must exit with 2 and one line naming the parameter
PROCESS_CASES = [
    ("regolith_sim", "simulator", "episode_duration:=fast", "'episode_duration' = 'fast'"),
    # the 30 s wait for a controller used to come first: now the tool is refused at declaration
    ("regolith_sim", "simulator", "tool:=no_such_tool", "'tool' = 'no_such_tool'"),
    ("regolith_sim", "depth_camera", "front.fov_deg:=180", "'front.fov_deg' = 180"),
    ("regolith_osc_controller", "controller", "command_rate_hz:=0.0", "'command_rate_hz' = 0.0"),
    # a renamed parameter is refused, not ignored (ROS drops what nobody declares)
    ("regolith_osc_controller", "controller", "control_rate_hz:=250.0",
     "'control_rate_hz' = 250.0 is not allowed: controller's 'control_rate_hz' was renamed 'physics_rate_hz'"),
    ("regolith_osc_controller", "controller", "@/nowhere/controller.yaml", "--params-file /nowhere/controller.yaml"),
    ("regolith_policy", "policy", "pile_top:=high", "'pile_top' = 'high'"),
    ("regolith_bringup", "recorder", "output:=/proc/forbidden/bag", "'output' = '/proc/forbidden/bag'"),
]


def test_nodes_refuse_bad_parameters_with_exit_2_and_one_line(ros_env):
    started = time.monotonic()
    procs = [(case, start(*case[:3], env=ros_env)) for case in PROCESS_CASES]
    for (_package, exe, param, expected), proc in procs:
        out, _ = proc.communicate(timeout=120)
        assert proc.returncode == 2, (exe, param, out)
        assert expected in out and "Traceback" not in out, (exe, param, out)
        lines = [line for line in out.splitlines() if expected in line]
        assert len(lines) == 1 and ("invalid parameters" in lines[0] or "cannot start" in lines[0]), out
    assert time.monotonic() - started < 60  # none waited for a graph (the simulator's wait is 30 s)


def test_controller_takes_an_integer_for_a_float_parameter(ros_env, processes):
    proc = processes.start([sys.executable, executable("regolith_osc_controller", "controller"), "--ros-args",
                            "-p", "command_rate_hz:=50", "-p", "command_wait_timeout:=3"], name="controller",
                           env=ros_env)
    processes.wait_for_output(proc, "controller ready", timeout=60)
    assert proc.poll() is None
