"""The policy node's stamp matcher: which joint state, tool pose and depth images make one observation
(no ROS: stamps are integer nanoseconds, the messages opaque).

With `exact_ticks` (the lockstep simulator) the policy acts on every joint state stamped on a control
tick (a multiple of period_ns), once the ee_pose of the same stamp (and, for a visual agent, every
camera's image of that stamp) has arrived. Without it (hardware, arbitrary stamps) it acts on the
first joint state at or after each tick, with each camera's newest image not newer than the state.
A tick acted on drops every older state and pose still waiting. The commands sent for the latest
ticks are kept: an ee_pose repeated for one of them (the controller asking again) is answered with the
same command, never a new action.
"""

from __future__ import annotations

import collections
from typing import Any


class StampMatcher:
    def __init__(self, period_ns: int, exact_ticks: bool = True, image_keys=(), images_kept: int = 16,
                 sent_kept: int = 8):
        self.period_ns = int(period_ns)
        self.exact_ticks = bool(exact_ticks)
        self.images_kept, self.sent_kept = int(images_kept), int(sent_kept)
        self._next_tick_ns: int | None = None
        self._states: dict[int, Any] = {}
        self._poses: dict[int, Any] = {}
        self._images: dict[str, collections.OrderedDict] = {key: collections.OrderedDict() for key in image_keys}
        self._sent: collections.OrderedDict[int, Any] = collections.OrderedDict()

    def is_tick(self, t_ns: int) -> bool:
        if self.exact_ticks:
            return t_ns % self.period_ns == 0
        return self._next_tick_ns is None or t_ns >= self._next_tick_ns

    # ------------------------------------------------------------------------------ inputs
    def add_state(self, t_ns: int, state) -> bool:
        """A joint state; True if it is a tick's (then try take(t_ns))."""
        if not self.is_tick(t_ns):
            return False
        self._states[t_ns] = state
        return True

    def add_pose(self, t_ns: int, pose) -> bool:
        """An ee_pose; True if it is a tick's not yet answered (then try take(t_ns)). A pose of a tick
        answered already: sent_for(t_ns) is the command to send again."""
        if t_ns in self._sent or not self.is_tick(t_ns):
            return False
        self._poses[t_ns] = pose
        return True

    def add_image(self, key: str, t_ns: int, image) -> list[int]:
        """A camera's (encoded) image; returns the waiting states' stamps, oldest first, to try again."""
        images = self._images[key]
        images[t_ns] = image
        while len(images) > self.images_kept:
            images.popitem(last=False)
        return sorted(self._states)

    def sent_for(self, t_ns: int):
        """The command sent for the tick at t_ns, if it is one of the latest: for a repeated ee_pose."""
        return self._sent.get(t_ns)

    # ------------------------------------------------------------------------------ matching
    def _depth_for(self, t_ns: int) -> dict | None:
        out = {}
        for key, images in self._images.items():
            if self.exact_ticks:
                image = images.get(t_ns)
            else:
                older = [s for s in images if s <= t_ns]
                image = images[max(older)] if older else None
            if image is None:
                return None
            out[key] = image
        return out

    def take(self, t_ns: int):
        """(state, pose, depth) of the tick at t_ns once all have arrived, else None. Taking it drops
        the older states and poses (and moves the next tick on, without exact_ticks). depth is None
        for an agent without depth inputs, else {key: image}."""
        if t_ns not in self._states or t_ns not in self._poses:
            return None
        depth = self._depth_for(t_ns) if self._images else None
        if self._images and depth is None:
            return None  # waits for the camera images of this state
        state, pose = self._states.pop(t_ns), self._poses.pop(t_ns)
        if not self.exact_ticks:
            self._next_tick_ns = t_ns + self.period_ns
        for old in [k for k in self._states if k < t_ns]:
            del self._states[old]
        for old in [k for k in self._poses if k < t_ns]:
            del self._poses[old]
        return state, pose, depth

    def sent(self, t_ns: int, command) -> None:
        """The command that answered the tick at t_ns (kept for repeated poses, the newest sent_kept)."""
        self._sent[t_ns] = command
        while len(self._sent) > self.sent_kept:
            self._sent.popitem(last=False)

    def new_episode(self, start_ns: int | None = None) -> None:
        """An episode starting at start_ns: the commands sent for its stamps or later are another run's
        (a restarted simulator reuses stamps) and are forgotten; older ones still answer a repeated
        pose of the previous episode. None: all are forgotten."""
        for t in [t for t in self._sent if start_ns is None or t >= start_ns]:
            del self._sent[t]
