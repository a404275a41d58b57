"""One plan when the robot asks: which estimate a plan request names, and when it is due. No
ROS; the planner node feeds it and plans on what it says is due.

A request (``tissue/plan_request``, ``std_msgs/Header``) names the estimate to plan on by its
stamp; a zero stamp means the latest. ``PlanRequests`` keeps the latest ``history`` estimates
by stamp and every request until it is answered:

- a request for an estimate it holds is due at once;
- a request for a stamp newer than every estimate it holds waits for that estimate (it may be
  on its way: the simulator asks right after publishing the frame), at most ``timeout``
  seconds, then is dropped with a warning;
- a zero stamp is due on the latest estimate, or waits for the first;
- a request for a stamp it never had (older than the newest, not held) or no longer holds
  (older than ``history`` estimates), or one answered already, is dropped with a warning.

Each request is answered at most once; nothing is planned unasked.
"""
from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass
from typing import Generic, TypeVar

Payload = TypeVar("Payload")

LATEST = 0
"""The request stamp that means the latest estimate."""
REQUEST_TIMEOUT = 5.0
"""Seconds a request waits for the estimate it names (the ``request_timeout`` default). More
than an estimator's publish may wait for its readers at a cold start
(``tissue_contract.runtime.discovery.MATCH_TIMEOUT``, 4 s): the simulator asks for the plan as it
publishes the frame, so at 1 s a first estimate that waited, or was slow on a loaded machine,
came after its request had expired and the episode got no pull."""


@dataclass(frozen=True)
class Due(Generic[Payload]):
    """A request to answer now: the estimate's stamp and what was stored with it."""

    stamp: int
    estimate: Payload


class PlanRequests(Generic[Payload]):
    """Estimates by stamp, and the requests waiting for theirs."""

    def __init__(self, history: int = 64, timeout: float = REQUEST_TIMEOUT) -> None:
        if history < 1 or not timeout > 0:
            raise ValueError(f"history must be >= 1 and timeout > 0, got {history}, {timeout}")
        self.history, self.timeout = int(history), float(timeout)
        self._estimates: OrderedDict[int, Payload] = OrderedDict()
        self._waiting: dict[int, float] = {}
        """Stamp (or LATEST) -> when the request came."""
        self._answered: OrderedDict[int, None] = OrderedDict()

    def estimate(self, stamp: int, estimate: Payload, now: float) -> list[Due[Payload]]:
        """An estimate arrived; the requests it makes due."""
        self._estimates[stamp] = estimate
        while len(self._estimates) > self.history:
            self._estimates.popitem(last=False)
        due = []
        for wanted in (stamp, LATEST):
            if self._waiting.pop(wanted, None) is not None:
                due.append(self._answer(stamp))
        return due[:1] if len(due) == 2 else due  # one pull per estimate, asked twice or not

    def request(self, stamp: int, now: float) -> tuple[list[Due[Payload]], str | None]:
        """A request arrived: what is due now, and a warning if it is dropped."""
        if stamp == LATEST:
            if self._estimates:
                latest = next(reversed(self._estimates))
                if latest not in self._answered:
                    return [self._answer(latest)], None
            self._waiting[LATEST] = now
            return [], None
        if stamp in self._answered:
            return [], f"plan request for stamp {stamp}: answered already, no second pull"
        if stamp in self._estimates:
            return [self._answer(stamp)], None
        newest = next(reversed(self._estimates)) if self._estimates else None
        if newest is not None and stamp < newest:
            oldest = next(iter(self._estimates))
            why = ("no longer held" if stamp < oldest else "never received")
            return [], (f"plan request for stamp {stamp}: an estimate {why} (holding "
                        f"{oldest}..{newest}); no pull")
        self._waiting[stamp] = now
        return [], None

    def expire(self, now: float) -> list[str]:
        """Drop the requests that waited longer than ``timeout``; a warning for each."""
        late = [s for s, since in self._waiting.items() if now - since > self.timeout]
        for stamp in late:
            del self._waiting[stamp]
        return [f"plan request for {'the latest estimate' if s == LATEST else f'stamp {s}'}: "
                f"no estimate within {self.timeout:g} s; no pull" for s in late]

    def _answer(self, stamp: int) -> Due[Payload]:
        self._answered[stamp] = None
        while len(self._answered) > 4 * self.history:
            self._answered.popitem(last=False)
        return Due(stamp, self._estimates[stamp])
