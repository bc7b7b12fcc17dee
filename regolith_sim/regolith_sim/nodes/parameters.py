"""The simulator's and the depth camera's parameter rules (SIMULATOR, DEPTH_CAMERA) and the
formats of a tool and a terrain (`tool`, `terrain`: the simulator's and the trainer's). The mechanism
(rules, NodeRules, declare, init) is regolith_ros.parameters', re-exported here for the nodes that
import it from this module.

The tables: SIMULATOR and DEPTH_CAMERA here, CONTROLLER in regolith_osc_controller.nodes.parameters,
POLICY and TRAINER in regolith_policy.nodes.parameters, RECORDER in regolith_bringup.nodes.recorder
(each beside its nodes, so that no package depends on one that depends on it); the launcher's NODES
maps (package, executable) to them. Light on purpose (no simulator, renderer or torch imports).
"""

from __future__ import annotations

import re

from regolith_ros.parameters import (COMMON, Check, Choice, Disallowed, Flag, Items, NodeRules,  # noqa: F401
                                     Number, ParameterError, Text, anything, config_values, count,
                                     declare, declare_config, device, finite, flatten, frame, identifiers,
                                     init, integer, joint_names, message, name, new_directory, non_negative,
                                     positive, regex, show, vector3)


def _tool_spec(value):
    if not isinstance(value, str):
        raise ValueError("not a string")
    spec = value.strip()
    if spec in ("", "specialist"):
        return value
    if spec.startswith("seed:"):
        if not spec[5:].isdigit():
            raise ValueError(f"{value!r} has no integer seed")
        return value
    from regolith_sim.procedural.heldout import HELDOUT_NAMES  # the names, no tool is generated
    if spec not in HELDOUT_NAMES:
        raise ValueError("known names: " + ", ".join(HELDOUT_NAMES))
    return value


tool = Check(_tool_spec, "'' (a tool drawn per episode), 'specialist', 'seed:<n>' or a held-out tool's name")


def _terrain_spec(value):
    if not isinstance(value, str) or not (value in ("", "flat") or re.fullmatch(r"seed:\d+", value)):
        raise ValueError("")
    return value


terrain = Check(_terrain_spec, "'' (drawn from terrain_pool), 'flat' or 'seed:<n>' with n >= 0")


CONTROL_RATE_HZ = 50.0  # regolith_sim.task.TaskConfig.control_rate_hz (not imported: it pulls in MuJoCo)

SIMULATOR = NodeRules("simulator", {
    "mode": Choice("lockstep", "free_running"),
    "real_time_factor": positive,
    "command_timeout": positive,
    "hold_damping": non_negative,
    "effort_timeout": positive,
    "joint_names": joint_names,
    "frame_id": frame,
    "flange_frame": frame,
    "episodes": Number(0, integer=True, note="0: until stopped"),
    "seed": Number(integer=True, note="< 0: a fresh one per episode"),
    "tool": tool,
    "terrain": terrain,
    "pointcloud_rate": positive,
    "wait_for_controller": non_negative,
    "wait_for_subscribers": count,
    "wait_for_recorder": Flag(),
    "recorder_node": name,
    "wait_for_policy": Flag(),
    "episode_start_delay": non_negative,
    "metrics_rate": positive,
    "particles": Number(1, 100_000_000, integer=True),
    "substeps": Number(1, 1000, integer=True),
    "iterations": Number(1, 1000, integer=True),
    "device": device,
    "episode_duration": Number(1.0 / CONTROL_RATE_HZ, note="seconds, at least one control step"),
    "terrain_pool": Items(count, min_length=1, what="a list of at least one terrain seed (integers >= 0)"),
    "flat_terrain": Flag(),
    "randomize_material": Flag(),
    "particle_term_interval": positive,
    "physics_rate_hz": Number(0.0, low_open=True, multiple_of=CONTROL_RATE_HZ, note="Hz"),
    "robot_compensates_gravity": Flag(),
})

DEPTH_CAMERA = NodeRules("depth_camera", {
    "joint_names": joint_names,
    "world_frame": frame,
    "flange_frame": frame,
    "rate": Number(0.0, note="Hz of sim time; 0: every joint state"),
    "cloud_wait": Number(0.0, note="wall seconds"),
    "resend_period": Number(0.0, note="wall seconds; 0: never"),
    "width": Number(1, 8192, integer=True),
    "height": Number(1, 8192, integer=True),
    "noise.depth_coefficient": Number(0.0, 1.0),
    "noise.dropout": Number(0.0, 1.0),
    "noise.seed": count,
    "cameras": identifiers,
    "particle_radius": positive,
    "draw_arm": Flag(),
    "pedestal": Flag(),
    "pedestal_height": positive,
    "pedestal_half_width": positive,
    "device": device,
}, patterns={
    "*.position": vector3, "*.look_at": vector3, "*.up": vector3,
    "*.fov_deg": Number(0.0, 179.0, low_open=True, high_open=True),
    "*.near": positive, "*.far": positive,
    "*.fx": Number(0.0, note="0: from fov_deg"), "*.fy": Number(0.0, note="0: from fov_deg"),
    "*.cx": Number(0.0, note="0: the image centre"), "*.cy": Number(0.0, note="0: the image centre"),
})
