"""The one warning throttle every node uses (no rclpy, so it is unit-tested without ROS).

Warnings about bad input are rate-limited per kind of fault, so a burst of one fault is one
line per period while a burst of different faults still names each.
"""
from __future__ import annotations

import re
import time
from collections.abc import Callable

WARN_PERIOD = 1.0
"""Seconds between two warnings of one kind."""


class RateLimiter:
    """At most one message per ``period`` seconds per key; counts what it held back."""

    def __init__(self, period: float = WARN_PERIOD,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.period, self.clock = period, clock
        self._last: dict[str, float] = {}
        self._held: dict[str, int] = {}

    def admit(self, key: str) -> int | None:
        """None if the message must be held back, else how many were held back before it."""
        now = self.clock()
        last = self._last.get(key)
        if last is not None and now - last < self.period:
            self._held[key] = self._held.get(key, 0) + 1
            return None
        self._last[key] = now
        return self._held.pop(key, 0)


def fault_kind(reason: str) -> str:
    """Group fault messages that differ only in their numbers (one rate limit per kind)."""
    return re.sub(r"\d+", "#", reason)


class ThrottledWarnings:
    """``warn(reason)`` passes a warning to ``emit`` unless one of its kind went out less than
    ``period`` seconds ago; the next one that goes out says how many were held back."""

    def __init__(self, emit: Callable[[str], object], period: float = WARN_PERIOD,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self._emit = emit
        self._limiter = RateLimiter(period, clock)

    def warn(self, reason: str) -> bool:
        """True if the warning went out."""
        held = self._limiter.admit(fault_kind(reason))
        if held is None:
            return False
        self._emit(reason + (f" (+{held} similar held back)" if held else ""))
        return True
