"""Who plays which part of the graph, read off its endpoints, and what is missing, in plain
words. No rclpy: ``runtime.discovery`` takes the endpoints off a live graph, ``tissue-doctor``
(``runtime.doctor``) and the runner print what this module says, and tests build endpoints by
hand.

Every role is known by a topic only it publishes (the runner and the simulator also read the
pull commands, the runner every topic, so reading proves nothing):

| role | publishes |
|---|---|
| simulator or tracker | ``tissue/observation`` |
| estimator | ``tissue/mesh_estimate`` |
| planner | ``tissue/pull_command`` (it answers ``tissue/plan_request``) |
| target publisher | ``tissue/target`` (latched; the simulator, or the tracker's side) |
| runner | ``tissue/markers`` (a study's runner; a real system runs without one) |
"""
from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass

from . import topics


@dataclass(frozen=True)
class Endpoint:
    """One publisher or subscriber of a topic: its node and the QoS that decides matching."""

    node: str
    """The node's full name (``/left_arm/tissue_sim``)."""
    reliable: bool
    transient_local: bool = False

    @property
    def qos(self) -> str:
        return (("reliable" if self.reliable else "best effort")
                + (", transient local" if self.transient_local else ""))


@dataclass(frozen=True)
class Endpoints:
    """A topic's publishers and subscribers."""

    publishers: tuple[Endpoint, ...] = ()
    subscribers: tuple[Endpoint, ...] = ()


@dataclass(frozen=True)
class Role:
    name: str
    topic: str
    """The contract topic only this role publishes."""
    answers: str | None = None
    """The topic it reads to do so, named in what is said when it is missing."""
    note: str = ""
    optional: bool = False
    """A real system runs without it (the runner)."""


SIMULATOR = Role("simulator or tracker", topics.OBSERVATION_TOPIC)
ESTIMATOR = Role("estimator", topics.MESH_ESTIMATE_TOPIC, answers=topics.OBSERVATION_TOPIC)
PLANNER = Role("planner", topics.PULL_COMMAND_TOPIC, answers=topics.PLAN_REQUEST_TOPIC)
TARGET = Role("target publisher", topics.TARGET_TOPIC, note=" (latched)")
RUNNER = Role("runner", topics.MARKERS_TOPIC, optional=True)
ROLES = (SIMULATOR, ESTIMATOR, PLANNER, TARGET, RUNNER)
"""Every role, in the order of the loop."""

READERS = {
    topics.OBSERVATION_TOPIC: ESTIMATOR,
    topics.RESET_BELIEF_TOPIC: ESTIMATOR,
    topics.PULL_EXECUTED_TOPIC: ESTIMATOR,
    topics.MESH_ESTIMATE_TOPIC: PLANNER,
    topics.PLAN_REQUEST_TOPIC: PLANNER,
    topics.PULL_COMMAND_TOPIC: SIMULATOR,
}
"""Contract topic -> the role that must read it: a publisher on it waits for that role's node
to read it and match (``discovery.MatchedPublisher``), once the node is in the graph."""

INPUT_SOURCES = {
    topics.OBSERVATION_TOPIC: "the tracker or the simulator publishes",
    topics.TARGET_TOPIC: "the tracker or the simulator publishes",
    topics.MESH_ESTIMATE_TOPIC: "the estimator publishes",
    topics.PLAN_REQUEST_TOPIC: "the arm's executive or the simulator publishes",
    topics.PULL_EXECUTED_TOPIC: "the arm's controller or the simulator publishes",
    topics.RESET_BELIEF_TOPIC: "the task's executive or the simulator publishes",
    topics.PULL_COMMAND_TOPIC: "the planner publishes",
}
"""Contract topic -> who feeds it, in the words a node waiting for it uses."""


def waiting_line(resolved: str, contract: str, latched: bool = False) -> str:
    """What a node says once when an input it needs has no publisher yet: ``waiting for
    /tissue/target (latched), which the tracker or the simulator publishes``."""
    source = INPUT_SOURCES.get(contract)
    return (f"waiting for {resolved}{' (latched)' if latched else ''}"
            + (f", which {source}" if source else ", which nothing publishes yet"))


def missing_line(role: Role, namespace: str = "/") -> str:
    """``no planner: nothing publishes /tissue/pull_command (it answers /tissue/plan_request)``."""
    topic = topics.resolve(role.topic, namespace)
    line = f"no {role.name}: nothing publishes {topic}{role.note}"
    if role.answers is not None:
        line += f" (it answers {topics.resolve(role.answers, namespace)})"
    return line + (" - only a study's run needs one" if role.optional else "")


def missing_roles(graph: Mapping[str, Endpoints], namespace: str = "/",
                  roles: Iterable[Role] = ROLES) -> list[Role]:
    """The roles of ``roles`` nothing plays in ``graph`` (resolved topic -> endpoints)."""
    return [role for role in roles
            if not graph.get(topics.resolve(role.topic, namespace), Endpoints()).publishers]


def qos_mismatches(topic: str, endpoints: Endpoints) -> list[str]:
    """Each publisher-subscriber pair of ``topic`` that DDS will never match, and why."""
    lines = []
    for sub in endpoints.subscribers:
        for pub in endpoints.publishers:
            why = []
            if sub.reliable and not pub.reliable:
                why.append("a reliable reader of a best-effort writer")
            if sub.transient_local and not pub.transient_local:
                why.append("a transient-local (latched) reader of a volatile writer")
            if why:
                lines.append(f"{topic}: {sub.node} never hears {pub.node}: {' and '.join(why)}")
    return lines
