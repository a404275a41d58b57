"""The per-stamp record of one run: target, true meshes, estimates, pulls (and observations),
keyed by header stamp, decoded with the simulator's codecs. No rclpy.

One decoder for every reader: the runner adds the messages it receives, the report and the
offline replay read a bag. The codecs read message fields by name, so an rclpy message and the
dataclass rosbags deserialises into decode alike, and the two logs of one run are equal.
Topics are matched by their contract name, so a bag recorded in a namespace
(``/left_arm/tissue/mesh_true``) reads as one recorded in the default one.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.highlevel import AnyReader

from tissue_contract.codecs import (MessageError, decode_mesh, decode_mesh_covariance,
                                    decode_observation, decode_pull, decode_target, stamp_to_ns)
from tissue_contract.observation import Observation
from tissue_contract.target import Target
from tissue_contract.topics import (MESH_ESTIMATE_TOPIC, MESH_TRUE_TOPIC, OBSERVATION_TOPIC,
                                    PULL_COMMAND_TOPIC, PULL_EXECUTED_TOPIC, TARGET_TOPIC,
                                    contract_name, resolve)
from tissue_model.grasp import classify_pull

from .recorder import TYPESTORE

DECODED_TOPICS = (TARGET_TOPIC, MESH_TRUE_TOPIC, MESH_ESTIMATE_TOPIC, PULL_COMMAND_TOPIC,
                  PULL_EXECUTED_TOPIC, OBSERVATION_TOPIC)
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
        if name not in DECODED_TOPICS:
            return
        try:
            if name == TARGET_TOPIC:
                self.target = decode_target(msg)
                return
            stamp = stamp_to_ns(msg.header.stamp)
            if received_ns is not None:
                self.received.setdefault(name, {})[stamp] = int(received_ns)
            if name == MESH_TRUE_TOPIC:
                self.true[stamp] = decode_mesh(msg)
                self.true_order.append(stamp)
            elif name == MESH_ESTIMATE_TOPIC:
                self.estimates[stamp] = decode_mesh(msg)
                self._add_covariance(stamp, msg)
            elif name == PULL_COMMAND_TOPIC:
                self.pulls[stamp] = decode_pull(msg)
            elif name == PULL_EXECUTED_TOPIC:
                self.executed[stamp] = decode_pull(msg)
            else:
                self.observations[stamp] = decode_observation(msg).observation
        except MessageError:
            self.unusable += 1
            raise

    def _add_covariance(self, stamp: int, msg: Any) -> None:
        """The estimate's covariance fields, where it has usable ones: the mesh stays usable
        without them (counted in ``bad_covariances`` when they are malformed)."""
        self.covariances.pop(stamp, None)  # the latest message wins, whole
        try:
            cov = decode_mesh_covariance(msg)
        except MessageError:
            self.bad_covariances += 1
            return
        if cov is not None:
            self.covariances[stamp] = cov

    def clear(self) -> None:
        """Forget the steps (a new episode); the target and the unusable count stay."""
        self.true.clear()
        self.estimates.clear()
        self.covariances.clear()
        self.pulls.clear()
        self.executed.clear()
        self.observations.clear()
        self.true_order.clear()
        self.received.clear()

    @classmethod
    def from_bag(cls, bag: Path) -> StepLog:
        """The log of a recorded bag folder (rosbag2, MCAP), in recorded order. Raises what
        rosbags raises for an unreadable bag (``AnyReaderError``, ``OSError``)."""
        log = cls()
        with AnyReader([Path(bag)], default_typestore=TYPESTORE) as reader:
            conns = [c for c in reader.connections if contract_name(c.topic) in DECODED_TOPICS]
            for conn, received_ns, raw in reader.messages(connections=conns):
                try:
                    log.add(conn.topic, reader.deserialize(raw, conn.msgtype), received_ns)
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
