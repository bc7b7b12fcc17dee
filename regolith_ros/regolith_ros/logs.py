"""A node's log for its ROS-free core: log(level, text, key=None) with level info, warn or error.

A message with a key is throttled per key (once a throttle_s at most), as rclpy throttles per call
site; the core's messages all come through here, so each severity has its own call site below
(rclpy raises ValueError when one call site's severity changes)."""

from __future__ import annotations

import time
from typing import Callable


class NodeLog:
    def __init__(self, logger, throttle_s: float = 1.0, clock: Callable[[], float] = time.monotonic):
        self.logger, self.throttle_s, self.clock = logger, float(throttle_s), clock
        self._logged: dict[str, float] = {}  # key -> when last logged

    def __call__(self, level: str, text: str, key: str | None = None) -> None:
        if key is not None:
            now = self.clock()
            if key in self._logged and now - self._logged[key] < self.throttle_s:
                return
            self._logged[key] = now
        if level == "info":
            self.logger.info(text)
        elif level == "warn":
            self.logger.warn(text)
        elif level == "error":
            self.logger.error(text)
        else:
            raise ValueError(f"unknown log level {level!r}: info, warn or error")
