"""The policy node's acting on a tick, without ROS: the agent's observation (an episode's first one
marked and the agent reset there: new_episode), its action as the controller's command, and the hold
of a non-finite action (docs/interfaces.md).

The node gives each tick's readings (joint state and tool pose as arrays: regolith_policy.nodes.messages)
and gets the command to publish back; log(level, text, key=None) as regolith_ros.logs.NodeLog's.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import numpy as np

from regolith_contract.actions import ACTION_DIM, ActionScales, Mode, action_to_command
from regolith_contract.rotations import matrix_quaternion, rotvec_to_quaternion
from regolith_osc_controller.config import ControllerConfig
from regolith_policy.interface import AgentObservation, NonFiniteAction, finite_action

HOLD = ControllerConfig()  # the controller's hold gains and displacement limit, for a held tick


class Reading(NamedTuple):
    """A tick's joint state (policy's joint order) and tool pose (the controller's ee_pose)."""

    q: np.ndarray
    qd: np.ndarray
    tau: np.ndarray
    tcp: np.ndarray
    rotation: np.ndarray


class Target(NamedTuple):
    """An OscCommand's contents: displacement (translation, quaternion xyzw), gains, and the action
    (None: a hold, which no policy made)."""

    translation: np.ndarray
    xyzw: tuple
    stiffness: np.ndarray | None
    damping_ratio: np.ndarray | None
    action: np.ndarray | None


def hold_target(held: tuple[np.ndarray, np.ndarray], now: tuple[np.ndarray, np.ndarray], scales: ActionScales
                ) -> Target:
    """Back to the held pose (tcp, R) from the pose now: the controller's hold gains within the scales'
    ranges, the displacement within 0.9 of the controller's max_translation."""
    (tcp0, R0), (tcp, R) = held, now
    back = tcp0 - tcp
    back *= min(1.0, 0.9 * HOLD.max_translation / max(float(np.linalg.norm(back)), 1e-12))
    return Target(back, matrix_quaternion(R0 @ R.T), np.clip(HOLD.hold_stiffness, scales.kp_min, scales.kp_max),
                  np.clip(HOLD.hold_damping_ratio, scales.zeta_min, scales.zeta_max), None)


class Acting:
    def __init__(self, agent, mode: Mode, scales: ActionScales, log: Callable):
        self.agent, self.mode, self.scales, self._log = agent, mode, scales, log
        self.action_dim = ACTION_DIM[mode]
        self.episode_start_ns: int | None = None  # the running episode's (None: times count from each tick)
        self.announced = False  # an episode was announced: tools no longer start episodes
        self._next_start: int | None = None  # an episode's start not yet acted on
        self._first = True  # the next tick at or after _next_start (any without one) begins an episode
        self.actions = self.skipped = 0
        self.refused = 0  # non-finite actions, held instead
        self._refusing: tuple | None = None  # since when (stamp ns), the pose held, refusals before

    def new_episode(self, start_ns: int, announced: bool = True) -> bool:
        """An episode starting at start_ns: announced (the simulator's /episode), or a newly mounted
        tool's stamp while none has been announced (hardware, where no /episode may come). It begins
        at the first usable tick at or after start_ns (in lockstep the state stamped start_ns): there
        the agent is reset and the observation is_first; a late state of the previous episode before
        it is still that episode's. False: not taken (a tool, once episodes are announced)."""
        if self.announced and not announced:
            return False
        self.announced = self.announced or announced
        self._next_start, self._first = int(start_ns), True
        return True

    def act(self, t: int, reading: Reading | Exception, depth: dict | None, tool: dict) -> Target | None:
        """The command answering the tick at t, or None (no action: an unusable reading, logged).
        reading: the tick's, or the ValueError that made it unusable; tool: mouth_direction,
        tool_center_point and tool_vertices (regolith_policy.nodes.messages.tool_description)."""
        try:
            if isinstance(reading, Exception):
                raise reading
            first = self._first and (self._next_start is None or t >= self._next_start)
            if first and self._next_start is not None:  # (without one, the agent is fresh: the node's first tick)
                self.episode_start_ns, self._next_start = self._next_start, None
                self._refusing = None  # (a hold of the last episode's pose means nothing in this one)
                self.agent.reset()
            self._first = self._first and not first
            start = self.episode_start_ns if self.episode_start_ns is not None else t
            obs = AgentObservation(time=(t - start) * 1e-9, q=reading.q, qd=reading.qd, tau=reading.tau,
                                   tcp=reading.tcp, rotation=reading.rotation, is_first=first,
                                   mouth_direction=tool["mouth_direction"], tool_center_point=tool["tool_center_point"],
                                   tool_vertices=tool["tool_vertices"], stamp_ns=t)
            obs.depth = depth
            now = (reading.tcp.copy(), reading.rotation.copy())  # as read, whatever the agent does with obs
            action = finite_action(self.agent.act(obs), self.action_dim)
            command = action_to_command(action, self.scales, self.mode)
        except NonFiniteAction as err:
            return self._hold(t, now, err)
        except (ValueError, KeyError) as err:
            self.skipped += 1
            self._log("warn", f"no action at t={t * 1e-9:.3f} s: {err}", "no_action")
            return None
        if self._refusing is not None:
            since, _, before = self._refusing
            self._log("info", f"the agent acts again at t={t * 1e-9:.3f} s, after {self.refused - before} "
                              f"non-finite actions held since t={since * 1e-9:.3f} s")
            self._refusing = None
        self.actions += 1
        return Target(command.translation, rotvec_to_quaternion(command.rotation), command.stiffness,
                      command.damping_ratio, action)

    def _hold(self, t: int, now: tuple, err: NonFiniteAction) -> Target:
        """A non-finite action is never published: the tick holds the pose of the first such tick, until
        the agent acts finitely again (a command, not silence: the lockstep controller would wait
        command_wait_timeout for every tick)."""
        if self._refusing is None:
            self._refusing = (t, now, self.refused)
            self._log("error", f"refusing the agent's action at t={t * 1e-9:.3f} s: {err}; not published, "
                               f"holding the tool's pose of t={t * 1e-9:.3f} s until it acts finitely again")
        self.refused += 1
        return hold_target(self._refusing[1], now, self.scales)
