"""The simulator's and the depth camera's parameter rules (SIMULATOR, DEPTH_CAMERA) and the
formats of a tool and a terrain (`tool`, `terrain`: the simulator's and the trainer's). The mechanism
(rules, NodeRules, declare, init) is regolith_ros.parameters'.

The tables: SIMULATOR and DEPTH_CAMERA here, CONTROLLER in regolith_osc_controller.nodes.parameters,
POLICY and TRAINER in regolith_policy.nodes.parameters, RECORDER in regolith_bringup.nodes.parameters
(each beside its nodes, so that no package depends on one that depends on it); the launcher's NODES
maps (package, executable) to them. Light on purpose (no simulator, renderer or torch imports).
"""

from __future__ import annotations

import dataclasses
import re

from regolith_contract.panda import FLANGE_LINK, JOINT_NAMES
from regolith_ros.parameters import (
    Check,
    Choice,
    Flag,
    Items,
    NodeRules,
    Number,
    count,
    declare,
    device,
    frame,
    identifiers,
    joint_names,
    name,
    non_negative,
    positive,
    vector3,
)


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


@dataclasses.dataclass(frozen=True)
class SimulatorConfig:
    """The simulator node's parameters, one per field (config/simulator.yaml lists the same names and
    defaults; the node's docstring says what they do). The particle and task defaults are
    GranularConfig's and TaskConfig's (not imported here: Warp, MuJoCo; a test keeps them equal)."""

    mode: str = "lockstep"  # lockstep | free_running
    real_time_factor: float = 1.0  # free_running: sim s per wall s
    command_timeout: float = 2.0  # lockstep: wall s to wait for an effort command, then a safe hold
    hold_damping: float = 5.0  # Nm s/rad of the safe hold (at most half a joint's inertia a step)
    # free_running: how old (sim s, and wall s since it came) an effort command may be to be applied;
    # 25 physics steps: well past a loaded machine's answer times, a short drift on the last torque
    effort_timeout: float = 0.1
    physics_rate_hz: float = 250.0
    robot_compensates_gravity: bool = True  # as a real Franka: effort commands exclude g(q)
    joint_names: tuple[str, ...] = JOINT_NAMES
    frame_id: str = "world"
    flange_frame: str = FLANGE_LINK
    episodes: int = 0  # 0: until stopped
    seed: int = 0  # episode e gets episode_seed(seed, 0, e); < 0: a fresh one per episode
    tool: str = ""
    terrain: str = ""
    terrain_pool: tuple[int, ...] = (0, 1, 2, 3)
    flat_terrain: bool = False
    randomize_material: bool = True
    episode_duration: float = 15.0
    particle_term_interval: float = 2.0
    particles: int = 3000
    substeps: int = 4
    iterations: int = 4
    device: str = "cpu"
    pointcloud_rate: float = 50.0  # Hz of sim time
    metrics_rate: float = 1.0  # Hz of sim time
    # lockstep's start-up: wait (wall s) for a controller, for this many joint_states readers (the
    # launcher counts the enabled nodes that listen, recorder included, so that none misses the first
    # state), for the recorder on every topic, for an osc_command writer; then let an episode's
    # latched messages arrive before its first state
    wait_for_controller: float = 30.0
    wait_for_subscribers: int = 1
    wait_for_recorder: bool = False
    recorder_node: str = "recorder"
    wait_for_policy: bool = False
    episode_start_delay: float = 0.3

@dataclasses.dataclass(frozen=True)
class CameraParameters:
    """One camera's `<name>.*` parameters (regolith_sim.render.CameraConfig's, less the size and the
    name); 0 for fx, fy, cx, cy derives them from fov_deg and the image centre."""

    position: tuple[float, ...] = (1.05, 0.0, 0.6)  # m, world
    look_at: tuple[float, ...] = (0.5, 0.0, 0.05)  # m, world point on the optical axis
    up: tuple[float, ...] = (0.0, 0.0, 1.0)
    fov_deg: float = 60.0  # horizontal
    near: float = 0.05  # m of z-depth: closer reads -inf
    far: float = 3.0  # m of z-depth: farther reads +inf
    fx: float = 0.0
    fy: float = 0.0
    cx: float = 0.0
    cy: float = 0.0


@dataclasses.dataclass(frozen=True)
class NoiseParameters:
    depth_coefficient: float = 0.0  # 1/m: sigma = k z^2 (a RealSense D4xx is about 0.002-0.005)
    dropout: float = 0.0  # probability of NaN per pixel with a return
    seed: int = 0


@dataclasses.dataclass(frozen=True)
class DepthCameraConfig:
    """The depth camera node's parameters (config/depth_camera.yaml; nested fields are the dotted
    names, noise.dropout, front.position). `front` and `side` are regolith_sim.render.default_cameras()
    (not imported here: Warp; a test keeps them equal); a camera of another name in `cameras`
    declares its own `<name>.*` parameters and must set position and look_at."""

    cameras: tuple[str, ...] = ("front", "side")  # a camera_<name>/depth/{image_raw,camera_info} pair each
    width: int = 128  # pixels, shared by all cameras
    height: int = 128
    rate: float = 50.0  # Hz of sim time: a frame per joint state crossing k / rate; 0: every state
    cloud_wait: float = 0.0  # wall s a frame may wait for its cloud (lockstep)
    resend_period: float = 1.0  # wall s without a joint state before the newest frame goes again; 0: never
    joint_names: tuple[str, ...] = JOINT_NAMES
    world_frame: str = "world"  # of regolith/points and terrain
    flange_frame: str = FLANGE_LINK  # of tool/geometry
    particle_radius: float = 0.004  # m
    draw_arm: bool = True
    pedestal: bool = True  # the box under the base, ground to z = 0
    pedestal_height: float = 0.15
    pedestal_half_width: float = 0.12
    device: str = ""  # Warp device; "": Warp's default
    noise: NoiseParameters = NoiseParameters()
    front: CameraParameters = CameraParameters()
    side: CameraParameters = CameraParameters(position=(0.5, -0.8, 0.45), look_at=(0.53, 0.0, 0.12))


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


def declare_cameras(node, config: DepthCameraConfig) -> dict[str, CameraParameters]:
    """Each camera of config.cameras by name: the config's (front, side) or, for another name, its own
    `<name>.*` parameters, declared on node here (position and look_at required, no default)."""
    from rcl_interfaces.msg import ParameterDescriptor

    cameras = {}
    for camera in config.cameras:
        params = getattr(config, camera, None)
        if not isinstance(params, CameraParameters):
            values = {}
            for f in dataclasses.fields(CameraParameters):
                key = f"{camera}.{f.name}"
                if f.name in ("position", "look_at"):  # any type: the rule checks it ([1, 0, 0.5] for floats)
                    value = node.declare_parameter(key, None, ParameterDescriptor(dynamic_typing=True,
                                                                                  read_only=True)).value
                    if value is None:
                        raise ValueError(f"camera {camera!r} is not a default camera: set {key}")
                    values[f.name] = tuple(DEPTH_CAMERA.value(key, value))
                else:
                    default = getattr(CameraParameters(), f.name)
                    value = declare(node, key, list(default) if isinstance(default, tuple) else default, DEPTH_CAMERA)
                    values[f.name] = tuple(value) if isinstance(default, tuple) else value
            params = CameraParameters(**values)
        cameras[camera] = params
    return cameras
