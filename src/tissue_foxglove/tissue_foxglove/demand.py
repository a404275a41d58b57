"""Bookkeeping of the bridge, without rclpy: who watches which channel, what was forwarded, and
what the SDK reported about its clients.

The SDK calls its listener from its own threads, the ROS executor forwards messages on another,
so ``Demand`` takes a lock; ``Traffic`` is only touched by the executor's thread.
"""
from __future__ import annotations

import logging
import threading
from collections.abc import Callable

from tissue_contract.runtime.throttle import ThrottledWarnings


class Demand:
    """The (client, channel) subscriptions of the Foxglove clients."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._pairs: set[tuple[int, int]] = set()

    def subscribe(self, client: int, channel: int) -> bool:
        """Record a subscription; True if nobody watched ``channel`` before."""
        with self._lock:
            first = not any(c == channel for _, c in self._pairs)
            self._pairs.add((client, channel))
            return first

    def unsubscribe(self, client: int, channel: int) -> bool:
        """Drop a subscription (the SDK also calls this for every channel of a client that
        disconnects); True if nobody watches ``channel`` now."""
        with self._lock:
            self._pairs.discard((client, channel))
            return not any(c == channel for _, c in self._pairs)

    def watched(self) -> set[int]:
        """The channels at least one client subscribes to."""
        with self._lock:
            return {c for _, c in self._pairs}

    def watchers(self, channel: int) -> int:
        with self._lock:
            return sum(1 for _, c in self._pairs if c == channel)

    def clients(self) -> set[int]:
        """Clients with at least one subscription."""
        with self._lock:
            return {client for client, _ in self._pairs}


class Traffic:
    """Messages and bytes forwarded per topic since the last ``take``, and in total."""

    def __init__(self) -> None:
        self.messages: dict[str, int] = {}
        self.bytes: dict[str, int] = {}
        self.total_messages = 0
        self.total_bytes = 0

    def add(self, topic: str, size: int) -> None:
        self.messages[topic] = self.messages.get(topic, 0) + 1
        self.bytes[topic] = self.bytes.get(topic, 0) + size
        self.total_messages += 1
        self.total_bytes += size

    def take(self) -> str | None:
        """A one-line summary of what was forwarded since the last call; None if nothing was."""
        if not self.messages:
            return None
        parts = ", ".join(f"{topic} {n}" for topic, n in sorted(self.messages.items()))
        size = sum(self.bytes.values())
        self.messages, self.bytes = {}, {}
        return f"forwarded {parts} ({size / 1e6:.1f} MB)"


OUTBOX_FULL = "client_backlog_full"
INVALID_MESSAGE = "invalid_client_message"
OTHER = "other"


def notice_kind(message: str) -> str:
    """What an SDK log line is about: its drop notice for a slow client ('outbox for client
    ADDR full'), a client's malformed message ('Invalid message from ADDR: ...'), or other."""
    if message.startswith("outbox for client") and message.endswith("full"):
        return OUTBOX_FULL
    if message.startswith("Invalid message from"):
        return INVALID_MESSAGE
    return OTHER


class SdkNotices(logging.Handler):
    """A ``logging`` handler for the SDK's logger (``foxglove``, fed from its Rust side): counts
    its records by ``notice_kind`` and passes them on, warnings and errors rate-limited per kind
    (a client sending junk in a loop is one line a second), to ``info`` / ``warn``."""

    def __init__(self, info: Callable[[str], object], warn: Callable[[str], object]) -> None:
        super().__init__(logging.INFO)
        self.counts: dict[str, int] = {OUTBOX_FULL: 0, INVALID_MESSAGE: 0, OTHER: 0}
        self._info = info
        self._warnings = ThrottledWarnings(warn)
        self._count_lock = threading.Lock()

    def emit(self, record: logging.LogRecord) -> None:
        try:
            message = record.getMessage()
            kind = notice_kind(message)
            with self._count_lock:
                self.counts[kind] += 1
            text = f"foxglove sdk: {message}"
            if kind == OUTBOX_FULL:
                # The SDK drops the client's oldest queued messages: the viewer lags, the graph
                # does not (the SDK says so at most once per 30 s for all its clients).
                self._warnings.warn(text + " (its oldest queued messages are dropped)")
            elif record.levelno >= logging.WARNING:
                self._warnings.warn(text)
            else:
                self._info(text)
        except Exception:  # never raise into the SDK's threads
            self.handleError(record)

    @classmethod
    def install(cls, info: Callable[[str], object], warn: Callable[[str], object],
                logger_name: str = "foxglove") -> SdkNotices:
        """Attach a new handler to the SDK's logger (not propagated to the root logger)."""
        handler = cls(info, warn)
        logger = logging.getLogger(logger_name)
        logger.setLevel(logging.INFO)
        logger.propagate = False
        logger.addHandler(handler)
        return handler

    def uninstall(self, logger_name: str = "foxglove") -> None:
        logging.getLogger(logger_name).removeHandler(self)
