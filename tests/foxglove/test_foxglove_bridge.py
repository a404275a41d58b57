"""tissue-foxglove against a running graph, through a client speaking the Foxglove WebSocket
protocol (tissue_foxglove.wsclient): the contract's channels as cdr / ros2msg, live messages
decoded with the advertised schemas, subscriptions only while a client watches, junk and slow
clients that stall nothing, no publishing into the graph, and a replay seen live."""
from __future__ import annotations

import os
import signal
import socket
import struct
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import PointCloud2

from conftest import NodeProcess, executable

from tissue_contract.codecs import decode_mesh, decode_mesh_covariance, stamp_to_ns
from tissue_foxglove.channels import CONTRACT_CHANNELS, message_definition
from tissue_foxglove.wsclient import Decoder, FoxgloveClient, MessageData


pytestmark = pytest.mark.graph
"""Starts node processes or studies: the graph tier (tests/conftest.py)."""


TOPICS = {f"/{spec.name}" for spec in CONTRACT_CHANNELS}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for_log(node: NodeProcess, text: str, timeout: float = 30.0) -> None:
    deadline = time.monotonic() + timeout
    while text not in node.log():
        assert node.alive(), node.log()
        assert time.monotonic() < deadline, f"no {text!r} in:\n{node.log()}"
        time.sleep(0.1)


def start_bridge(log_dir: Path, *params: str) -> tuple[NodeProcess, str]:
    port = free_port()
    args = ["--ros-args", "-p", f"port:={port}"] + [a for p in params for a in ("-p", p)]
    bridge = NodeProcess("tissue-foxglove", args, log_dir)
    wait_for_log(bridge, "serving the graph")
    return bridge, f"ws://127.0.0.1:{port}"


def connect(url: str, **kwargs) -> FoxgloveClient:
    client = FoxgloveClient(url, **kwargs)
    client.wait_for(lambda: TOPICS <= {c["topic"] for c in client.channels.values()}, 10,
                    "every channel advertised")
    return client


def receive(url: str, topic: str, count: int, timeout: float, what: str) -> list[MessageData]:
    """``count`` messages of ``topic`` received by a viewer of its own, which then leaves."""
    viewer = connect(url)
    try:
        channel = viewer.channel_by_topic(topic)
        assert channel is not None
        viewer.subscribe([channel["id"]])
        received: list[MessageData] = []
        viewer.wait_for(lambda: len(received) >= count, timeout, what, received.append)
        return received
    finally:
        viewer.close()


def rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    raise AssertionError("no VmRSS")


