"""The controller node's logic without ROS: which joint state is answered when and with what, what a
command, a new episode or a mounted tool changes (the protocol of docs/interfaces.md, the lockstep
decisions LockstepGate's).

A new episode is announced (new_episode: the simulator's /episode, or whoever starts one on
hardware). Until the first announcement a mounted tool starts one, as where no /episode ever comes;
after it, a tool only brings its payload. Time going back (a restarted simulator, a replay) resets
the controller whatever else came.

Inputs are plain records of what the node reads (StateIn, CommandIn, a tool's payload); the answers go
out, in order, through the three callables it is given: effort(stamp, tau, status), pose(stamp, p, R)
and log(level, text, key): a message with a key is throttled per key (1 s), as the
node's messages were per call site. `stamp` is the message's own, given back unchanged; times are the
stamps' integer nanoseconds, `clock` the wall clock (monotonic s) of the lockstep waits.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any, Callable, Sequence

import numpy as np

from regolith_osc_controller.config import ConfigError, ControllerConfig
from regolith_osc_controller.lockstep import LockstepGate, Verdict
from regolith_osc_controller.osc import CommandError, Controller, StateError, Status
from regolith_osc_controller.state import JointOrder, PoseHistory

MAX_QUEUED_STATES = 50  # lockstep: more states than this behind a waiting one and it is answered anyway


@dataclasses.dataclass
class StateIn:
    """A joint state: its stamp (as given) and ns, joint names, positions and velocities."""

    stamp: Any
    t_ns: int
    names: Sequence[str]
    position: Sequence[float]
    velocity: Sequence[float]


@dataclasses.dataclass
class CommandIn:
    """A command: Controller.set_command's mode, displacement, kp and zeta (`target`), or why its
    message gives none (`error`: a CommandError is counted by its reason, anything else as internal)."""

    t_ns: int
    target: dict | None
    error: Exception | None = None


class ControllerSession:
    def __init__(self, config: ControllerConfig, node_config, effort: Callable, pose: Callable, log: Callable,
                 clock: Callable[[], float] = time.monotonic, max_queued: int = MAX_QUEUED_STATES):
        nc = node_config
        self.config, self.controller = config, Controller(config)
        self.gate = LockstepGate(nc.command_lockstep, int(round(1e9 / nc.command_rate_hz)), nc.command_wait_timeout,
                                 nc.command_resend_period, max_queued)
        self._effort, self._pose, self._log, self._clock = effort, pose, log, clock
        self.tool_name = ""
        self.announced = False  # an episode was announced: tools no longer start episodes
        self._joints = JointOrder(config.joint_names)
        self._poses = PoseHistory.for_config(config)  # a command applies to the pose at its stamp
        self.last_state_stamp = None
        self.last_state_ns: int | None = None
        self.states = self.bad_states = self.accepted_commands = self.rejected_commands = self.resets = 0

    # ------------------------------------------------------------------------------ joint states
    def joint_state(self, state: StateIn) -> None:
        self.states += 1
        if self.gate.pending is not None:  # lockstep: later states wait behind a held one, in order
            if self.gate.queue(state):
                self._release_pending()
            return
        self._handle_state(state)

    def _release_pending(self) -> None:
        """Answer the waiting state, then the states queued behind it (which may wait again)."""
        pending = self.gate.release()
        if pending is not None:
            self._answer(pending.state, pending.q, pending.qd)
        while (state := self.gate.next_queued()) is not None:
            self._handle_state(state)

    def _handle_state(self, state: StateIn) -> None:
        t_ns = state.t_ns
        if self.last_state_ns is not None and t_ns < self.last_state_ns:
            self.gate.time_went_back(t_ns)
        if self.gate.waits_for_command(t_ns):
            try:
                q, qd = self._joints.vectors(state.names, state.position, state.velocity)
                self._send_pose(state.stamp, t_ns, *self.controller.model.tcp_pose(q))  # the policy acts on it
                early = self.gate.hold(state, t_ns, q, qd, self._clock())
                if early is not None:
                    self.command(early)  # applies it and answers the held state
                return
            except StateError:
                pass  # answered at once below, with a safe torque
        self._answer(state)

    def timer(self) -> None:
        """Lockstep: call every gate.timer_period wall seconds (resends the waiting state's pose, or
        answers it without its command once it waited too long)."""
        resend, timed_out = self.gate.tick(self._clock())
        pending = self.gate.pending
        if resend:
            p, R = self._poses.get(pending.t_ns, self.controller.model.tcp_pose(pending.q))
            self._send_pose(pending.state.stamp, pending.t_ns, p, R)
            self._log("info", f"no command yet for t={pending.t_ns * 1e-9:.3f} s: ee_pose sent again "
                              f"(resent so far: {self.gate.resent})", "resend")
        if timed_out:
            self._log("warn", f"no command for t={pending.t_ns * 1e-9:.3f} s within {self.gate.wait_timeout} s "
                              f"(missed: {self.gate.missed}); answering with the current target", "missed")
            self._release_pending()

    def _answer(self, state: StateIn, q=None, qd=None) -> None:
        tau = None
        try:
            if q is None:
                q, qd = self._joints.vectors(state.names, state.position, state.velocity)
            t_ns = state.t_ns
            if self.last_state_ns is not None and t_ns < self.last_state_ns:
                self.resets += 1
                self._log("warn", f"joint state time went back from {self.last_state_ns * 1e-9:.3f} s to "
                                  f"{t_ns * 1e-9:.3f} s (new episode?): controller reset, holding the new pose")
                self.controller.reset()
                self._poses.clear()
            tau = self.controller.compute(q, qd, t_ns * 1e-9)
            self.last_state_ns, self.last_state_stamp = t_ns, state.stamp
            if t_ns not in self._poses:  # (lockstep: sent before the command came)
                self._send_pose(state.stamp, t_ns, *self.controller.tcp_pose)
        except StateError as err:
            self.bad_states += 1
            self._log("warn", f"unusable joint state #{self.bad_states}: {err}; answering with a safe torque",
                      "bad_state")
        except Exception as err:  # noqa: BLE001 - a bug must not stop the answers the robot waits for
            self.bad_states += 1
            self._log("error", f"controller step failed: {type(err).__name__}: {err}", "step_failed")
        if tau is None:
            tau = self.controller.safe_torque()
        self._effort(state.stamp, tau, self.controller.status)

    def _send_pose(self, stamp, t_ns: int, p: np.ndarray, R: np.ndarray) -> None:
        self._poses.put(t_ns, p, R)
        self._pose(stamp, p, R)

    # ------------------------------------------------------------------------------ episodes, tool, commands
    def new_episode(self, start_ns: int, label: str = "") -> None:
        """An episode announced to start at start_ns (its first state's stamp); label names it in the log."""
        first = not self.announced
        self.announced = True
        if not (first and self.gate.episode_stamp_ns == start_ns):  # (else its tool, read first, started it)
            self._start_episode(start_ns)
        self._log("info", f"{label or 'an episode'} starts at t={start_ns * 1e-9:.3f} s: a fresh controller")

    def _start_episode(self, start_ns: int) -> None:
        """A fresh controller (the mounted tool's payload) from start_ns on. In lockstep a command
        stamped before start_ns answers the previous episode and is dropped, and that episode's states
        still waiting are answered (stop torque, HOLD_TIMEOUT) by the previous controller: neither may
        prime the fresh one."""
        previous, self.controller = self.controller, Controller(self.config)
        self.gate.episode_started(start_ns)
        self._poses.clear()
        if self.gate.pending is not None and self.gate.is_stale(self.gate.pending.t_ns):
            self._effort(self.gate.release().state.stamp, previous.stop_torque(), Status.HOLD_TIMEOUT)
            while (state := self.gate.next_queued()) is not None:
                if self.gate.is_stale(state.t_ns):
                    self._effort(state.stamp, previous.stop_torque(), Status.HOLD_TIMEOUT)
                else:
                    self._handle_state(state)

    def mount_tool(self, name: str, stamp_ns: int, payload) -> None:
        """A tool: its payload (mass, com, 3x3 inertia; or the exception that made it unusable)
        replaces the configured one; the TCP stays tcp_offset. Until an episode is announced it starts
        a new episode at its stamp; after, it applies at once if no state of the current episode was
        answered yet (the simulator sends an episode's tool right after its /episode), else from the
        next episode on (a controller is never rebuilt mid-episode)."""
        try:
            if isinstance(payload, Exception):
                raise payload
            config = self.config.with_payload(*payload)
            config.validate()
        except (ValueError, ConfigError) as err:
            self._log("error", f"ignoring unusable tool geometry {name!r}: {err}")
            return
        self.config, self.tool_name = config, name
        text = f"tool {name!r} mounted: TCP {np.round(config.tcp_offset, 4).tolist()} m, payload {payload[0]:.3f} kg"
        if not self.announced:
            self._start_episode(stamp_ns)
            self._log("info", f"{text} (a new episode)")
        elif self.controller.time is None:
            self.controller = Controller(config)
            self._log("info", text)
        else:
            self._log("info", f"{text}, from the next episode on")

    def command(self, cmd: CommandIn) -> None:
        t_ns = cmd.t_ns
        verdict = self.gate.classify(t_ns, cmd, self.last_state_ns)
        if verdict is Verdict.STALE:
            self._log("info", f"command for t={t_ns * 1e-9:.3f} s dropped: it answers the episode before the one "
                              f"that started at t={self.gate.episode_stamp_ns * 1e-9:.3f} s (stale so far: "
                              f"{self.gate.stale})", "stale")
            return
        if verdict is not Verdict.APPLY:  # a duplicate (applied already) or early (kept for its state)
            return
        ctl = self.controller
        if self.gate.is_pending(t_ns) and ctl.time is None:
            # lockstep, first state of an episode: the command is relative to that (held) state
            ctl.compute(self.gate.pending.q, self.gate.pending.qd, t_ns * 1e-9)
        try:
            if isinstance(cmd.error, CommandError):
                raise ctl.reject(cmd.error.reason, str(cmd.error))
            if cmd.error is not None:
                raise cmd.error
            ctl.set_command(**cmd.target, stamp=t_ns * 1e-9, reference=self._poses.get(t_ns))
            self.accepted_commands += 1
        except CommandError as err:
            self.rejected_commands += 1
            self._log("warn", f"rejected command #{self.rejected_commands} ({err.reason}): {err}; holding the last "
                              f"valid target with safe gains (rejections so far: {dict(ctl.rejections)})", "rejected")
        except Exception as err:  # noqa: BLE001 - garbage must never take the controller down
            self.rejected_commands += 1
            ctl.reject("internal", str(err))
            self._log("error", f"command handling failed: {type(err).__name__}: {err}", "internal")
        if self.gate.applied(t_ns):  # lockstep: the state it answers (valid or not) waits for it
            self._release_pending()

    def summary(self) -> str:
        ctl, gate = self.controller, self.gate
        return (f"{self.states} joint states ({self.bad_states} unusable), {self.accepted_commands} commands "
                f"accepted, {self.rejected_commands} rejected {dict(ctl.rejections)}, {self.resets} resets, "
                f"{ctl.numerical_faults} numerical faults, {ctl.velocity_guard_steps} steps joint-velocity guarded, "
                f"{gate.missed} commands missed in lockstep ({gate.resent} ee_poses resent, {gate.duplicates} "
                f"duplicate commands ignored, {gate.stale} stale dropped)")
