"""The simulator's and the depth camera's typed configs (regolith_sim.nodes.parameters) default to
what the cores default to: they repeat the values so that the launcher's light import of the rules
needs no Warp or MuJoCo (tests/test_node_configs.py holds them equal to the yaml and the nodes)."""

from __future__ import annotations

import dataclasses

from regolith_ros.parameters import config_values
from regolith_sim.granular import GranularConfig
from regolith_sim.nodes.parameters import DEPTH_CAMERA, SIMULATOR, DepthCameraConfig, SimulatorConfig
from regolith_sim.render import RendererConfig, default_cameras
from regolith_sim.simulation import SimConfig
from regolith_sim.task import TaskConfig


def test_simulator_defaults_are_the_cores():
    c = SimulatorConfig()
    assert (c.substeps, c.iterations) == (GranularConfig.substeps, GranularConfig.iterations)
    assert c.physics_rate_hz == SimConfig.physics_rate_hz
    assert c.episode_duration == TaskConfig.episode_duration
    assert c.particle_term_interval == TaskConfig.particle_term_interval
    assert c.randomize_material == TaskConfig.randomize_material


def test_depth_camera_defaults_are_the_renderers_and_the_default_cameras():
    c = DepthCameraConfig()
    renderer = RendererConfig()
    assert (c.particle_radius, c.pedestal_height, c.pedestal_half_width) == (
        renderer.particle_radius, renderer.pedestal_height, renderer.pedestal_half_width)
    assert (c.draw_arm, c.pedestal) == (renderer.arm, renderer.pedestal)
    assert dataclasses.asdict(c.noise) == {k: getattr(renderer.noise, k) for k in dataclasses.asdict(c.noise)}
    cameras = default_cameras(c.width, c.height)
    assert c.cameras == tuple(cam.name for cam in cameras)
    for cam in cameras:
        params = getattr(c, cam.name)
        assert dataclasses.asdict(params) == {k: getattr(cam, k) for k in dataclasses.asdict(params)}


def test_every_parameter_has_a_rule_that_takes_its_default():
    for config, rules in ((SimulatorConfig(), SIMULATOR), (DepthCameraConfig(), DEPTH_CAMERA)):
        values = config_values(config)
        assert rules.validate(values) == values
