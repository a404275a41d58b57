"""tissue-foxglove as a node: bad parameters are one FATAL line, a signal stops it cleanly,
client publishing is off unless asked for (and then only onto the contract's topics), and a
``tissue-replay --markers`` is seen live through the bridge at the replay's rate."""
from __future__ import annotations

import os
import signal
import struct
import subprocess

import numpy as np
import pytest
from nav_msgs.msg import Path as PathMsg
from rclpy.serialization import serialize_message
from rosbags.highlevel import AnyReader

from conftest import executable
from test_foxglove_bridge import connect, free_port, start_bridge, wait_for_log

from tissue_contract import qos
from tissue_contract.codecs import decode_pull, encode_pull, ns_to_stamp
from tissue_foxglove.wsclient import Decoder, FoxgloveClient, MessageData
from tissue_record.bag.typestore import TYPESTORE


pytestmark = pytest.mark.graph
"""Starts node processes or studies: the graph tier (tests/conftest.py)."""


@pytest.mark.parametrize("params, reason", [
    (["port:=70000"], "port must be an integer in [0, 65535]"),
    (["backlog:=0"], "backlog must be an integer >= 1"),
    (["port:=abc"], "parameter 'port'"),
])
def test_a_bad_parameter_is_one_fatal_line_and_exit_1(params, reason, tmp_path):
    args = [executable("tissue-foxglove"), "--ros-args"] + [a for p in params for a in ("-p", p)]
    proc = subprocess.run(args, capture_output=True, text=True, timeout=60,
                          env={**os.environ, "ROS_LOG_DIR": str(tmp_path / "log")})
    out = proc.stdout + proc.stderr
    fatal = [line for line in out.splitlines() if "FATAL" in line]
    assert proc.returncode == 1 and len(fatal) == 1 and reason in fatal[0], out
    assert "Traceback" not in out


def test_a_taken_port_is_a_fatal_line_and_sigterm_stops_cleanly(tmp_path):
    first, url = start_bridge(tmp_path)
    port = url.rsplit(":", 1)[1]
    proc = subprocess.run([executable("tissue-foxglove"), "--ros-args", "-p", f"port:={port}"],
                          capture_output=True, text=True, timeout=60)
    out = proc.stdout + proc.stderr
    fatal = [line for line in out.splitlines() if "FATAL" in line]
    assert proc.returncode == 1 and len(fatal) == 1 and f"cannot serve on 127.0.0.1:{port}" in fatal[0]
    assert first.stop(signal.SIGTERM) == 0
    assert "stopped; forwarded 0 messages" in first.log() and "Traceback" not in first.log()


def test_client_publishing_is_an_option_limited_to_the_contract_topics(start_node, client, tmp_path):
    port = free_port()
    bridge = start_node("tissue-foxglove", "--ros-args", "-p", f"port:={port}", "-p",
                        "client_publish:=true", "-r", "__ns:=/fgpub")
    wait_for_log(bridge, "client publishing on")
    received: list = []
    client.node.create_subscription(PathMsg, "/fgpub/tissue/pull_command", received.append,
                                    qos.reliable())
    viewer = FoxgloveClient(f"ws://127.0.0.1:{port}")
    try:
        assert "clientPublish" in viewer.server_info["capabilities"]
        viewer.send({"op": "advertise", "channels": [
            {"id": 1, "topic": "/fgpub/tissue/pull_command", "encoding": "cdr",
             "schemaName": "nav_msgs/msg/Path"},
            {"id": 2, "topic": "/fgpub/tissue/pull_command_typo", "encoding": "cdr",
             "schemaName": "nav_msgs/msg/Path"},
            {"id": 3, "topic": "/fgpub/tissue/target", "encoding": "json",
             "schemaName": "geometry_msgs/msg/PolygonStamped"}]})
        client.spin_until(lambda: client.node.count_publishers("/fgpub/tissue/pull_command") == 1,
                          20, "the bridge's publisher")
        client.spin_for(1.0)  # the reader and the writer match both ways
        pull = encode_pull(np.array([0.4, 0.5]), np.array([0.45, 0.7]), ns_to_stamp(42), "tissue")
        viewer.send(struct.pack("<BI", 1, 1) + serialize_message(pull))
        viewer.send(struct.pack("<BI", 1, 2) + serialize_message(pull))
        client.spin_until(lambda: len(received) >= 1, 20, "the client's pull")
        grasp, release = decode_pull(received[0])
        assert np.allclose(grasp, [0.4, 0.5]) and np.allclose(release, [0.45, 0.7])
        publishers = {name for name, _ in client.node.get_publisher_names_and_types_by_node(
            "tissue_foxglove", "/fgpub")}
        assert publishers == {"/fgpub/tissue/pull_command", "/rosout", "/parameter_events"}
        assert "may not publish /fgpub/tissue/pull_command_typo" in bridge.log()
        viewer.send({"op": "unadvertise", "channelIds": [1]})
        client.spin_until(lambda: client.node.count_publishers("/fgpub/tissue/pull_command") == 0,
                          20, "the publisher to go")
    finally:
        viewer.close()


