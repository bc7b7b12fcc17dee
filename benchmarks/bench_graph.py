#!/usr/bin/env python3
"""The graph's overhead: physics steps per second of the same episode in-process and over topics.

In-process: regolith_policy.env.ExcavationEnv (simulator + controller in one Python process) driven
by the scripted agent. Over topics: `ros2 run regolith_bringup graph` with the default config in
lockstep (simulator, controller, policy as separate processes; then also with the depth camera and
the recorder: the full default graph). Same particles, solver settings, tool, terrain and seed.
The figure per variant is physics steps per wall second of the episode itself (start-up and pile
settling excluded; the simulator logs the episode's start and end).

This VM's speed drifts by 20-30% over minutes (the same in-process episode ran at 69-93 steps/s on
one day), more than the overhead being measured, so the variants run in interleaved rounds (the
order rotating each round) and the ratios are of the medians over rounds; every round's figures are
written too.

Each node's CPU (user + system from /proc, its C++ DDS threads included) over the episode is written
too, as cores and as milliseconds per physics step: the latter is what a node costs whatever else
the machine runs. --baseline DIR adds the full graph of another checkout (set up with
scripts/setup.sh, e.g. the main branch's) as a further variant of the same rounds: an A/B of a change;
--foxglove adds the full graph served live (graph.foxglove) to one Foxglove client reading every channel.

    python benchmarks/bench_graph.py [--rounds 3] [--duration 5] [--particles 3000] [--foxglove] [--baseline DIR]

Writes benchmarks/results/graph_cpu.json.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import re
import socket
import subprocess
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
GRAPH = ROOT / "ros2_ws/src/regolith_bringup/config/graph.yaml"
STAMP = re.compile(r"\[INFO\] \[(\d+\.\d+)\] \[simulator\]: (episode 1: |episode 1 done)")


def graph_tool() -> str:
    """The tool the default graph mounts, so both sides dig with the same one."""
    import yaml
    return str(yaml.safe_load(GRAPH.read_text())["nodes"]["simulator"]["parameters"].get("tool", ""))


def in_process(duration: float, particles: int, iterations: int) -> float:
    from regolith_policy.agents import ScriptedAgent
    from regolith_policy.env import EnvConfig, ExcavationEnv
    from regolith_sim.granular import GranularConfig
    from regolith_sim.simulation import SimConfig
    from regolith_sim.task import TaskConfig

    env = ExcavationEnv(EnvConfig(sim=SimConfig(granular=GranularConfig(particles_per_env=particles,
                                                                       iterations=iterations)),
                                  task=TaskConfig(terrain_pool=(0,), episode_duration=duration), seed=0,
                                  tool=graph_tool()))
    env.reset()
    agent = ScriptedAgent()
    steps = int(round(duration * env.config.task.control_rate_hz))
    start = time.perf_counter()
    for _ in range(steps):
        env.step(agent.act(env.agent_observation(0))[None])
    wall = time.perf_counter() - start
    return steps * env.task.physics_per_control / wall


def node_cpu_seconds(root_pid: int) -> dict[str, float]:
    """CPU seconds (user + system) so far of each graph node among root_pid's descendants, keyed by
    the node name the launcher gives it (`-r __node:=<name>`)."""
    tick = os.sysconf("SC_CLK_TCK")
    procs = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                args = (entry / "cmdline").read_bytes().split(b"\0")
                fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            procs[int(entry.name)] = (int(fields[1]), args, (int(fields[11]) + int(fields[12])) / tick)
    children: dict[int, list[int]] = {}
    for pid, (ppid, _, _) in procs.items():
        children.setdefault(ppid, []).append(pid)
    out: dict[str, float] = {}
    todo = list(children.get(root_pid, []))
    while todo:
        pid = todo.pop()
        todo += children.get(pid, [])
        _, args, seconds = procs[pid]
        names = [a[len(b"__node:="):].decode() for a in args if a.startswith(b"__node:=")]
        if names:
            out[names[0]] = out.get(names[0], 0.0) + seconds
    return out


class FoxgloveClient(threading.Thread):
    """One Foxglove client of the graph's bridge that subscribes to every channel as it is
    advertised and reads everything (what a person watching the graph costs it)."""

    def __init__(self, port: int):
        super().__init__(daemon=True)
        self.port, self.done, self.messages = port, threading.Event(), 0

    def run(self) -> None:
        from websockets.exceptions import ConnectionClosed
        from websockets.sync.client import connect
        while not self.done.is_set():
            try:
                ws = connect(f"ws://127.0.0.1:{self.port}", subprotocols=["foxglove.sdk.v1"], max_size=None)
                break
            except OSError:
                time.sleep(0.2)
        else:
            return
        subscribed: set[int] = set()
        try:
            with ws:
                while not self.done.is_set():
                    try:
                        frame = ws.recv(timeout=0.2)
                    except TimeoutError:
                        continue
                    if isinstance(frame, bytes):
                        self.messages += 1
                        continue
                    op = json.loads(frame)
                    if op.get("op") == "advertise":
                        new = [c["id"] for c in op["channels"] if c["id"] not in subscribed]
                        subscribed.update(new)
                        ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": c, "channelId": c}
                                                                                  for c in new]}))
        except ConnectionClosed:  # the graph ended
            pass


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def over_topics(duration: float, particles: int, iterations: int, full: bool, domain: int,
                root: Path | None = None, foxglove: bool = False) -> tuple[float, dict]:
    """Steps per wall second of the episode, and each node's CPU use over it (cores). root: another
    checkout (set up with scripts/setup.sh) whose graph runs instead, its env.sh sourced over ours.
    foxglove: the full graph served live (graph.foxglove) to one client that reads every channel."""
    sets = {"simulator.particles": particles, "simulator.iterations": iterations,
            "simulator.episode_duration": duration, "simulator.seed": 0,
            "recorder.output": f"/tmp/bench_graph_{domain}"}
    if not full:
        sets.update({"depth_camera.enabled": "false", "recorder.enabled": "false"})
    client = None
    if foxglove:
        port = free_port()
        sets.update({"graph.foxglove": "true", "foxglove_bridge.port": port})
        client = FoxgloveClient(port)
        client.start()
    graph = GRAPH if root is None else root / GRAPH.relative_to(ROOT)
    cmd = ["ros2", "run", "regolith_bringup", "graph", str(graph)]
    for key, value in sets.items():
        cmd += ["--set", f"{key}={value}"]
    if root is not None:
        cmd = ["bash", "-c", f'source "{root}/env.sh" && exec "$@"', "bash", *cmd]
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    lines, marks, cpu = [], {}, {}
    for line in proc.stdout:  # the launcher prefixes and forwards every node's output as it comes
        lines.append(line)
        found = STAMP.search(line)
        if found:
            marks[found.group(2).strip()] = float(found.group(1))
            cpu[found.group(2).strip()] = node_cpu_seconds(proc.pid)
    proc.wait(timeout=1800)
    if client is not None:
        client.done.set()
        client.join(timeout=5)
        if not client.messages:
            raise RuntimeError("the Foxglove client got no message from the graph's bridge")
        print(f"            the Foxglove client read {client.messages} messages")
    out = "".join(lines)
    if "episode 1:" not in marks or "episode 1 done" not in marks:
        raise RuntimeError("the graph did not finish its episode:\n" + out[-3000:])
    steps = int(round(duration * 250))
    subprocess.run(["rm", "-rf", f"/tmp/bench_graph_{domain}"])
    wall = marks["episode 1 done"] - marks["episode 1:"]
    start, end = cpu["episode 1:"], cpu["episode 1 done"]
    cores = {name: round((end[name] - start.get(name, 0.0)) / wall, 3) for name in sorted(end)}
    return steps / wall, cores


def cpu_model() -> str:
    for line in Path("/proc/cpuinfo").read_text().splitlines() if Path("/proc/cpuinfo").exists() else []:
        if line.startswith("model name"):
            return line.split(":", 1)[1].strip()
    return platform.processor() or platform.machine()


def commit(root: Path = ROOT) -> str:
    out = subprocess.run(["git", "-C", str(root), "rev-parse", "--short", "HEAD"], capture_output=True, text=True)
    dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
                           capture_output=True, text=True).stdout.strip()
    return out.stdout.strip() + ("+dirty" if dirty else "") if out.returncode == 0 else "unknown"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rounds", type=int, default=3, help="interleaved rounds of the three variants")
    parser.add_argument("--duration", type=float, default=5.0, help="episode length, sim s")
    parser.add_argument("--particles", type=int, default=3000)
    parser.add_argument("--iterations", type=int, default=2)
    parser.add_argument("--out", type=Path, default=ROOT / "benchmarks/results/graph_cpu.json")
    parser.add_argument("--domain", type=int, default=int(os.environ.get("ROS_DOMAIN_ID") or 71),
                        help="ROS_DOMAIN_ID of the graphs (one after the other; default: the shell's, else 71)")
    parser.add_argument("--foxglove", action="store_true",
                        help="a fourth variant: the full graph served to one Foxglove client (graph.foxglove)")
    parser.add_argument("--baseline", type=Path, default=None,
                        help="another checkout (e.g. the main branch's) whose full graph runs as a fourth variant")
    args = parser.parse_args()
    if args.rounds < 1:
        parser.error("--rounds must be at least 1")
    domain = args.domain
    over_topics(1.0, args.particles, args.iterations, False, domain)  # warm: pile and SDF caches, kernels
    variants = {"in_process": lambda: (in_process(args.duration, args.particles, args.iterations), None),
                "graph_core": lambda: over_topics(args.duration, args.particles, args.iterations, False, domain),
                "graph_full": lambda: over_topics(args.duration, args.particles, args.iterations, True, domain)}
    if args.foxglove:  # the full graph watched live: what one Foxglove client costs it
        variants["graph_full_foxglove"] = lambda: over_topics(args.duration, args.particles, args.iterations, True,
                                                              domain, foxglove=True)
    if args.baseline is not None:  # the same full graph from another checkout: an A/B in the same rounds
        variants["graph_full_baseline"] = lambda: over_topics(args.duration, args.particles, args.iterations, True,
                                                              domain, args.baseline.resolve())
    names = list(variants)
    rounds: list[dict] = []
    load = [os.getloadavg()[0]]  # other work on the machine: the figures' noise
    for r in range(args.rounds):
        figures, cpu = {}, {}
        for name in names[r % len(names):] + names[:r % len(names)]:  # rotate the order: no variant always runs first
            figures[name], cores = variants[name]()
            print(f"round {r + 1} {name:11s} {figures[name]:7.1f} physics steps/s "
                  f"(real-time factor {figures[name] / 250:.3f})", flush=True)
            if cores is not None:
                cpu[name] = cores
                print("            CPU over the episode (cores): "
                      + ", ".join(f"{k} {v:.2f}" for k, v in cores.items()))
        load.append(os.getloadavg()[0])
        # CPU per physics step: what a node costs whatever else the machine runs (cores / steps per s)
        per_step = {v: {n: round(1e3 * c / figures[v], 3) for n, c in cores.items()} for v, cores in cpu.items()}
        rounds.append({"steps_per_s": figures, "node_cpu_cores_during_episode": cpu,
                       "node_cpu_ms_per_step": per_step,
                       "ratio_to_in_process": {k: figures[k] / figures["in_process"] for k in names[1:]}})
    median = {k: float(np.median([r["steps_per_s"][k] for r in rounds])) for k in names}
    ratios = {k: median[k] / median["in_process"] for k in names[1:]}
    spread = {k: [round(min(r["steps_per_s"][k] for r in rounds), 1),
                  round(max(r["steps_per_s"][k] for r in rounds), 1)]
              for k in names}
    cpu_ms = {v: {n: round(float(np.median([r["node_cpu_ms_per_step"][v][n] for r in rounds])), 3)
                  for n in rounds[0]["node_cpu_ms_per_step"][v]} for v in names[1:]}
    for v in names[1:]:
        print(f"median CPU per physics step, {v} (ms): " + ", ".join(f"{n} {x:.2f}" for n, x in cpu_ms[v].items()))
    print("median steps/s: "
          + ", ".join(f"{k} {v:.1f} (range {spread[k][0]}-{spread[k][1]})" for k, v in median.items()))
    print("graph / in-process (medians): " + ", ".join(f"{k} {v:.2f}" for k, v in ratios.items()))
    args.out.write_text(json.dumps({
        "benchmark": "graph overhead", "date": datetime.date.today().isoformat(), "host": platform.node(),
        "cpu": cpu_model(), "cores": os.cpu_count(), "commit": commit(),
        "load_average_1min": [round(x, 2) for x in load], "duration_sim_s": args.duration,
        "particles": args.particles, "iterations": args.iterations, "rounds": args.rounds,
        "baseline": None if args.baseline is None else {"root": str(args.baseline.resolve()),
                                                        "commit": commit(args.baseline.resolve())},
        "steps_per_s_median": median, "steps_per_s_range": spread, "ratio_to_in_process": ratios,
        "node_cpu_ms_per_step_median": cpu_ms,
        "per_round": rounds,
        "note": "core = simulator + controller + policy; full = + depth camera (5 Hz) + recorder; ratios are "
                "of the medians over interleaved rounds; node CPU (user + system, C++ DDS threads included, "
                "from /proc) per physics step over the episode"}, indent=2))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
