"""What DDS discovery means for the contract's publishers and readers, in one place (rclpy).

**No message lost to discovery.** The contract's topics are volatile: a message published
before a reader has matched the writer is gone for that reader. A node's graph (what
``count_subscribers`` sees) learns of a new reader from the same discovery data that makes the
writer match it, but the two are not one step: for a moment the graph shows a reader the writer
has not matched yet, and a message published then misses it (the first estimate after a cold
start was lost so). ``MatchedPublisher.publish`` waits, at most ``MATCH_TIMEOUT`` s, until the
writer has matched every reader the graph shows, plus ``MATCH_SETTLE`` s after a wait for the
reader's side of the same match (a best-effort reader drops what comes before it). It costs
two counter reads per message once the graph has settled. A reader that never matches (an
incompatible QoS, ``roles.qos_mismatches``) is waited for once, then given up on until the graph
changes again. Every publisher of a contract topic in the nodes is one of these; a node's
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
from collections.abc import Iterable, Sequence
from typing import Any

from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, ReliabilityPolicy

from . import topics
from .roles import ROLES, Endpoint, Endpoints, Role, missing_roles, waiting_line

MATCH_TIMEOUT = 1.0
"""Seconds a publish waits at most for the writer to match the readers the graph shows."""
MATCH_SETTLE = 0.02
"""Seconds more after such a wait: the reader's side of the match completes about together."""
ANNOUNCE_AFTER = 3.0
"""Seconds after start-up a node says which input it needs has no publisher yet."""


class MatchedPublisher:
    """A publisher whose ``publish`` first waits (bounded) until every reader the graph shows
    has matched it (module docstring)."""

    def __init__(self, node: Node, msg_type: Any, topic: str, profile: Any, **kwargs: Any) -> None:
        self._node = node
        self.publisher = node.create_publisher(msg_type, topic, profile, **kwargs)
        self.topic_name: str = self.publisher.topic_name
        self._given_up_at = -1
        """The graph's reader count when a wait last timed out: not waited for again."""

    def get_subscription_count(self) -> int:
        return self.publisher.get_subscription_count()

    def publish(self, msg: Any) -> None:
        self.wait_for_readers()
        self.publisher.publish(msg)

    def wait_for_readers(self, timeout: float = MATCH_TIMEOUT) -> bool:
        """Wait until the writer has matched every reader the graph shows (at most
        ``timeout`` s); whether it has."""
        known = self._node.count_subscribers(self.topic_name)
        if self.publisher.get_subscription_count() >= known or known == self._given_up_at:
            return True
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            time.sleep(0.002)
            known = self._node.count_subscribers(self.topic_name)
            if self.publisher.get_subscription_count() >= known:
                time.sleep(MATCH_SETTLE)
                return True
        self._given_up_at = known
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