def test_a_replay_with_markers_is_seen_live_at_its_rate(recorded, tmp_path):
    rate = 0.05
    with AnyReader([recorded], default_typestore=TYPESTORE) as reader:
        times = {}
        for conn, t, _ in reader.messages():
            times.setdefault(conn.topic, []).append(t)
    bridge, url = start_bridge(tmp_path)
    viewer = connect(url)
    replay = None
    try:
        decoders = {c["id"]: Decoder(c) for c in viewer.channels.values()}
        viewer.subscribe(decoders)
        got: dict[str, list[MessageData]] = {}
        replay = subprocess.Popen([executable("tissue-replay"), str(recorded), "--markers",
                                   "--rate", str(rate)], stdout=subprocess.PIPE,
                                  stderr=subprocess.STDOUT)
        viewer.wait_for(lambda: replay.poll() is not None, 90, "the replay to end",
                        lambda d: got.setdefault(viewer.topic_of(d), []).append(d))
        pulls = len(times["/tissue/pull_command"])
        viewer.wait_for(lambda: len(got.get("/tissue/markers", [])) >= pulls, 5, "the last markers",
                        lambda d: got.setdefault(viewer.topic_of(d), []).append(d))
    finally:
        viewer.close()
        if replay is not None and replay.poll() is None:
            replay.kill()
        bridge.stop()
    assert replay.returncode == 0, replay.stdout.read().decode()[-2000:] if replay.stdout else ""
    for topic in ("/tissue/observation", "/tissue/mesh_true", "/tissue/pull_command"):
        assert len(got[topic]) == len(times[topic]), topic
    markers = [decoders[viewer.subscriptions[d.subscription]].decode(d.payload)
               for d in got["/tissue/markers"]]
    assert len(markers) == len(times["/tissue/pull_command"])  # one set per replayed pull
    assert {m.ns for m in markers[-1].markers} == {"target", "mesh_true", "mesh_estimate", "pull"}
    # At the replay's rate: the viewer's receive times span the recorded span / rate. That
    # span is as short as the machine that recorded it was fast (0.48 s measured), so the
    # bounds have an absolute part too: a replay can only fall behind its schedule (on a loaded
    # machine it stretches), and one that ignored --rate would span 1/20 of it.
    seen = [d.log_time for d in got["/tissue/observation"]]
    scheduled = (times["/tissue/observation"][-1] - times["/tissue/observation"][0]) / rate
    span = seen[-1] - seen[0]
    assert 0.8 * scheduled - 0.05e9 < span < 1.5 * scheduled + 0.25e9, (span, scheduled)
    assert span > 5 * scheduled * rate, (span, scheduled)  # slowed down, however short
