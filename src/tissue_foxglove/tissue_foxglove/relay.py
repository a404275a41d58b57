"""A handshake relay in front of the SDK's server, so that viewers offering either name of the
Foxglove WebSocket protocol connect. No rclpy here.

foxglove-sdk 0.30.3 accepts only the subprotocol ``foxglove.sdk.v1`` (hard-coded in its Rust
server; ``start_server`` has no option for it) and answers HTTP 400 to a client that offers only
``foxglove.websocket.v1``, the name of the same protocol that Foxglove Studio 1.x,
``@foxglove/ws-protocol`` 0.8 and Lichtblick before Dec 2025 offer. The relay listens on the
bridge's public address and port; the SDK listens on a free loopback port. For each connection
the relay reads the HTTP upgrade request (``websockets``' HTTP/1.1 parser), names the
subprotocol ``foxglove.sdk.v1`` towards the SDK if the client offered only the old name, passes
the SDK's answer back with the name the client offered (``Sec-WebSocket-Accept`` depends on the
key only, so it stays valid), and from then on copies bytes both ways unchanged: WebSocket frames,
compression and close handshake are the SDK's and the client's business. A blocking copy per
direction, so a client that reads slowly slows its relay thread, which fills the SDK's socket,
and the SDK drops that client's oldest messages as it did without the relay (docs/foxglove.md).
"""
from __future__ import annotations

import socket
import socketserver
import threading
from collections.abc import Callable, Generator
from typing import Any, TypeVar

from websockets.datastructures import Headers
from websockets.http11 import Request, Response
from websockets.streams import StreamReader

SDK_SUBPROTOCOL = "foxglove.sdk.v1"
LEGACY_SUBPROTOCOL = "foxglove.websocket.v1"
"""The protocol's original name (ws-protocol's spec); the same protocol as ``foxglove.sdk.v1``."""
PROTOCOL_HEADER = "Sec-WebSocket-Protocol"
HANDSHAKE_TIMEOUT = 10.0
"""Seconds a client (and the SDK) may take to send its half of the handshake."""
CHUNK = 256 * 1024
"""Bytes per copy: a step's markers (168 kB) in one go."""

Parsed = TypeVar("Parsed", Request, Response)


def offered(headers: Headers) -> list[str]:
    """The subprotocols a client offers, in its order (one header or several, comma-separated)."""
    return [name.strip() for value in headers.get_all(PROTOCOL_HEADER)
            for name in value.split(",") if name.strip()]


def upstream_request(request: Request) -> tuple[Request, str | None]:
    """The request to pass to the SDK, and the name to answer the client with in place of the
    SDK's ``foxglove.sdk.v1`` (None: pass the SDK's answer as it is)."""
    names = offered(request.headers)
    if SDK_SUBPROTOCOL in names or LEGACY_SUBPROTOCOL not in names:
        return request, None  # the SDK decides (and refuses a client offering neither)
    headers = request.headers.copy()
    del headers[PROTOCOL_HEADER]
    headers[PROTOCOL_HEADER] = SDK_SUBPROTOCOL
    return Request(request.path, headers), LEGACY_SUBPROTOCOL


def client_response(response: Response, answer_as: str | None) -> Response:
    """The SDK's answer as the client expects it: the subprotocol renamed to the one it offered."""
    if answer_as is None or response.headers.get(PROTOCOL_HEADER) != SDK_SUBPROTOCOL:
        return response
    headers = response.headers.copy()
    del headers[PROTOCOL_HEADER]  # Headers: setting a name adds a value, deleting drops them all
    headers[PROTOCOL_HEADER] = answer_as
    return Response(response.status_code, response.reason_phrase, headers, response.body)


def read_http(sock: socket.socket, parse: Callable[[StreamReader], Generator[None, None, Parsed]]
              ) -> tuple[Parsed, bytes]:
    """Read one HTTP head (and a response's body) from ``sock``; also the bytes read past it."""
    reader = StreamReader()
    parser = parse(reader)
    try:
        next(parser)
        while True:
            data = sock.recv(CHUNK)
            if data:
                reader.feed_data(data)
            else:
                reader.feed_eof()
            next(parser)
    except StopIteration as done:
        return done.value, bytes(reader.buffer)


