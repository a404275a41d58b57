"""The one warning throttle of every node (tissue_contract.runtime.throttle), without ROS."""
from __future__ import annotations

from tissue_contract.runtime.throttle import RateLimiter, ThrottledWarnings, fault_kind


def test_rate_limiter_admits_one_message_per_period_per_kind():
    now = [0.0]
    limiter = RateLimiter(1.0, clock=lambda: now[0])
    assert limiter.admit("a") == 0
    assert limiter.admit("a") is None and limiter.admit("a") is None
    assert limiter.admit("b") == 0  # another kind of fault is not held back
    now[0] = 1.5
    assert limiter.admit("a") == 2  # says how many were held back
    assert fault_kind("cloud has 901 points") == fault_kind("cloud has 950 points")


def test_throttled_warnings_group_by_kind_and_count_what_they_held_back():
    now = [0.0]
    lines: list[str] = []
    warnings = ThrottledWarnings(lines.append, period=2.0, clock=lambda: now[0])
    assert warnings.warn("dropping estimate: mesh must be organised 30x30, got 1x900")
    assert not warnings.warn("dropping estimate: mesh must be organised 30x30, got 1x899")
    assert warnings.warn("no target yet: dropping estimate")  # another kind goes out at once
    now[0] = 1.9
    assert not warnings.warn("dropping estimate: mesh must be organised 30x30, got 1x5")
    now[0] = 2.0
    assert warnings.warn("dropping estimate: mesh must be organised 30x30, got 1x7")
    assert lines == ["dropping estimate: mesh must be organised 30x30, got 1x900",
                     "no target yet: dropping estimate",
                     "dropping estimate: mesh must be organised 30x30, got 1x7 (+2 similar held back)"]
