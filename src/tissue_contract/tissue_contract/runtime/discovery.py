"""What DDS discovery means for the contract's publishers and readers, in one place (rclpy).

**No message lost to discovery.** The contract's topics are volatile: a message published
before a reader has matched the writer is gone for that reader. A node's graph (what
``count_subscribers`` sees) learns of a new reader from the same discovery data that makes the
writer match it, but the two are not one step: for a moment the graph shows a reader the writer
has not matched yet; and each node discovers each other node on its own, so a client may see
the planner while the estimator does not yet (the first estimate after a cold start was lost
so). The contract names the role that must read each topic (``roles.READERS``: the estimator
reads observations, the planner estimates and plan requests, the arm pull commands).
``MatchedPublisher.publish`` waits, at most ``MATCH_TIMEOUT`` s, until that role's node (in its
first ``ROLE_WINDOW`` s: two nodes started together take up to 3 s to discover each other) is in
the graph and reads the topic and the writer has matched every reader the graph shows; after a
wait, ``MATCH_SETTLE`` s more for the reader's side of the same match (a best-effort reader
drops what comes before it). Once the graph has settled it costs three counter reads per
message. A wait that timed out (no planner at all, or a reader whose QoS never matches,
``roles.qos_mismatches``) is not repeated until the graph changes: a tracker running without a
planner waits once, at start-up. Every publisher of a contract topic in the nodes is one of these; a node's
readiness for a client (the runner, ``examples/real_sensor``) is ``missing_roles`` = [] and
``endpoints_matched`` (its own publishers and subscriptions matched by every node the graph
shows).

**Saying what is missing.** ``graph_endpoints`` reads each contract topic's publishers and
subscribers off the graph for ``roles`` (``tissue-doctor``, the runner's FATAL line), and
``announce_missing_inputs`` makes a node say once, a few seconds after start-up, which input
it needs has no publisher (``roles.waiting_line``).
"""
from __future__ import annotations

import time
from collections.abc import Callable, Iterable, Sequence
from typing import Any

from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, ReliabilityPolicy

from .. import topics
from ..roles import READERS, ROLES, Endpoint, Endpoints, Role, missing_roles, waiting_line

MATCH_TIMEOUT = 4.0
"""Seconds a publish waits at most for the writer to match the readers the graph shows (and,
within ``ROLE_WINDOW`` of its creation, for the reading role to appear)."""
ROLE_WINDOW = 6.0
"""Seconds after its creation a publisher waits for the role that must read its topic to
appear in the graph: two nodes started together can take up to about 3 s (a participant
announcement period) to discover each other. Later, an absent role is not waited for."""
MATCH_SETTLE = 0.3
"""Seconds more after such a wait: the reader's side of the match completes about together."""
ANNOUNCE_AFTER = 3.0
"""Seconds after start-up a node says which input it needs has no publisher yet."""


class MatchedPublisher:
    """A publisher whose ``publish`` first waits (bounded) until every reader the graph shows
    has matched it, and the node of the role that must read its topic (``roles.READERS``: the
    planner for plan requests) is among them once that node is in the graph (module
    docstring)."""

    def __init__(self, node: Node, msg_type: Any, topic: str, profile: Any, **kwargs: Any) -> None:
        self._node = node
        self.publisher = node.create_publisher(msg_type, topic, profile, **kwargs)
        self.topic_name: str = self.publisher.topic_name
        reader = READERS.get(topic)
        self._reader_topic = (None if reader is None
                              else topics.resolve(reader.topic, node.get_namespace()))
        self._created = time.monotonic()
        self._settled: tuple[int, int] | None = None
        """(readers, role publishers) the graph showed when all were last matched."""
        self._given_up: tuple[int, int] | None = None
        """The same counts when a wait last timed out: not waited for again."""

    def get_subscription_count(self) -> int:
        return self.publisher.get_subscription_count()

    def publish(self, msg: Any) -> None:
        self.wait_for_readers()
        self.publisher.publish(msg)

    def _counts(self) -> tuple[int, int]:
        roles = 0 if self._reader_topic is None else self._node.count_publishers(self._reader_topic)
        return self._node.count_subscribers(self.topic_name), roles

    def _matched(self, counts: tuple[int, int]) -> bool:
        if self.publisher.get_subscription_count() < counts[0]:
            return False
        if self._reader_topic is None or counts == self._settled:
            return True
        if counts[1] == 0:  # the role that must read this is not in the graph (yet)
            return False
        role_nodes = {_endpoint(i).node for i in
                      self._node.get_publishers_info_by_topic(self._reader_topic)}
        readers = {_endpoint(i).node for i in
                   self._node.get_subscriptions_info_by_topic(self.topic_name)}
        return role_nodes <= readers

    def wait_for_readers(self, timeout: float = MATCH_TIMEOUT) -> bool:
        """Wait until the writer has matched every reader the graph shows, the role's reader
        among them (at most ``timeout`` s); whether it has."""
        counts = self._counts()
        if counts == self._given_up or self._matched(counts):
            self._settled = counts if counts != self._given_up else self._settled
            return True
        deadline = time.monotonic() + timeout
        if counts[1] == 0:  # the reading role is not in the graph: waited for at start-up only
            deadline = min(deadline, self._created + ROLE_WINDOW)
        while time.monotonic() < deadline:
            time.sleep(0.002)
            counts = self._counts()
            if self._matched(counts):
                self._settled = counts
                time.sleep(MATCH_SETTLE)
                return True
        self._given_up = counts
        return False


