"""Every node configured the same way: a typed config (dataclasses), config/<node>.yaml in its package,
and the parameters the node declares equal to both, names and defaults.

NODE_CONFIGS is the registry: one entry per node, (yaml file, node name in it, its config dataclasses,
a function that builds the node in this process). A node of another package is added with one line
(and its yaml); the test below runs over all of them."""

from __future__ import annotations

import types
from pathlib import Path
from unittest import mock

import pytest
import rclpy
import yaml

from regolith_ros.parameters import COMMON, config_values, flatten

REPO = Path(__file__).resolve().parents[1]


def _controller():
    from regolith_osc_controller.config import ControllerConfig
    from regolith_osc_controller.nodes.controller import ControllerNode
    from regolith_osc_controller.nodes.parameters import ControllerNodeConfig
    return ControllerNode, (ControllerConfig, ControllerNodeConfig)


def _policy():
    from regolith_policy.nodes.parameters import PolicyNodeConfig
    from regolith_policy.nodes.policy import PolicyNode
    return PolicyNode, (PolicyNodeConfig,)


def _simulator():
    from regolith_sim.nodes import simulator
    from regolith_sim.nodes.parameters import SimulatorConfig

    def build():  # without its task (piles, MuJoCo): every parameter is declared before it
        stand_in = types.SimpleNamespace(physics_per_control=5, dt_control=0.02)
        with mock.patch.object(simulator, "ExcavationTask", lambda *args, **kwargs: stand_in):
            return simulator.SimulatorNode()
    return build, (SimulatorConfig,)


def _depth_camera():
    from regolith_sim.nodes import depth_camera
    from regolith_sim.nodes.parameters import DepthCameraConfig

    class Renderer:  # no Warp: the node's parameters are what is checked
        device = "cpu"

        def __init__(self, config, num_envs):
            self.cameras = config.cameras

        def render(self, *args):
            pass

    def build():
        with mock.patch.object(depth_camera, "DepthRenderer", Renderer):
            node = depth_camera.DepthCameraNode()
        node.stop()  # its render thread
        return node
    return build, (DepthCameraConfig,)


def _recorder():
    from regolith_bringup.nodes.parameters import RecorderConfig
    from regolith_bringup.nodes.recorder import RecorderNode
    return RecorderNode, (RecorderConfig,)


def _foxglove_bridge():
    from regolith_bringup.nodes import foxglove_bridge
    from regolith_bringup.nodes.parameters import FoxgloveBridgeConfig

    def build():  # without its WebSocket server (no port taken): the parameters come before it
        with mock.patch.object(foxglove_bridge, "LiveServer", mock.MagicMock()):
            return foxglove_bridge.FoxgloveBridgeNode()
    return build, (FoxgloveBridgeConfig,)


NODE_CONFIGS = {  # node -> (its yaml, the node's name in it, () -> (node class, config dataclasses))
    "controller": ("regolith_osc_controller/config/controller.yaml", "controller", _controller),
    "policy": ("regolith_policy/config/policy.yaml", "policy", _policy),
    "simulator": ("regolith_sim/config/simulator.yaml", "simulator", _simulator),
    "depth_camera": ("regolith_sim/config/depth_camera.yaml", "depth_camera", _depth_camera),
    "recorder": ("ros2_ws/src/regolith_bringup/config/recorder.yaml", "/**", _recorder),  # any node name
    "foxglove_bridge": ("ros2_ws/src/regolith_bringup/config/foxglove_bridge.yaml", "/**", _foxglove_bridge),
}


@pytest.mark.parametrize("node", sorted(NODE_CONFIGS))
def test_declared_parameters_equal_the_config_and_the_yaml(node):
    path, name, load = NODE_CONFIGS[node]
    node_class, configs = load()
    documented = flatten(yaml.safe_load((REPO / path).read_text())[name]["ros__parameters"])
    defaults = {}
    for config in configs:
        values = config_values(config())
        assert not set(values) & set(defaults), f"{config.__name__} repeats a parameter"
        defaults.update(values)
    assert documented == defaults, f"{path} differs from {[c.__name__ for c in configs]}"

    rclpy.init()
    try:
        instance = node_class()
        try:
            declared = {n: p.value for n, p in instance._parameters.items() if n not in COMMON}
            read_only = [n for n in declared if not instance.describe_parameter(n).read_only]
        finally:
            instance.destroy_node()
    finally:
        rclpy.shutdown()
    assert declared == defaults
    assert not read_only, f"{node} declares writable parameters: {read_only}"
