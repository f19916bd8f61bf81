"""Throttled log lines that cost nothing while they are throttled.

rclpy's ``throttle_duration_sec`` identifies its caller with ``inspect`` (source file names, real
paths) on every call, logged or not: about 170 us here (``bench/bench_logs.py``).  Once a loop's
input goes stale, such a call comes every tick, just when the loop is late.  :class:`Throttled`
decides first, per line, on the monotonic clock, and calls the logger only for a line it logs.
"""

from __future__ import annotations

import time
from typing import Any

#: How often the same line may be logged, s.
THROTTLE = 2.0


class Throttled:
    """A logger's lines, each at most once per ``period_s`` (the first one at once), keyed by the caller."""

    def __init__(self, logger: Any, period_s: float = THROTTLE) -> None:
        self._logger = logger
        self._period_ns = round(period_s * 1e9)
        self._last: dict[str, int] = {}

    def __call__(self, level: str, key: str, text: str) -> bool:
        """Log ``text`` at ``level`` (``'info'``, ``'warning'``, ``'error'``) unless ``key`` did within the period."""
        now = time.monotonic_ns()
        last = self._last.get(key)
        if last is not None and now - last < self._period_ns:
            return False
        self._last[key] = now
        # one call site per level: rclpy keys a logger's severity by its caller, and refuses a change
        if level == 'error':
            self._logger.error(text)
        elif level == 'warning':
            self._logger.warning(text)
        else:
            self._logger.info(text)
        return True
