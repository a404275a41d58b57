"""Header stamps as the keys that pair messages, and the error every decoder raises. No rclpy."""
from __future__ import annotations

from builtin_interfaces.msg import Time


class MessageError(ValueError):
    """A message that cannot be used; the text says why."""


def stamp_to_ns(stamp: Time) -> int:
    """A header stamp as integer nanoseconds: the key that pairs messages of one step."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def ns_to_stamp(ns: int) -> Time:
    return Time(sec=int(ns // 1_000_000_000), nanosec=int(ns % 1_000_000_000))
