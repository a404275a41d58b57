"""The simulator's lockstep pacing, apart from its node: which frames of the current state are
out, which were estimated, and when the next is due. No ROS.

After a reset or a pull the simulator publishes K frames (``frames_per_step``) of one state,
at most ``FRAMES_IN_FLIGHT`` ahead of their estimates, so the estimator always has the next one
and never more than its observation queue holds. An estimate is known by its header stamp,
read straight from its CDR bytes (``header_stamp``): the pacing needs nothing else of it.
"""
from __future__ import annotations

import struct
import time

FRAMES_IN_FLIGHT = 3
"""Frames published ahead of the estimates, so the estimator always has the next one (the
pipeline never idles) and never more than its observation queue holds (sensor-data QoS, keep
last 5): every frame is estimated, in order."""


def header_stamp(cdr: bytes) -> int | None:
    """The header stamp (ns) of a serialized message that starts with a ``std_msgs/Header``
    (``PointCloud2``): after the 4-byte encapsulation, sec int32 and nanosec uint32,
    little-endian. None if the bytes are too short or not little-endian CDR."""
    if len(cdr) < 12 or not cdr[1] & 1:  # the encapsulation's low bit: little-endian
        return None
    sec, nanosec = struct.unpack_from("<iI", cdr, 4)
    return sec * 1_000_000_000 + nanosec


class FrameClock:
    """The frames of the current state: how many, their stamps, the one a plan was asked on."""

    def __init__(self) -> None:
        self.new_state()

    def new_state(self) -> None:
        self.count = 0
        self.first: int | None = None
        self.stamps: set[int] = set()
        self.requested: int | None = None
        self.last_time = 0.0
        self.answered = 0
        """Frames counted as estimated (or given up on after ``frame_timeout``)."""
        self._estimated: set[int] = set()

    def published(self, stamp: int, now: float) -> None:
        self.count += 1
        self.first = stamp if self.first is None else self.first
        self.stamps.add(stamp)
        self.last_time = now

    @property
    def in_flight(self) -> int:
        """Frames published and not yet estimated."""
        return self.count - self.answered

    def due(self, frames_per_step: int) -> bool:
        """Whether the next frame of this state goes out now: the state has fewer than
        ``frames_per_step`` and fewer than ``FRAMES_IN_FLIGHT`` await their estimates."""
        return self.count < frames_per_step and self.in_flight < FRAMES_IN_FLIGHT

    def stalled(self, frames_per_step: int, timeout: float, now: float) -> bool:
        """Whether the state's frames stopped: some out, not all K, none estimated (or
        published) for ``timeout`` s."""
        return 0 < self.count < frames_per_step and now - self.last_time > timeout

    def give_up(self) -> None:
        """Count every frame out as answered (after ``stalled``): the next ones may go."""
        self.answered = self.count

    def estimated(self, stamp: int, now: float | None = None) -> bool:
        """An estimate of ``stamp`` came; whether it is one of this state's frames."""
        if stamp not in self.stamps or stamp in self._estimated:
            return False
        self._estimated.add(stamp)
        self.answered = max(self.answered, len(self._estimated))
        self.last_time = time.monotonic() if now is None else now
        return True

    def holds(self, stamp: int) -> bool:
        return stamp in self.stamps