def parse_request(reader: StreamReader) -> Generator[None, None, Request]:
    return Request.parse(reader.read_line)


def parse_response(reader: StreamReader) -> Generator[None, None, Response]:
    return Response.parse(reader.read_line, reader.read_exact, reader.read_to_eof)


def _copy(source: socket.socket, sink: socket.socket, done: Callable[[], None]) -> None:
    buffer = bytearray(CHUNK)
    view = memoryview(buffer)
    try:
        while n := source.recv_into(buffer):
            sink.sendall(view[:n])
    except OSError:
        pass  # either side gone: the connection ends
    finally:
        done()


def _shut(*socks: socket.socket) -> None:
    for sock in socks:
        try:
            sock.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass


class Relay:
    """Accepts viewers on ``host:port`` and relays each to the SDK's server at ``upstream``.

    ``info`` gets a line per connection (the client's address and subprotocol, and the address
    the SDK sees it from, which its own log lines name); ``warn`` a line per refused one."""

    def __init__(self, host: str, port: int, upstream: tuple[str, int],
                 info: Callable[[str], object], warn: Callable[[str], object]) -> None:
        self.upstream, self._info, self._warn = upstream, info, warn
        self._open: set[socket.socket] = set()
        self._lock = threading.Lock()
        family, _, _, _, found = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)[0]
        address = (str(found[0]), int(found[1]))  # IPv4 or IPv6: host and port
        relay = self

        class Handler(socketserver.BaseRequestHandler):
            def handle(self) -> None:
                relay._serve(self.request, self.client_address)

        class Server(socketserver.ThreadingTCPServer):
            address_family = family
            allow_reuse_address = True
            daemon_threads = True

        self._server = Server(address, Handler)
        self.port: int = self._server.server_address[1]
        self._thread = threading.Thread(target=self._server.serve_forever, name="foxglove relay",
                                        daemon=True)
        self._thread.start()

    def _serve(self, client: socket.socket, client_address: Any) -> None:
        peer = f"{client_address[0]}:{client_address[1]}"
        client.settimeout(HANDSHAKE_TIMEOUT)
        try:
            request, early = read_http(client, parse_request)
        except (EOFError, ValueError, NotImplementedError, OSError) as err:
            self._warn(f"relay: connection from {peer} dropped, no WebSocket handshake "
                       f"({type(err).__name__}: {err})")
            return
        names = offered(request.headers)
        request, answer_as = upstream_request(request)
        try:
            sdk = socket.create_connection(self.upstream, timeout=HANDSHAKE_TIMEOUT)
        except OSError as err:
            self._warn(f"relay: connection from {peer} dropped, the SDK's server is not reachable "
                       f"({err})")
            return
        with sdk:
            try:
                sdk.sendall(request.serialize() + early)
                response, after = read_http(sdk, parse_response)
                client.sendall(client_response(response, answer_as).serialize() + after)
            except (EOFError, ValueError, OSError) as err:
                self._warn(f"relay: connection from {peer} dropped during its handshake "
                           f"({type(err).__name__}: {err})")
                return
            if response.status_code != 101:
                return  # the SDK's refusal went to the client
            seen_as = "{}:{}".format(*sdk.getsockname()[:2])
            self._info(f"client {peer} connected ({', '.join(names) or 'no subprotocol'} offered"
                       f"{f', answered as {answer_as}' if answer_as else ''}); the SDK sees it as "
                       f"{seen_as}")
            client.settimeout(None)
            sdk.settimeout(None)
            with self._lock:
                self._open.update((client, sdk))

            def done() -> None:
                _shut(client, sdk)

            back = threading.Thread(target=_copy, args=(sdk, client, done), daemon=True,
                                    name=f"foxglove relay to {peer}")
            back.start()
            _copy(client, sdk, done)
            back.join()
            with self._lock:
                self._open.difference_update((client, sdk))

    def stop(self) -> None:
        """Stop accepting and end every relayed connection."""
        self._server.shutdown()
        self._server.server_close()
        with self._lock:
            _shut(*self._open)
