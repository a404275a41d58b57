"""The per-stamp record of one run: target, true meshes, estimates, pulls (and observations),
keyed by header stamp, decoded with the simulator's codecs. No rclpy.

One decoder for every reader: the runner adds the messages it receives, the report and the
offline replay read a bag. The codecs read message fields by name, so an rclpy message and the
dataclass rosbags deserialises into decode alike, and the two logs of one run are equal.
Topics are matched by their contract name, so a bag recorded in a namespace
(``/left_arm/tissue/mesh_true``) reads as one recorded in the default one.
"""
from __future__ import annotations

from collections.abc import Collection
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.highlevel import AnyReader

from tissue_contract.codecs import MessageError, decode_pull, decode_target, stamp_to_ns
from tissue_contract.observation import Observation
from tissue_contract.target import Target
from tissue_contract.topics import (MESH_ESTIMATE_TOPIC, MESH_TRUE_TOPIC, OBSERVATION_TOPIC,
                                    PLAN_REQUEST_TOPIC, PULL_COMMAND_TOPIC, PULL_EXECUTED_TOPIC,
                                    RESET_BELIEF_TOPIC, TARGET_TOPIC, contract_name, resolve)
from tissue_model.grasp import classify_pull

from .batch_decode import decode_mesh_covariances, decode_meshes, decode_observations
from .cdr import parse
from .typestore import TYPESTORE


HEADER_TOPICS = (RESET_BELIEF_TOPIC, PLAN_REQUEST_TOPIC)
"""The ``std_msgs/Header`` topics: a stamp is all they say."""
DECODED_TOPICS = (TARGET_TOPIC, MESH_TRUE_TOPIC, MESH_ESTIMATE_TOPIC, PULL_COMMAND_TOPIC,
                  PULL_EXECUTED_TOPIC, OBSERVATION_TOPIC, *HEADER_TOPICS)
"""Contract names of the topics a StepLog decodes; others (markers) are ignored."""

ABSENT = "absent"
"""pull_outcome of a stamp whose pull or true mesh is not in the log."""


