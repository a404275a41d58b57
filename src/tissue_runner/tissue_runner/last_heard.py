"""Which topic went silent, and for how long: the runner names the node that stopped answering
in a failed step's reason."""
from __future__ import annotations

from collections.abc import Mapping


class LastHeard:
    """When each topic was last heard, to name the node that went silent."""

    def __init__(self, started: float, names: Mapping[str, str] | None = None) -> None:
        """``names`` maps contract names to the names to show (the resolved ones)."""
        self._started = started
        self._names = dict(names or {})
        self._last: dict[str, float] = {}

    def heard(self, topic: str, now: float) -> None:
        self._last[topic] = now

    def name(self, topic: str) -> str:
        return self._names.get(topic, topic)

    def describe(self, topic: str, now: float) -> str:
        seen = self._last.get(topic)
        since = now - (seen if seen is not None else self._started)
        never = "" if seen is not None else " (never heard)"
        return f"{self.name(topic)} silent for {since:.1f} s{never}"
