"""``tissue-replay``: replay a recorded bag onto the graph, re-estimate it offline, or reindex it.

Live: republish the recorded CDR bytes in recorded order with their original timing (scaled by
``--rate``), for the chosen topics, optionally remapped, so a recorded observation stream drives
a new estimator; reliable topics are published reliable, keeping every message until it is
acknowledged, so none is lost; ``--markers`` also publishes the runner's markers, regenerated
from the replayed meshes and pulls. ``--reindex``: rebuild a bag whose runner was killed
(``reindex.reindex``). Offline (``--offline-estimate OUT``): run an estimator on every
observation of the bag, without DDS, and write a new bag with the observations, true meshes (if
recorded) and the new estimates, at the recorded timestamps.
"""
from __future__ import annotations

import argparse
import importlib
import sys
import time
from pathlib import Path

from rosbags.highlevel import AnyReader

from tissue_contract.codecs import MessageError, encode_mesh, ns_to_stamp, stamp_to_ns
from tissue_contract.qos import latched
from tissue_contract.topics import FRAME_ID, MARKERS_TOPIC
from tissue_contract.topics import MESH_ESTIMATE_TOPIC as MESH_ESTIMATE
from tissue_contract.topics import MESH_TRUE_TOPIC as MESH_TRUE
from tissue_contract.topics import OBSERVATION_TOPIC as OBSERVATION
from tissue_contract.topics import PULL_EXECUTED_TOPIC as PULL_EXECUTED
from tissue_contract.topics import TARGET_TOPIC, contract_name, resolve
from tissue_estimator.estimators import METHODS, make_estimator
from tissue_estimator.fusion import FusionTracker
from tissue_model.scenarios import SCENARIOS

from .markers import MarkerReplay
from .recorder import TYPESTORE, BagRecorder
from .reindex import METADATA, reindex
from .steplog import DECODED_TOPICS, StepLog


def message_class(type_name: str) -> type:
    """'sensor_msgs/msg/PointCloud2' -> the rclpy message class."""
    package, kind, name = type_name.split("/")
    return getattr(importlib.import_module(f"{package}.{kind}"), name)


def _parse_remaps(remaps: list[str]) -> dict[str, str]:
    out = {}
    for item in remaps:
        if ":=" not in item:
            raise SystemExit(f"--remap expects FROM:=TO, got {item!r}")
        src, dst = item.split(":=", 1)
        out[src] = dst
    return out


def split_ros_args(argv: list[str]) -> tuple[list[str], list[str]]:
    """(our arguments, the ROS ones): each ``--ros-args`` section runs to a ``--`` or the end.

    Unlike ``rclpy.utilities.remove_ros_args`` this keeps our own ``--remap FROM:=TO`` values,
    which rcl would take for (deprecated) bare remapping rules."""
    ours: list[str] = []
    ros: list[str] = []
    k = 0
    while k < len(argv):
        if argv[k] != "--ros-args":
            ours.append(argv[k])
            k += 1
            continue
        end = argv.index("--", k + 1) if "--" in argv[k + 1:] else len(argv)
        ros += argv[k:end]
        k = end + 1
    return ours, ros


def replay_live(bag: Path, topics: list[str] | None, remaps: dict[str, str], rate: float,
                ros_args: list[str] | None = None, wait: float = 5.0,
                markers: bool = False) -> int:
    """Republish the bag's messages; ``ros_args`` is the command line rclpy reads (program
    name first), e.g. ``[prog, "--ros-args", "-r", "__ns:=/left_arm"]``. Publishing starts once
    every topic has a subscriber, or after ``wait`` seconds (DDS discovery takes a moment, and
    messages sent before it are lost). ``markers``: also publish the markers the runner drew,
    regenerated after each replayed pull command."""
    import rclpy
    from rclpy.duration import Duration
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from visualization_msgs.msg import MarkerArray

    # Reliable and KEEP_ALL: a burst at a high --rate waits for acknowledgements instead of
    # overwriting unacknowledged messages (KEEP_LAST 10 would drop them).
    keep_all = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE)
    rclpy.init(args=ros_args)
    node = rclpy.create_node("tissue_replay")
    sent = 0
    try:
        with AnyReader([bag], default_typestore=TYPESTORE) as reader:
            conns = [c for c in reader.connections if topics is None or c.topic in topics]
            if not conns:
                node.get_logger().error(f"no matching topics in {bag}: has "
                                        f"{sorted({c.topic for c in reader.connections})}")
                return 2
            pubs = {}
            for c in conns:
                if c.topic not in pubs:
                    qos = latched() if contract_name(c.topic) == TARGET_TOPIC else keep_all
                    pubs[c.topic] = node.create_publisher(message_class(c.msgtype),
                                                          remaps.get(c.topic, c.topic), qos)
            regenerated = MarkerReplay(FRAME_ID) if markers else None
            marker_pub = (node.create_publisher(MarkerArray, MARKERS_TOPIC, keep_all)
                          if markers else None)
            deadline = time.monotonic() + wait
            while (time.monotonic() < deadline
                   and not all(pub.get_subscription_count() for pub in pubs.values())):
                time.sleep(0.05)
            time.sleep(0.5)  # the subscribers match this publisher shortly after it matches them
            start_wall, start_bag = time.monotonic(), None
            # The markers are drawn from the meshes, pulls and target even where not replayed.
            read = conns + ([c for c in reader.connections if c not in conns
                             and contract_name(c.topic) in DECODED_TOPICS] if markers else [])
            for conn, stamp, data in reader.messages(connections=read):
                start_bag = stamp if start_bag is None else start_bag
                due = start_wall + (stamp - start_bag) / 1e9 / rate
                delay = due - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                if conn.topic in pubs:
                    pubs[conn.topic].publish(bytes(data))
                    sent += 1
                if regenerated is not None and marker_pub is not None:
                    drawn = regenerated.add(conn.topic, reader.deserialize(data, conn.msgtype))
                    if drawn is not None:
                        marker_pub.publish(drawn)
            # Every reliable message acknowledged before the publishers go away.
            for pub in [*pubs.values(), *([marker_pub] if marker_pub else [])]:
                pub.wait_for_all_acked(Duration(seconds=5))
        node.get_logger().info(f"replayed {sent} messages from {bag}")
        return 0
    except KeyboardInterrupt:
        return 130
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