def _endpoint(info: Any) -> Endpoint:
    ns = info.node_namespace.rstrip("/")
    return Endpoint(node=f"{ns}/{info.node_name}",
                    reliable=info.qos_profile.reliability == ReliabilityPolicy.RELIABLE,
                    transient_local=info.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL)


def graph_endpoints(node: Node, namespace: str = "/",
                    names: Iterable[str] = topics.CONTRACT_NAMES) -> dict[str, Endpoints]:
    """Resolved topic -> its publishers and subscribers, as ``node``'s graph shows them now."""
    graph = {}
    for name in names:
        if name == topics.RESET_SERVICE:
            continue
        topic = topics.resolve(name, namespace)
        graph[topic] = Endpoints(
            tuple(_endpoint(i) for i in node.get_publishers_info_by_topic(topic)),
            tuple(_endpoint(i) for i in node.get_subscriptions_info_by_topic(topic)))
    return graph


def missing(node: Node, namespace: str = "/", roles: Iterable[Role] = ROLES) -> list[Role]:
    """The roles of ``roles`` that nothing plays in ``namespace`` as ``node`` sees it."""
    return missing_roles(graph_endpoints(node, namespace, [r.topic for r in roles]),
                         namespace, roles)


def endpoints_matched(node: Node, endpoints: Sequence[Any]) -> bool:
    """Whether each of ``node``'s publishers and subscriptions has matched every peer endpoint
    the graph shows on its topic (a subscription counts the publishers, and so on)."""
    for endpoint in endpoints:
        topic = endpoint.topic_name
        if hasattr(endpoint, "get_publisher_count"):  # a subscription
            if endpoint.get_publisher_count() < node.count_publishers(topic):
                return False
        elif endpoint.get_subscription_count() < node.count_subscribers(topic):
            return False
    return True


READY_HOLD = 1.0
"""Seconds a client's readiness (roles there, its own endpoints matched) must hold before its
first message: its side of a match can come before the other node's side (which it cannot
see), and that other side follows within moments, or longer on a loaded machine."""


class Steady:
    """``condition`` that has held for ``hold`` s without a break (call it as a predicate)."""

    def __init__(self, condition: Callable[[], bool], hold: float = READY_HOLD) -> None:
        self.condition, self.hold = condition, hold
        self._since: float | None = None

    def __call__(self) -> bool:
        if not self.condition():
            self._since = None
            return False
        now = time.monotonic()
        self._since = now if self._since is None else self._since
        return now - self._since >= self.hold


def announce_missing_inputs(node: Node, inputs: Sequence[tuple[Any, str]],
                            after: float = ANNOUNCE_AFTER) -> None:
    """``after`` s from now, one info line for each subscription of ``inputs`` (subscription,
    contract name) that no publisher has matched yet (``roles.waiting_line``); once."""
    timer = None

    def check() -> None:
        assert timer is not None
        timer.cancel()
        node.destroy_timer(timer)
        for sub, contract in inputs:
            if sub.get_publisher_count() == 0:
                latched = sub.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL
                node.get_logger().info(waiting_line(sub.topic_name, contract, latched))

    timer = node.create_timer(after, check)
