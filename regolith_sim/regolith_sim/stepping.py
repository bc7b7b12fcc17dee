"""The simulator node's stepping thread without ROS: the session stepped by the commands' book.

Each physics step: under the simulation lock (a reset request takes it too), the state stamped t
goes out and the step begins (the particles' half needs no torques: it runs while the controller
answers this state, Warp's kernels releasing the GIL, hiding the round trip); outside the lock the
command answering t is awaited (regolith_sim.effort_commands); under the lock again, unless a reset
came meanwhile (then it starts over from the new episode's state), the arms' half, what is due after
it (regolith_sim.session.StepOutputs), and the next episode's start. Free running paces the steps at
`period` wall s each (sim dt / real_time_factor), with no burst to catch up after falling behind.

The node is the `io` (Robot): it publishes, and turns a command_for's Transition into log and status.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Protocol

import numpy as np

from regolith_sim.session import SimulationSession, StepOutputs, StepProfile


class Robot(Protocol):
    """What the stepping thread asks of the node."""

    def publish_state(self) -> int: ...  # the state now; its stamp (ns)

    def command_for(self, t_ns: int, generation: int) -> np.ndarray | None: ...  # None: a reset came

    def publish_outputs(self, out: StepOutputs) -> None: ...

    def start_episode(self, seed: int, tool: str, terrain: str) -> dict: ...  # session's and its messages


def run_steps(io: Robot, session: SimulationSession, commands, lock: threading.RLock, stopped: Callable[[], bool],
              profile: StepProfile, tool: str = "", terrain: str = "", period: float | None = None,
              perf: Callable[[], float] = time.perf_counter, wall: Callable[[], float] = time.monotonic,
              sleep: Callable[[float], None] = time.sleep, cpu: Callable[[], float] = time.thread_time) -> None:
    """Steps until stopped() or the last episode is done (first starting one unless a reset did);
    `commands`: the EffortCommands whose generation tells of resets; `period`: free running's pace."""
    with lock:
        if not session.episode_info:  # a reset request may have started the first episode already
            io.start_episode(session.auto_seed(), tool, terrain)
    next_wall = wall()
    while not stopped():
        with lock:
            generation = commands.generation
            began = perf()
            t_ns = io.publish_state()
            tick = session.loop.at_control_tick
            published, cpu_began = perf(), cpu()
            session.loop.begin_physics_step()
            stepped = perf()
            particles_cpu = cpu() - cpu_began  # (below its wall time: waits for the GIL or a core)
        tau = io.command_for(t_ns, generation)
        answered = perf()
        profile.add(tick, began, published, stepped, answered, particles_cpu)
        with lock:
            if tau is None or generation != commands.generation:
                continue  # a reset came in between: start over from the new episode's state
            out = session.step(tau)
            io.publish_outputs(out)
            if out.next_seed is not None:
                io.start_episode(out.next_seed, tool, terrain)
        profile.outputs(perf() - answered)
        if out.finished:
            return
        if period is not None:
            next_wall += period
            delay = next_wall - wall()
            if delay > 0:
                sleep(delay)
            else:
                next_wall = wall()  # fell behind: no burst to catch up