def _estimate_topic(observation_topic: str) -> str:
    """The estimate topic beside a recorded observation topic, in the same namespace."""
    return observation_topic[: -len(OBSERVATION.lstrip("/"))] + MESH_ESTIMATE.lstrip("/")


def estimate_offline(bag: Path, out: Path, method: str, scenario: str,
                     model_path: str | None = None) -> dict[str, int]:
    """Re-estimate every observation of ``bag`` into the new bag ``out``; returns message counts.

    Observations, true meshes and executed pulls are copied as recorded; each estimate is
    written at its observation's receive time (the oracle's once the true mesh of its stamp has
    arrived), with its covariance. A fusing method fuses the recorded executed pulls as the node
    does (``FusionTracker``). Messages the codecs refuse are skipped with a line on stderr.
    """
    from rclpy.serialization import serialize_message

    estimator = make_estimator(method, scenario, model_path)
    tracker = FusionTracker(estimator)
    log = StepLog()
    recorder: BagRecorder | None = None
    pending: list[tuple[int, int, str, str]] = []  # (receive time, stamp, frame, topic)
    try:
        with AnyReader([bag], default_typestore=TYPESTORE) as reader:
            conns = [c for c in reader.connections
                     if contract_name(c.topic) in (OBSERVATION, MESH_TRUE, PULL_EXECUTED)]
            observed = [c.topic for c in conns if contract_name(c.topic) == OBSERVATION]
            estimate_topic = _estimate_topic(observed[0] if observed else resolve(OBSERVATION))
            types = {c.topic: c.msgtype for c in conns}
            recorder = BagRecorder(out, {**types, estimate_topic: "sensor_msgs/msg/PointCloud2"})
            for conn, stamp, data in reader.messages(connections=conns):
                recorder.write(conn.topic, stamp, data)
                msg = reader.deserialize(data, conn.msgtype)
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
                ready = [p for p in pending if not estimator.needs_true_mesh or p[1] in log.true]
                for item in ready:
                    pending.remove(item)
                    received, k, frame_id, topic = item
                    result = tracker.on_observation(k, log.observations[k], log.true.get(k))
                    encoded = encode_mesh(result.mesh, ns_to_stamp(k), frame_id, result.covariance)
                    recorder.write(topic, received, serialize_message(encoded))
    finally:
        if recorder is not None:
            recorder.close()
    return dict(recorder.counts) if recorder is not None else {}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, allow_abbrev=False,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("bag", type=Path, help="rosbag2 folder (MCAP)")
    parser.add_argument("--rate", type=float, default=1.0, help="playback speed factor")
    parser.add_argument("--topics", nargs="+", help="replay only these topics (default: all)")
    parser.add_argument("--remap", nargs="+", default=[], metavar="FROM:=TO")
    parser.add_argument("--wait", type=float, default=5.0,
                        help="seconds to wait for a subscriber on every topic before replaying")
    parser.add_argument("--offline-estimate", type=Path, metavar="OUT",
                        help="re-estimate every observation into the new bag OUT, without DDS")
    parser.add_argument("--method", default=METHODS[0], choices=METHODS,
                        help="estimator for --offline-estimate")
    parser.add_argument("--scenario", default="paper", choices=list(SCENARIOS),
                        help="scenario for --offline-estimate")
    parser.add_argument("--model-path", help="model file for --offline-estimate")
    parser.add_argument("--markers", action="store_true",
                        help="also publish the runner's markers, regenerated from the replay")
    parser.add_argument("--reindex", action="store_true",
                        help="rebuild the summary and metadata.yaml of a bag whose runner was "
                             "killed, from its complete records; nothing is replayed")
    ours, ros = split_ros_args(sys.argv[1:] if argv is None else argv)
    args = parser.parse_args(ours)
    if args.rate <= 0:
        parser.error("--rate must be > 0")
    if args.reindex:
        try:
            result = reindex(args.bag)
        except (OSError, ValueError) as err:
            parser.error(str(err))
        print(f"reindexed {args.bag}: {result.counts} (stopped at {result.stopped}, "
              f"{result.dropped_bytes} bytes of cut-off tail dropped)")
        sys.exit(0)
    if not (args.bag / METADATA).is_file():
        hint = " (a killed runner's? tissue-replay --reindex rebuilds it)" if any(
            args.bag.glob("*.mcap")) else ""
        parser.error(f"{args.bag} is not a bag folder (no {METADATA}){hint}")
    if args.offline_estimate:
        counts = estimate_offline(args.bag, args.offline_estimate, args.method, args.scenario,
                                  args.model_path)
        print(f"wrote {args.offline_estimate}: {counts}")
        sys.exit(0)
    sys.exit(replay_live(args.bag, args.topics, _parse_remaps(args.remap), args.rate,
                         [parser.prog, *ros], args.wait, args.markers))


if __name__ == "__main__":
    main()