@dataclass
class Live:
    bridge: NodeProcess
    url: str
    graph: subprocess.Popen


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    """A bridge (started first, so it is idle while the graph comes up) and a graph that runs
    two-step gaussian episodes (estimates with covariances) until the module is done."""
    tmp = tmp_path_factory.mktemp("foxglove")
    bridge, url = start_bridge(tmp)
    log = open(tmp / "graph.log", "wb")
    graph = subprocess.Popen([executable("tissue-graph"), "--episodes", "100000", "--steps", "2",
                              "--method", "gaussian", "--output", str(tmp / "run"), "--quiet"],
                             stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        yield Live(bridge, url, graph)
    finally:
        if graph.poll() is None:
            os.killpg(graph.pid, signal.SIGINT)
            try:
                graph.wait(60)
            except subprocess.TimeoutExpired:
                os.killpg(graph.pid, signal.SIGKILL)
                graph.wait()
        log.close()
        # Ctrl-C ends it cleanly (stop() kills it after 10 s: -9) with clients connected.
        assert bridge.stop() == 0


def bridge_endpoints(client, kind: str) -> set[str]:
    """The bridge's subscriptions (``sub``) or publishers in the graph, as ``client`` sees it."""
    client.spin_until(lambda: "tissue_foxglove" in client.node.get_node_names(), 20, "the bridge")
    get = (client.node.get_subscriber_names_and_types_by_node if kind == "sub"
           else client.node.get_publisher_names_and_types_by_node)
    return {name for name, _ in get("tissue_foxglove", "/")}


def test_an_idle_bridge_subscribes_to_nothing_and_follows_its_clients(live, client):
    bridge_endpoints(client, "sub")
    client.spin_for(1.0)
    assert not {t for t in bridge_endpoints(client, "sub") if t.startswith("/tissue/")}
    viewer = connect(live.url)
    try:
        markers = viewer.channel_by_topic("/tissue/markers")
        assert markers is not None
        sub = viewer.subscribe([markers["id"]])
        client.spin_until(lambda: "/tissue/markers" in bridge_endpoints(client, "sub"), 20,
                          "the bridge's markers subscription")
        viewer.unsubscribe(sub)
        client.spin_until(lambda: "/tissue/markers" not in bridge_endpoints(client, "sub"), 20,
                          "the subscription to go")
    finally:
        viewer.close()


def test_a_client_sees_the_contract_and_decodes_live_messages(live, client):
    viewer = connect(live.url)
    try:
        assert viewer.subprotocol == "foxglove.sdk.v1"
        assert viewer.server_info["capabilities"] == []  # no clientPublish: nothing goes in
        by_topic = {c["topic"]: c for c in viewer.channels.values()}
        for spec in CONTRACT_CHANNELS:
            channel = by_topic[f"/{spec.name}"]
            assert (channel["encoding"], channel["schemaEncoding"]) == ("cdr", "ros2msg")
            assert channel["schemaName"] == spec.msgtype
            assert channel["schema"] == message_definition(spec.msgtype)
        decoders = {c["id"]: Decoder(c) for c in viewer.channels.values()}
        viewer.subscribe(decoders)
        got: dict[str, list[tuple[MessageData, object]]] = {}

        def keep(data: MessageData) -> None:
            channel = viewer.subscriptions[data.subscription]
            got.setdefault(viewer.topic_of(data), []).append((data, decoders[channel].decode(data.payload)))

        wanted = {"/tissue/observation": 3, "/tissue/mesh_estimate": 3, "/tissue/pull_command": 3,
                  "/tissue/markers": 3, "/tissue/mesh_true": 3, "/tissue/target": 1}
        viewer.wait_for(lambda: all(len(got.get(t, [])) >= n for t, n in wanted.items()), 60,
                        "live messages of each", keep)
        # A second viewer of the latched target, while the first still watches it, gets it too.
        receive(live.url, "/tissue/target", 1, 20, "the target")
    finally:
        viewer.close()
    now = time.time_ns()
    for data, _ in got["/tissue/observation"]:
        assert abs(now - data.log_time) < 120e9  # receive time, ns since the epoch
    _, obs = got["/tissue/observation"][-1]
    assert obs.width == 40 and [f.name for f in obs.fields] == ["x", "y", "z", "vertex_index"]
    data, est = got["/tissue/mesh_estimate"][-1]
    assert est.height * est.width == 900 and est.header.frame_id == "tissue"
    # The same bytes, through the project's codecs: 900 finite vertices and their covariances.
    msg = deserialize_message(data.payload, PointCloud2)
    assert decode_mesh(msg).reshape(-1, 2).shape == (900, 2)
    cov = decode_mesh_covariance(msg)
    assert cov is not None and np.isfinite(cov).all()
    _, pull = got["/tissue/pull_command"][-1]
    assert len(pull.poses) >= 2
    assert stamp_to_ns(pull.header.stamp) in {stamp_to_ns(m.header.stamp)
                                              for _, m in got["/tissue/observation"]} | {
        stamp_to_ns(m.header.stamp) for _, m in got["/tissue/mesh_estimate"]}
    _, markers = got["/tissue/markers"][-1]
    assert {m.ns for m in markers.markers} == {"target", "mesh_true", "mesh_estimate", "pull"}
    _, target = got["/tissue/target"][0]  # latched: sent before the viewer came
    assert len(target.polygon.points) == 4
    # The bridge never became a publisher in the graph.
    assert bridge_endpoints(client, "pub") <= {"/rosout", "/parameter_events"}


def test_junk_clients_leave_the_bridge_and_the_graph_running(live, client):
    host, port = live.url.removeprefix("ws://").split(":")
    with socket.create_connection((host, int(port))) as raw:  # not even a handshake
        raw.sendall(os.urandom(4096))
    with socket.create_connection((host, int(port))) as raw:  # a handshake cut short
        raw.sendall(b"GET / HTTP/1.1\r\nHost: x\r\nUpgrade: websocket\r\nSec-WebSocket-Ver")
    junk = connect(live.url)
    junk.send("not json")
    junk.send({"op": "nonsense"})
    junk.send(b"\x99junk")
    junk.send(struct.pack("<BI", 1, 1) + b"client message data on a channel never advertised")
    junk.send({"op": "subscribe", "subscriptions": [{"id": 1, "channelId": 99999}]})
    junk.send({"op": "advertise", "channels": [{"id": 1, "topic": "/tissue/pull_command",
                                                "encoding": "cdr", "schemaName": "nav_msgs/msg/Path"}]})
    junk.wait_for(lambda: any("clientPublish" in s["message"] for s in junk.statuses), 10,
                  "the refusal of the advertisement")
    assert len(junk.statuses) >= 4 and {s["level"] for s in junk.statuses} == {2}  # errors
    # Then a frame announced as 1 MB, masked as a client's must be, cut off after 3 bytes.
    junk.ws.socket.sendall(b"\x82\xff" + struct.pack(">Q", 1 << 20) + b"mask" + b"abc")
    junk.ws.socket.close()
    client.spin_for(0.5)
    assert live.bridge.alive() and live.graph.poll() is None
    assert "Invalid message from" in live.bridge.log()
    receive(live.url, "/tissue/observation", 10, 30, "ten new observations")
    assert bridge_endpoints(client, "pub") <= {"/rosout", "/parameter_events"}
    assert live.bridge.alive() and live.graph.poll() is None


def test_a_slow_client_stalls_neither_the_graph_nor_the_bridge(live):
    """A client that stops reading (a 4 kB socket buffer): the SDK keeps at most ``backlog`` (128)
    messages for it and drops the oldest; another client keeps getting the graph's messages."""
    host, port = live.url.removeprefix("ws://").split(":")
    sock = socket.create_connection((host, int(port)))
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    slow = connect(live.url, sock=sock, max_queue=1)
    fast = connect(live.url)
    try:
        fast_obs = fast.channel_by_topic("/tissue/observation")
        assert fast_obs is not None
        fast.subscribe(fast.channels)
        before: list[MessageData] = []
        fast.wait_for(lambda: len(before) >= 30, 30, "observations before", before.append)
        rss_before = rss_mb(live.bridge.proc.pid)
        slow_subs = slow.subscribe(slow.channels)  # ... and then it reads nothing
        during: list[MessageData] = []
        size = [0]

        def count(data: MessageData) -> None:
            during.append(data)
            size[0] += len(data.payload)

        # Until 40 MB went by (at least 4 s, at most 30 s: the graph is slower on a loaded machine)
        start = time.monotonic()
        fast.wait_for(lambda: time.monotonic() - start > 4.0 and size[0] > 40e6
                      or time.monotonic() - start > 30.0, 40, "40 MB", count)
        rss_during = rss_mb(live.bridge.proc.pid)
        slow.unsubscribe(slow_subs)
        queued: list[MessageData] = []
        while (msg := slow.recv(2.0)) is not None:
            if isinstance(msg, MessageData):
                queued.append(msg)
    finally:
        slow.close()
        fast.close()
    during_bytes = sum(len(m.payload) for m in during)
    figures = (f"{len(during)} messages, {during_bytes / 1e6:.1f} MB to the fast client; "
               f"{len(queued)} to the slow one; bridge RSS {rss_before:.0f} -> {rss_during:.0f} MB")
    assert during_bytes > 20e6, figures  # else too slow a graph to tell
    # What reached the slow client is its queue and the sockets' buffers, not all that went by.
    assert len(queued) < 0.5 * len(during), figures
    assert rss_during - rss_before < 0.5 * during_bytes / 1e6, figures
    assert "outbox for client" in live.bridge.log()
    observations = sum(1 for m in during if fast.topic_of(m) == "/tissue/observation")
    assert observations > 40, observations  # the graph went on, and the fast client got it
    assert live.bridge.alive() and live.graph.poll() is None
