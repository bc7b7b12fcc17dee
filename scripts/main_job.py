#!/usr/bin/env python3
"""The main job: one full excavation episode of the node graph, recorded, summarized.

Brings the default graph up (ros2 run regolith_bringup graph, config/graph.yaml: simulator,
controller, policy, depth camera, recorder), shows the episode's progress from /clock, and once the
simulator has finished the episode: prints the paper's metrics (excavated volume in litres, dust,
jerk), writes a plot of the episode (tool height, regolith force, commanded gains, reward over time)
and a few depth frames to the output folder, and prints where the bag is.

    ./run_episode.sh                           # everything defaults
    ./run_episode.sh --set simulator.tool=flat_shovel --set simulator.particles=8000
    ./run_episode.sh --out runs/mine
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_CONFIG = ROOT / "ros2_ws/src/regolith_bringup/config/graph.yaml"


def watch_progress(duration: float, stop: threading.Event, final: dict) -> None:
    """A small node of our own: a progress bar on sim time, and the episode's final metrics."""
    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from rosgraph_msgs.msg import Clock
    from tqdm import tqdm

    from regolith_msgs.msg import ExcavationMetrics

    rclpy.init(args=["--ros-args", "-r", "__node:=_main_job_progress"])
    node = rclpy.create_node("_main_job_progress")
    bar = tqdm(total=duration, unit="sim s", mininterval=1.0 if sys.stderr.isatty() else 10.0,
               bar_format="{l_bar}{bar}| {n:.2f}/{total:.1f} sim s [{elapsed}<{remaining}]")
    state = {"start": None, "t": 0.0}

    def on_clock(msg):
        t = msg.clock.sec + msg.clock.nanosec * 1e-9
        if state["start"] is None:
            state["start"] = t
        progress = min(t - state["start"], duration)
        bar.update(progress - state["t"])
        state["t"] = progress

    def on_metrics(msg):
        if msg.episode_done:
            final.update(volume=msg.excavated_volume, dust=msg.dust, dust_paper=msg.dust_paper,
                         volume_hard=msg.excavated_volume_hard, jerk=msg.jerk_mean_squared,
                         lifted=msg.particles_lifted, stabilized=msg.particles_stabilized,
                         particles=msg.particle_count)

    qos = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
    node.create_subscription(Clock, "/clock", on_clock, qos)
    node.create_subscription(ExcavationMetrics, "regolith/metrics", on_metrics, qos)
    while not stop.is_set() and rclpy.ok():
        rclpy.spin_once(node, timeout_sec=0.1)
    bar.close()
    node.destroy_node()
    rclpy.try_shutdown()


def get_message(type_name: str):
    """'pkg/msg/Type' -> the Python message class (what rosidl_runtime_py's get_message does)."""
    import importlib
    package, _, name = type_name.split("/")
    return getattr(importlib.import_module(f"{package}.msg"), name)


def summarize(bag: Path, out: Path) -> dict:
    """Read the bag back (our reader) and draw the episode."""
    import cv2
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from rclpy.serialization import deserialize_message

    from regolith_bringup.bag import BagReader

    series = {"ee": [], "wrench": [], "kp": [], "zeta": [], "reward": []}
    frames: dict[str, list] = {}
    counts: dict[str, int] = {}
    types = {}
    reader = BagReader(bag)
    if True:
        for record in reader.messages():
            counts[record.topic] = counts.get(record.topic, 0) + 1
            if record.topic not in ("/ee_pose", "/tool/wrench", "/osc_command", "/reward_terms") and \
                    not record.topic.endswith("/depth/image_raw"):
                continue
            cls = types.setdefault(record.type, get_message(record.type))
            msg = deserialize_message(record.data, cls)
            t = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
            if record.topic == "/ee_pose":
                series["ee"].append((t, msg.pose.position.z))
            elif record.topic == "/tool/wrench":
                f = msg.wrench.force
                series["wrench"].append((t, float(np.linalg.norm([f.x, f.y, f.z]))))
            elif record.topic == "/osc_command":
                series["kp"].append((t, *msg.stiffness))
                series["zeta"].append((t, *msg.damping_ratio))
            elif record.topic == "/reward_terms":
                series["reward"].append((t, msg.total))
            else:
                frames.setdefault(record.topic, []).append((t, msg))
    if not series["ee"]:
        return counts
    t0 = series["ee"][0][0]
    fig, axes = plt.subplots(4, 1, figsize=(10, 11), sharex=True)
    ee = np.array(series["ee"])
    axes[0].plot(ee[:, 0] - t0, ee[:, 1])
    axes[0].set_ylabel("tool centre height [m]")
    if series["wrench"]:
        w = np.array(series["wrench"])
        axes[1].plot(w[:, 0] - t0, w[:, 1], lw=0.6)
    axes[1].set_ylabel("regolith force on tool [N]")
    if series["kp"]:
        kp, zeta = np.array(series["kp"]), np.array(series["zeta"])
        for k, name in enumerate(["x", "y", "z", "rx", "ry", "rz"]):
            axes[2].plot(kp[:, 0] - t0, kp[:, k + 1], label=f"Kp {name}")
        axes[2].legend(ncol=6, fontsize=7)
        ax2 = axes[2].twinx()
        ax2.plot(zeta[:, 0] - t0, zeta[:, 1:].mean(axis=1), "k--", lw=0.8, label="mean zeta")
        ax2.set_ylabel("damping ratio")
    axes[2].set_ylabel("commanded stiffness")
    if series["reward"]:
        r = np.array(series["reward"])
        axes[3].plot(r[:, 0] - t0, r[:, 1])
    axes[3].set_ylabel("reward per step")
    axes[3].set_xlabel("episode time [s]")
    fig.suptitle(f"Excavation episode ({bag.name})")
    fig.tight_layout()
    fig.savefig(out / "episode.png", dpi=90)
    plt.close(fig)
    for topic, items in frames.items():
        name = topic.strip("/").split("/")[0]
        for k in np.linspace(0, len(items) - 1, min(4, len(items))).astype(int):
            t, msg = items[k]
            depth = np.frombuffer(bytes(msg.data), dtype=np.float32).reshape(msg.height, msg.width)
            finite = np.isfinite(depth)
            img = np.zeros(depth.shape, np.uint8)
            if finite.any():
                lo, hi = np.percentile(depth[finite], [1, 99])
                img[finite] = np.clip(255 * (hi - depth[finite]) / max(hi - lo, 1e-6), 0, 255).astype(np.uint8)
            color = cv2.applyColorMap(img, cv2.COLORMAP_TURBO)
            color[~finite] = 0
            color = cv2.resize(color, (256, 256), interpolation=cv2.INTER_NEAREST)
            cv2.imwrite(str(out / f"depth_{name}_{t - t0:05.2f}s.png"), color)
    return counts


