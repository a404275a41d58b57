"""Live replay: republish a recorded bag's CDR bytes onto DDS in recorded order with their
original timing (scaled by ``rate``), for the chosen topics, optionally remapped, so a recorded
observation stream drives a new estimator. Reliable topics are published reliable, keeping
every message until it is acknowledged, so none is lost; ``markers`` also publishes the runner's
markers, regenerated from the replayed meshes and pulls."""
from __future__ import annotations

import time
from pathlib import Path

from rosbags.highlevel import AnyReader

from tissue_contract.runtime.lifetime import INTERRUPTED
from tissue_contract.message_types import message_class
from tissue_contract.qos import latched
from tissue_contract.topics import (FRAME_ID, MARKERS_TOPIC, OBSERVATION_TOPIC,
                                    RESET_BELIEF_TOPIC, TARGET_TOPIC, contract_name)
from tissue_record.bag.steplog import DECODED_TOPICS
from tissue_record.bag.typestore import TYPESTORE

from ..markers import MarkerReplay


def replay_live(bag: Path, topics: list[str] | None, remaps: dict[str, str], rate: float,
                ros_args: list[str] | None = None, wait: float = 5.0,
                markers: bool = False, resets: bool = True) -> int:
    """Republish the bag's messages; ``ros_args`` is the command line rclpy reads (program
    name first), e.g. ``[prog, "--ros-args", "-r", "__ns:=/left_arm"]``. Publishing starts once
    every topic has a subscriber, or after ``wait`` seconds (DDS discovery takes a moment, and
    messages sent before it are lost). ``markers``: also publish the markers the runner drew,
    regenerated after each replayed pull command. ``resets``: with observations, also replay
    the bag's ``tissue/reset_belief`` (``_belief_resets``)."""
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
            if resets:
                conns += _belief_resets(reader.connections, conns)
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
        return INTERRUPTED
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


def _belief_resets(connections: list, chosen: list) -> list:
    """The bag's belief resets of the namespaces whose observations ``chosen`` replays, unless
    chosen already: an estimator that has run took frames newer than the bag's, and would drop
    every replayed frame as older than its last reset; the bag's own resets, older than what it
    took, start its stamps over (``fusion.BeliefFilter.reset``), episode by episode as
    recorded."""
    observed = {c.topic[: -len(OBSERVATION_TOPIC)] for c in chosen
                if contract_name(c.topic) == OBSERVATION_TOPIC}
    return [c for c in connections if c not in chosen
            and contract_name(c.topic) == RESET_BELIEF_TOPIC
            and c.topic[: -len(RESET_BELIEF_TOPIC)] in observed]
