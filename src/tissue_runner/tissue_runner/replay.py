"""``tissue-replay``: replay a recorded bag onto the graph, or re-estimate it offline.

Live: republish the recorded CDR bytes with their original timing (scaled by ``--rate``), for
the chosen topics, optionally remapped, so a recorded observation stream drives a new
estimator. Offline (``--offline-estimate OUT``): run an estimator on every observation of the
bag, without DDS, and write a new bag with the observations, true meshes (if recorded) and the
new estimates, at the recorded timestamps.
"""
from __future__ import annotations

import argparse
import importlib
import sys
import time
from pathlib import Path

from rosbags.highlevel import AnyReader

from tissue_sim.topics import MESH_ESTIMATE_TOPIC as MESH_ESTIMATE
from tissue_sim.topics import MESH_TRUE_TOPIC as MESH_TRUE
from tissue_sim.topics import OBSERVATION_TOPIC as OBSERVATION

from .recorder import TYPESTORE, BagRecorder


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


def replay_live(bag: Path, topics: list[str] | None, remaps: dict[str, str], rate: float,
                ros_args: list[str] | None = None) -> int:
    import rclpy

    from tissue_sim import interfaces as ifc

    qos = {ifc.TARGET_TOPIC: ifc.LATCHED}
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
                    pubs[c.topic] = node.create_publisher(message_class(c.msgtype),
                                                          remaps.get(c.topic, c.topic),
                                                          qos.get(c.topic, ifc.RELIABLE))
            time.sleep(1.0)  # let subscribers discover the publishers before the first message
            start_wall, start_bag = time.monotonic(), None
            for conn, stamp, data in reader.messages(connections=conns):
                start_bag = stamp if start_bag is None else start_bag
                due = start_wall + (stamp - start_bag) / 1e9 / rate
                delay = due - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                pubs[conn.topic].publish(bytes(data))
                sent += 1
            time.sleep(0.5)  # let the last messages leave before the publishers go away
        node.get_logger().info(f"replayed {sent} messages from {bag}")
        return 0
    except KeyboardInterrupt:
        return 130
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


def estimate_offline(bag: Path, out: Path, method: str, scenario: str,
                     model_path: str | None = None) -> dict[str, int]:
    """Re-estimate every observation of ``bag`` into the new bag ``out``; returns message counts."""
    from rclpy.serialization import deserialize_message, serialize_message
    from sensor_msgs.msg import PointCloud2

    from tissue_estimator.estimators import make_estimator
    from tissue_sim.codecs import (MessageError, decode_mesh, decode_observation, encode_mesh,
                                   stamp_to_ns)

    estimator = make_estimator(method, scenario, model_path)
    recorder = BagRecorder(out, {OBSERVATION: "sensor_msgs/msg/PointCloud2",
                                 MESH_TRUE: "sensor_msgs/msg/PointCloud2",
                                 MESH_ESTIMATE: "sensor_msgs/msg/PointCloud2"})
    true_meshes = {}
    pending = []  # observations waiting for their true mesh (oracle)
    try:
        with AnyReader([bag], default_typestore=TYPESTORE) as reader:
            conns = [c for c in reader.connections if c.topic in (OBSERVATION, MESH_TRUE)]
            for conn, stamp, data in reader.messages(connections=conns):
                recorder.write(conn.topic, stamp, data)
                msg = deserialize_message(bytes(data), PointCloud2)
                key = stamp_to_ns(msg.header.stamp)
                if conn.topic == MESH_TRUE:
                    try:
                        true_meshes[key] = decode_mesh(msg)
                    except MessageError as err:
                        print(f"skipping true mesh {key}: {err}", file=sys.stderr)
                        continue
                else:
                    try:
                        obs = decode_observation(msg).observation
                    except MessageError as err:
                        print(f"skipping observation {key}: {err}", file=sys.stderr)
                        continue
                    pending.append((stamp, key, obs, msg.header))
                ready = [p for p in pending if not estimator.needs_true_mesh or p[1] in true_meshes]
                for item in ready:
                    pending.remove(item)
                    rec_stamp, k, obs, header = item
                    mesh = estimator.estimate(obs, true_meshes.get(k))
                    recorder.write(MESH_ESTIMATE, rec_stamp,
                                   serialize_message(encode_mesh(mesh, header.stamp, header.frame_id)))
    finally:
        recorder.close()
    return dict(recorder.counts)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("bag", type=Path, help="rosbag2 folder (MCAP)")
    parser.add_argument("--rate", type=float, default=1.0, help="playback speed factor")
    parser.add_argument("--topics", nargs="+", help="replay only these topics (default: all)")
    parser.add_argument("--remap", nargs="+", default=[], metavar="FROM:=TO")
    parser.add_argument("--offline-estimate", type=Path, metavar="OUT",
                        help="re-estimate every observation into the new bag OUT, without DDS")
    parser.add_argument("--method", default="learned", help="estimator for --offline-estimate")
    parser.add_argument("--scenario", default="paper", help="scenario for --offline-estimate")
    parser.add_argument("--model-path", help="model file for --offline-estimate")
    args, ros_args = parser.parse_known_args(argv)
    if args.rate <= 0:
        parser.error("--rate must be > 0")
    if args.offline_estimate:
        counts = estimate_offline(args.bag, args.offline_estimate, args.method, args.scenario,
                                  args.model_path)
        print(f"wrote {args.offline_estimate}: {counts}")
        sys.exit(0)
    sys.exit(replay_live(args.bag, args.topics, _parse_remaps(args.remap), args.rate,
                         ros_args or None))


if __name__ == "__main__":
    main()