def write_metrics(path: Path, final: dict, wall: float, duration: float, args) -> None:
    """The episode's metrics for scripts and comparisons between runs (written whole or not at
    all). A run repeats exactly on one machine but not across CPUs, hence the CPU's flags."""
    try:
        commit = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], capture_output=True,
                                text=True, timeout=10).stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        commit = None
    try:
        flags = next((line for line in open("/proc/cpuinfo") if line.startswith("flags")), "").split()
    except OSError:
        flags = []
    record = {"date": datetime.datetime.now().isoformat(timespec="seconds"), "commit": commit,
              "config": str(args.config), "set": args.set, "episode_s": duration, "wall_s": round(wall, 1),
              "excavated_volume_l": final["volume"], "stabilized_particles": final["stabilized"],
              "particles": final["particles"], "dust": final["dust"], "dust_paper": final["dust_paper"],
              "excavated_volume_hard_l": final["volume_hard"], "jerk_mean_squared": final["jerk"],
              "cpu": platform.processor() or platform.machine(), "cpu_avx512": "avx512f" in flags}
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(record, indent=2) + "\n")
    os.replace(tmp, path)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--config", type=Path, default=DEFAULT_CONFIG)
    parser.add_argument("--out", type=Path, help="output folder (default: runs/<date>_<time>)")
    parser.add_argument("--set", action="append", default=[], metavar="NODE.PARAM=VALUE")
    args = parser.parse_args()
    out = args.out or ROOT / "runs" / datetime.datetime.now().strftime("%Y%m%d_%H%M%S")
    out.mkdir(parents=True, exist_ok=True)
    bag = out / "bag"
    import yaml
    config = yaml.safe_load(args.config.read_text())
    duration = float(config["nodes"]["simulator"].get("parameters", {}).get("episode_duration", 15.0))
    for item in args.set:
        if item.startswith("simulator.episode_duration="):
            duration = float(item.split("=", 1)[1])
    # a private DDS domain unless the user chose one: the job must not meet other graphs
    env = dict(os.environ)
    env.setdefault("ROS_DOMAIN_ID", str(20 + os.getpid() % 70))
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    os.environ.update({k: env[k] for k in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE")})
    cmd = ["ros2", "run", "regolith_bringup", "graph", str(args.config), "--set", f"recorder.output={bag}", *sum(
        (["--set", s] for s in args.set), [])]
    print(f"[main] graph: {' '.join(cmd)}\n[main] log: {out / 'graph.log'}", flush=True)
    final: dict = {}
    stop = threading.Event()
    watcher = threading.Thread(target=watch_progress, args=(duration, stop, final), daemon=True)
    watcher.start()
    started = time.monotonic()
    with open(out / "graph.log", "wb") as log:
        graph = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env)
        try:
            rc = graph.wait()
        except KeyboardInterrupt:
            graph.send_signal(2)
            rc = graph.wait()
    stop.set()
    watcher.join(timeout=5)
    wall = time.monotonic() - started
    if rc != 0:
        print(f"[main] the graph exited with code {rc}; last lines of {out / 'graph.log'}:", file=sys.stderr)
        print("\n".join((out / "graph.log").read_text(errors="replace").splitlines()[-25:]), file=sys.stderr)
        return rc
    print(f"[main] episode finished in {wall:.1f} s wall time")
    if final:
        print(f"[main] excavated volume (SRB's soft count): {final['volume']:.4f} L (hard cut: "
              f"{final['volume_hard']:.4f} L, {final['stabilized']} of {final['particles']} particles lifted and at "
              f"rest)\n[main] dust (fraction faster than 0.01 m/s on the 2 s cache, summed over control steps): "
              f"{final['dust']:.3f} (the paper's 0.02 m/s at every step: {final['dust_paper']:.3f})\n"
              f"[main] motion jerk (mean squared, rad^2/s^6): {final['jerk']:.1f}")
        write_metrics(out / "metrics.json", final, wall, duration, args)
    else:
        print("[main] warning: no final metrics message was received", file=sys.stderr)
    if not bag.exists():
        print(f"[main] no bag at {bag}", file=sys.stderr)
        return 1
    counts = summarize(bag, out)
    print(f"[main] bag: {bag} ({sum(counts.values())} messages on {len(counts)} topics)")
    print(f"[main] plot and depth frames: {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