@dataclass
class StepLog:
    """What a run's messages say, by header stamp (integer ns). A repeated stamp keeps the
    latest message and the latest target wins, as a live subscriber sees them."""

    target: Target | None = None
    true: dict[int, np.ndarray] = field(default_factory=dict)
    """(ROWS, COLS, 2) float32 true meshes."""
    estimates: dict[int, np.ndarray] = field(default_factory=dict)
    covariances: dict[int, np.ndarray] = field(default_factory=dict)
    """(ROWS, COLS, 3) float32 (xx, xy, yy) of the estimates that carry covariance fields."""
    pulls: dict[int, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)
    """(grasp, release) float64 points."""
    executed: dict[int, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)
    """Pulls the simulator (a robot controller) reports executed, by the stamp they answered."""
    observations: dict[int, Observation] = field(default_factory=dict)
    requests: list[int] = field(default_factory=list)
    """Stamps of the plan requests (the frames a plan was asked on), in arrival order."""
    resets: list[int] = field(default_factory=list)
    """Stamps of the belief resets (a new tissue), in arrival order."""
    true_order: list[int] = field(default_factory=list)
    """Stamps of the true meshes in arrival order."""
    unusable: int = 0
    """Messages the codecs refused."""
    bad_covariances: int = 0
    """Estimates whose covariance fields the codecs refused (the mesh was kept)."""
    received: dict[str, dict[int, int]] = field(default_factory=dict)
    """Contract topic -> header stamp -> when the message arrived (ns; the runner's clock, which
    is a bag's log time), for the messages added with a receive time."""

    def add(self, topic: str, msg: Any, received_ns: int | None = None) -> None:
        """Decode one message of ``topic`` (a contract name, or the name it resolves to in any
        namespace), which arrived at ``received_ns`` if given. Topics not in
        ``DECODED_TOPICS`` are ignored. A message the codecs refuse is counted in ``unusable``
        and its ``MessageError`` raised."""
        name = contract_name(resolve(topic))
        if name in DECODED_TOPICS:
            self._store(name, msg, received_ns, _decoded(name, [msg])[0])

    def _store(self, name: str, msg: Any, received_ns: int | None, decoded: Any) -> None:
        """Keep one message of contract topic ``name`` with what ``_decoded`` made of it."""
        if name == TARGET_TOPIC:
            self.target = _value(self, decoded)
            return
        if name in HEADER_TOPICS:
            (self.requests if name == PLAN_REQUEST_TOPIC else self.resets).append(decoded)
            if received_ns is not None:
                self.received.setdefault(name, {})[decoded] = int(received_ns)
            return
        stamp = stamp_to_ns(msg.header.stamp)
        if received_ns is not None:
            self.received.setdefault(name, {})[stamp] = int(received_ns)
        if name == MESH_TRUE_TOPIC:
            self.true[stamp] = _value(self, decoded)
            self.true_order.append(stamp)
        elif name == MESH_ESTIMATE_TOPIC:
            mesh, cov = decoded
            self.estimates[stamp] = _value(self, mesh)
            # The estimate's covariance fields, where it has usable ones: the mesh stays
            # usable without them (counted in bad_covariances when they are malformed).
            self.covariances.pop(stamp, None)  # the latest message wins, whole
            if isinstance(cov, MessageError):
                self.bad_covariances += 1
            elif cov is not None:
                self.covariances[stamp] = cov
        elif name == PULL_COMMAND_TOPIC:
            self.pulls[stamp] = _value(self, decoded)
        elif name == PULL_EXECUTED_TOPIC:
            self.executed[stamp] = _value(self, decoded)
        else:
            self.observations[stamp] = _value(self, decoded)

    def clear(self) -> None:
        """Forget the steps (a new episode); the target and the unusable count stay."""
        self.true.clear()
        self.estimates.clear()
        self.covariances.clear()
        self.pulls.clear()
        self.executed.clear()
        self.observations.clear()
        self.requests.clear()
        self.resets.clear()
        self.true_order.clear()
        self.received.clear()

    def step_frames(self, stamp: int) -> list[int]:
        """The frames of the step whose last frame is ``stamp`` (the one a plan was asked on,
        or an episode's final observation's last): the observation stamps after the step
        before it (a pull answered, a plan asked, or a belief reset) up to ``stamp``, in order;
        one per step with one frame per step."""
        bounds = [s for s in (*self.pulls, *self.executed, *self.requests, *self.resets)
                  if s < stamp]
        after = max(bounds, default=None)
        return sorted(s for s in self.observations
                      if s <= stamp and (after is None or s > after))

    def restricted(self, measured: Collection[int], pulled: Collection[int]) -> StepLog:
        """The log of some steps only (a shorter condition read off a longer run's first
        steps, ``tissue_study.twin_prefix``): the true meshes, estimates, covariances and
        observations of the ``measured`` stamps, the pulls commanded and executed in answer to
        the ``pulled`` ones, their receive times; the target and the bag's counts of refused
        messages as they are."""
        def keep(values: dict[int, Any], stamps: Collection[int]) -> dict[int, Any]:
            return {s: v for s, v in values.items() if s in stamps}

        measured, pulled = set(measured), set(pulled)
        by_topic = {MESH_TRUE_TOPIC: measured, MESH_ESTIMATE_TOPIC: measured,
                    OBSERVATION_TOPIC: measured, PULL_COMMAND_TOPIC: pulled,
                    PULL_EXECUTED_TOPIC: pulled}
        return StepLog(self.target, keep(self.true, measured), keep(self.estimates, measured),
                       keep(self.covariances, measured), keep(self.pulls, pulled),
                       keep(self.executed, pulled), keep(self.observations, measured),
                       [s for s in self.requests if s in pulled], list(self.resets),
                       [s for s in self.true_order if s in measured], self.unusable,
                       self.bad_covariances,
                       {topic: keep(times, by_topic.get(topic, set()))
                        for topic, times in self.received.items()})

    @classmethod
    def from_bag(cls, bag: Path) -> StepLog:
        """The log of a recorded bag folder (rosbag2, MCAP), in recorded order. Raises what
        rosbags raises for an unreadable bag (``AnyReaderError``, ``OSError``). The same log
        as ``add`` of every message in turn, faster: clouds and paths are read from their CDR
        bytes by ``cdr.parse`` (the same fields; rosbags reads the rest) and each topic's
        clouds are decoded together (``batch_decode``: the codecs' arrays and errors)."""
        log = cls()
        items: list[tuple[str, Any, int]] = []
        with AnyReader([Path(bag)], default_typestore=TYPESTORE) as reader:
            conns = [c for c in reader.connections if contract_name(c.topic) in DECODED_TOPICS]
            names = {c.id: str(contract_name(resolve(c.topic))) for c in conns}
            for conn, received_ns, raw in reader.messages(connections=conns):
                msg: Any = parse(raw, conn.msgtype)
                if msg is None:
                    msg = reader.deserialize(raw, conn.msgtype)
                items.append((names[conn.id], msg, received_ns))
        by_topic: dict[str, list[Any]] = {}
        for name, msg, _ in items:
            by_topic.setdefault(name, []).append(msg)
        decoded = {name: iter(_decoded(name, msgs)) for name, msgs in by_topic.items()}
        for name, msg, received_ns in items:
            try:
                log._store(name, msg, received_ns, next(decoded[name]))
            except MessageError:
                pass  # counted in unusable: the runner skipped it as well
        return log

    def pull_outcome(self, stamp: int, tolerance: float) -> str:
        """What the simulator did with the pull answering ``stamp``, by its own rule
        (``tissue_model.grasp.classify_pull``): 'moved', 'noop' or 'missed'; 'absent' when the
        log lacks the pull or the true mesh it was applied to."""
        pull, mesh = self.pulls.get(stamp), self.true.get(stamp)
        if pull is None or mesh is None:
            return ABSENT
        return classify_pull(mesh, pull[0], pull[1], tolerance).value


def _value(log: StepLog, decoded: Any) -> Any:
    """A decoded value; a ``MessageError`` is counted in the log's ``unusable`` and raised."""
    if isinstance(decoded, MessageError):
        log.unusable += 1
        raise decoded
    return decoded


def _decoded(name: str, msgs: list[Any]) -> list[Any]:
    """What the codecs make of each message of contract topic ``name``, or their
    ``MessageError``; an estimate's is (mesh, covariance), each a value or an error."""
    if name in (MESH_TRUE_TOPIC, MESH_ESTIMATE_TOPIC):
        meshes = decode_meshes(msgs)
        return meshes if name == MESH_TRUE_TOPIC else list(zip(meshes,
                                                               decode_mesh_covariances(msgs)))
    if name == OBSERVATION_TOPIC:
        return [d if isinstance(d, MessageError) else d.observation
                for d in decode_observations(msgs)]
    if name in HEADER_TOPICS:
        return [stamp_to_ns(msg.stamp) for msg in msgs]
    decode = decode_target if name == TARGET_TOPIC else decode_pull
    out: list[Any] = []
    for msg in msgs:
        try:
            out.append(decode(msg))
        except MessageError as err:
            out.append(err)
    return out
