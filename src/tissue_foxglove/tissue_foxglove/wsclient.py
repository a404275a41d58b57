"""A minimal client of the Foxglove WebSocket protocol (``websockets``, no rclpy), as Foxglove's
app speaks it: for tests, benches and a headless look at a running bridge.

It offers both subprotocols by default, ``foxglove.sdk.v1`` (what the SDK's server selects)
and ``foxglove.websocket.v1`` (the original one; the bridge's relay accepts it too), reads the
server's ``serverInfo`` and ``advertise`` messages, subscribes, and splits binary Message Data
frames (opcode 1, u32 subscription id, u64 log time in ns, payload; little-endian).
``Decoder`` turns a payload into a message with the channel's own advertised schema (rosbags
parses the ``ros2msg`` text), so what it decodes is what Foxglove would.
"""
from __future__ import annotations

import json
import socket
import struct
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

from websockets.sync.client import ClientConnection, connect
from websockets.typing import Subprotocol

SUBPROTOCOLS = ("foxglove.sdk.v1", "foxglove.websocket.v1")
MESSAGE_DATA = 1
"""Opcode of the server's binary Message Data frame."""
_HEADER = struct.Struct("<BIQ")


@dataclass(frozen=True)
class MessageData:
    subscription: int
    log_time: int
    payload: bytes


def parse_binary(frame: bytes) -> MessageData | None:
    """A Message Data frame's parts; None for any other binary frame."""
    if len(frame) < _HEADER.size or frame[0] != MESSAGE_DATA:
        return None
    _, subscription, log_time = _HEADER.unpack_from(frame)
    return MessageData(subscription, log_time, frame[_HEADER.size:])


class Decoder:
    """Decode a channel's CDR payloads with the schema it advertised (encoding ``ros2msg``)."""

    def __init__(self, channel: dict[str, Any]) -> None:
        from rosbags.typesys import Stores, get_typestore, get_types_from_msg

        if channel.get("encoding") != "cdr" or channel.get("schemaEncoding") != "ros2msg":
            raise ValueError(f"not a cdr / ros2msg channel: {channel.get('topic')}")
        self.typename = channel["schemaName"]
        self._store = get_typestore(Stores.EMPTY)
        self._store.register(get_types_from_msg(channel["schema"], self.typename))

    def decode(self, payload: bytes) -> Any:
        return self._store.deserialize_cdr(payload, self.typename)


class FoxgloveClient:
    """One connection. ``recv`` returns a ``MessageData``, or a parsed JSON message (after
    recording advertisements in ``channels`` and statuses in ``statuses``), or None on timeout."""

    def __init__(self, url: str, timeout: float = 10.0, sock: socket.socket | None = None,
                 max_queue: int | None = 16, subprotocols: Iterable[str] = SUBPROTOCOLS) -> None:
        self.ws: ClientConnection = connect(url, subprotocols=[Subprotocol(p) for p in subprotocols],
                                            max_size=None, compression=None, ping_interval=None,
                                            open_timeout=timeout, sock=sock, max_queue=max_queue,
                                            legacy=True)  # a connection, not a context manager
        self.channels: dict[int, dict[str, Any]] = {}
        self.statuses: list[dict[str, Any]] = []
        self.subscriptions: dict[int, int] = {}
        """subscription id -> channel id"""
        self._next_subscription = 1
        first = self.recv(timeout)
        if not isinstance(first, dict) or first.get("op") != "serverInfo":
            raise ConnectionError(f"expected serverInfo first, got {first!r}")
        self.server_info: dict[str, Any] = first

    @property
    def subprotocol(self) -> str | None:
        return self.ws.subprotocol

    def recv(self, timeout: float) -> MessageData | dict[str, Any] | None:
        try:
            frame = self.ws.recv(timeout=timeout)
        except TimeoutError:
            return None
        if isinstance(frame, bytes):
            return parse_binary(frame)
        msg = json.loads(frame)
        if msg.get("op") == "advertise":
            self.channels.update({c["id"]: c for c in msg["channels"]})
        elif msg.get("op") == "unadvertise":
            for channel_id in msg["channelIds"]:
                self.channels.pop(channel_id, None)
        elif msg.get("op") == "status":
            self.statuses.append(msg)
        return msg

    def wait_for(self, done: Callable[[], bool], timeout: float, what: str = "condition",
                 on_data: Callable[[MessageData], object] | None = None) -> None:
        """Receive until ``done()``; Message Data goes to ``on_data``."""
        deadline = time.monotonic() + timeout
        while not done():
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError(f"timed out after {timeout:.0f}s waiting for {what}")
            msg = self.recv(min(left, 0.5))
            if isinstance(msg, MessageData) and on_data is not None:
                on_data(msg)

    def channel_by_topic(self, topic: str) -> dict[str, Any] | None:
        return next((c for c in self.channels.values() if c["topic"] == topic), None)

    def subscribe(self, channel_ids: Iterable[int]) -> dict[int, int]:
        """Subscribe to channels; the new subscription ids -> channel ids."""
        new = {}
        for channel_id in channel_ids:
            new[self._next_subscription] = channel_id
            self._next_subscription += 1
        self.subscriptions.update(new)
        self.send({"op": "subscribe",
                   "subscriptions": [{"id": s, "channelId": c} for s, c in new.items()]})
        return new

    def unsubscribe(self, subscription_ids: Iterable[int]) -> None:
        ids = list(subscription_ids)
        for s in ids:
            self.subscriptions.pop(s, None)
        self.send({"op": "unsubscribe", "subscriptionIds": ids})

    def topic_of(self, data: MessageData) -> str:
        return self.channels[self.subscriptions[data.subscription]]["topic"]

    def send(self, message: dict[str, Any] | bytes | str) -> None:
        self.ws.send(json.dumps(message) if isinstance(message, dict) else message)

    def close(self) -> None:
        self.ws.close()
