"""tissue_foxglove.relay without a graph: in front of a real foxglove-sdk server, a client offering
either name of the protocol (or both) connects, gets the name it offered, and receives what the
server logs; a client offering neither gets the SDK's refusal; junk is dropped and logged."""
from __future__ import annotations

import socket
import time
from collections.abc import Iterator

import foxglove
import pytest
from websockets.datastructures import Headers
from websockets.exceptions import InvalidStatus
from websockets.http11 import Request, Response

from tissue_foxglove.relay import (LEGACY_SUBPROTOCOL, SDK_SUBPROTOCOL, Relay, client_response,
                                   offered, upstream_request)
from tissue_foxglove.wsclient import FoxgloveClient, MessageData


@pytest.fixture
def relayed() -> Iterator[tuple[str, foxglove.Channel, list[str], list[str]]]:
    context = foxglove.Context()
    channel = foxglove.Channel("/t", message_encoding="json", context=context)
    server = foxglove.start_server(name="relay test", host="127.0.0.1", port=0, context=context)
    infos: list[str] = []
    warnings: list[str] = []
    relay = Relay("127.0.0.1", 0, ("127.0.0.1", server.port), infos.append, warnings.append)
    try:
        yield f"ws://127.0.0.1:{relay.port}", channel, infos, warnings
    finally:
        relay.stop()
        server.stop()


def receive_one(client: FoxgloveClient, channel: foxglove.Channel) -> bytes:
    client.wait_for(lambda: client.channel_by_topic("/t") is not None, 10, "the advertisement")
    client.subscribe([client.channel_by_topic("/t")["id"]])
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline:
        channel.log(b'{"n": 1}')  # until the subscription has reached the server
        msg = client.recv(0.2)
        if isinstance(msg, MessageData):
            return msg.payload
    raise AssertionError("no message through the relay")


@pytest.mark.parametrize("subprotocols, answer", [
    ((LEGACY_SUBPROTOCOL,), LEGACY_SUBPROTOCOL),  # Studio 1.x, ws-protocol 0.8
    ((SDK_SUBPROTOCOL,), SDK_SUBPROTOCOL),        # foxglove-sdk clients, Foxglove 2.x
    ((SDK_SUBPROTOCOL, LEGACY_SUBPROTOCOL), SDK_SUBPROTOCOL),
    ((LEGACY_SUBPROTOCOL, SDK_SUBPROTOCOL), SDK_SUBPROTOCOL),  # the SDK's choice stands
])
def test_either_name_connects_and_gets_the_name_it_offered(relayed, subprotocols, answer):
    url, channel, infos, _ = relayed
    client = FoxgloveClient(url, subprotocols=subprotocols)
    try:
        assert client.subprotocol == answer
        assert client.server_info["name"] == "relay test"
        assert receive_one(client, channel) == b'{"n": 1}'
    finally:
        client.close()
    assert any(f"{', '.join(subprotocols)} offered" in line for line in infos), infos


def test_a_client_offering_neither_name_gets_the_sdks_refusal(relayed):
    url, _, _, _ = relayed
    with pytest.raises(InvalidStatus, match="400"):
        FoxgloveClient(url, subprotocols=("something.else",))


def test_junk_is_dropped_with_a_warning_and_the_relay_serves_on(relayed):
    url, channel, _, warnings = relayed
    port = int(url.rsplit(":", 1)[1])
    for junk in (b"\x00\xff" * 100 + b"\r\n\r\n", b"GET / HTTP/1.1\r\nHost: x\r\n"):
        with socket.create_connection(("127.0.0.1", port), timeout=5) as s:
            s.sendall(junk)
            s.shutdown(socket.SHUT_WR)  # a handshake cut short
            assert s.recv(100) == b""  # closed, nothing answered
    deadline = time.monotonic() + 5
    while len(warnings) < 2 and time.monotonic() < deadline:
        time.sleep(0.05)
    assert len(warnings) == 2 and all("no WebSocket handshake" in w for w in warnings), warnings
    client = FoxgloveClient(url, subprotocols=(LEGACY_SUBPROTOCOL,))
    try:
        assert receive_one(client, channel) == b'{"n": 1}'
    finally:
        client.close()


def test_only_the_subprotocol_header_is_renamed():
    headers = Headers([("Host", "x"), ("Sec-WebSocket-Protocol", f"{LEGACY_SUBPROTOCOL}, other"),
                       ("Sec-WebSocket-Key", "k")])
    assert offered(headers) == [LEGACY_SUBPROTOCOL, "other"]
    request, answer_as = upstream_request(Request("/", headers))
    assert answer_as == LEGACY_SUBPROTOCOL
    assert request.headers.get_all("Sec-WebSocket-Protocol") == [SDK_SUBPROTOCOL]
    assert (request.headers["Host"], request.headers["Sec-WebSocket-Key"]) == ("x", "k")
    response = Response(101, "Switching Protocols",
                        Headers([("Sec-WebSocket-Protocol", SDK_SUBPROTOCOL),
                                 ("Sec-WebSocket-Accept", "a")]))
    renamed = client_response(response, answer_as)
    assert renamed.headers.get_all("Sec-WebSocket-Protocol") == [LEGACY_SUBPROTOCOL]
    assert renamed.headers["Sec-WebSocket-Accept"] == "a"
    assert client_response(response, None) is response
    untouched = Request("/", Headers([("Sec-WebSocket-Protocol", SDK_SUBPROTOCOL)]))
    assert upstream_request(untouched) == (untouched, None)
