"""Offline re-estimation: run an estimator on every observation of a bag, without DDS, and
write a new bag with the observations, true meshes (if recorded), executed pulls and the new
estimates, at the recorded timestamps."""
from __future__ import annotations

import sys
from pathlib import Path

from rosbags.highlevel import AnyReader

from tissue_contract.codecs import MessageError, encode_mesh, ns_to_stamp, stamp_to_ns
from tissue_contract.topics import (MESH_ESTIMATE_TOPIC as MESH_ESTIMATE,
                                    MESH_TRUE_TOPIC as MESH_TRUE, OBSERVATION_TOPIC as OBSERVATION,
                                    PULL_EXECUTED_TOPIC as PULL_EXECUTED,
                                    RESET_BELIEF_TOPIC as RESET_BELIEF, contract_name, resolve)
from tissue_estimator.fusion import BeliefFilter
from tissue_estimator.registry import make_estimator
from tissue_record.bag.steplog import StepLog
from tissue_record.bag.typestore import TYPESTORE
from tissue_record.bag.writer import BagRecorder


def _estimate_topic(observation_topic: str) -> str:
    """The estimate topic beside a recorded observation topic, in the same namespace."""
    return observation_topic[: -len(OBSERVATION.lstrip("/"))] + MESH_ESTIMATE.lstrip("/")


def estimate_offline(bag: Path, out: Path, method: str, scenario: str,
                     model_path: str | None = None) -> dict[str, int]:
    """Re-estimate every observation of ``bag`` into the new bag ``out``; returns message counts.

    Observations, true meshes and executed pulls are copied as recorded; each estimate is
    written at its observation's receive time (the oracle's once the true mesh of its stamp has
    arrived), with its covariance. A fusing method filters as the node does (``BeliefFilter``):
    the recorded executed pulls and belief resets; a bag from before ``tissue/reset_belief``
    resets the belief wherever no executed pull answered the previous frame, as its estimator
    did. Messages the codecs refuse are skipped with a line on stderr.
    """
    from rclpy.serialization import serialize_message

    estimator = make_estimator(method, scenario, model_path)
    tracker = BeliefFilter(estimator)
    log = StepLog()
    recorder: BagRecorder | None = None
    pending: list[tuple[int, int, str, str]] = []  # (receive time, stamp, frame, topic)
    try:
        with AnyReader([bag], default_typestore=TYPESTORE) as reader:
            conns = [c for c in reader.connections
                     if contract_name(c.topic) in (OBSERVATION, MESH_TRUE, PULL_EXECUTED,
                                                   RESET_BELIEF)]
            legacy = not any(contract_name(c.topic) == RESET_BELIEF for c in conns)
            answered: int | None = None  # legacy: the last frame an executed pull answered
            taken: int | None = None
            observed = [c.topic for c in conns if contract_name(c.topic) == OBSERVATION]
            estimate_topic = _estimate_topic(observed[0] if observed else resolve(OBSERVATION))
            types = {c.topic: c.msgtype for c in conns}
            recorder = BagRecorder(out, {**types, estimate_topic: "sensor_msgs/msg/PointCloud2"})
            for conn, stamp, data in reader.messages(connections=conns):
                recorder.write(conn.topic, stamp, data)
                msg = reader.deserialize(data, conn.msgtype)
                if contract_name(conn.topic) == RESET_BELIEF:
                    tracker.reset(stamp_to_ns(msg.stamp))
                    continue
                key = stamp_to_ns(msg.header.stamp)
                try:
                    log.add(conn.topic, msg)
                except MessageError as err:
                    print(f"skipping {conn.topic} {key}: {err}", file=sys.stderr)
                    continue
                if contract_name(conn.topic) == OBSERVATION:
                    pending.append((stamp, key, msg.header.frame_id, estimate_topic))
                elif contract_name(conn.topic) == PULL_EXECUTED:
                    tracker.on_pull(key, *log.executed[key])
                    answered = key
                ready = [p for p in pending if not estimator.needs_true_mesh or p[1] in log.true]
                for item in ready:
                    pending.remove(item)
                    received, k, frame_id, topic = item
                    if legacy and taken is not None and answered != taken:
                        tracker.reset()  # a new episode, as the estimator of that bag saw it
                    if tracker.stale(k) is not None:
                        continue
                    result = tracker.on_observation(k, log.observations[k], log.true.get(k))
                    taken = k
                    encoded = encode_mesh(result.mesh, ns_to_stamp(k), frame_id, result.covariance)
                    recorder.write(topic, received, serialize_message(encoded))
    finally:
        if recorder is not None:
            recorder.close()
    return dict(recorder.counts) if recorder is not None else {}
