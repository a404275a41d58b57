"""``tissue-foxglove``: serve the graph of this node's namespace to Foxglove over the Foxglove
WebSocket protocol (the Foxglove SDK's server), as foxglove_bridge does for C++ ROS.

Every topic of the contract is a channel (``channels.CONTRACT_CHANNELS``: message encoding
``cdr``, schema encoding ``ros2msg``) from start-up on; the bridge subscribes to a ROS topic only
while at least one client subscribes to its channel, and forwards the serialized CDR bytes as
they come (``raw=True``: nothing is decoded), stamped with their receive time. So an idle bridge
has no subscription in the graph, and the runner draws ``tissue/markers`` only while someone
watches them.

Threads: the SDK calls the listener from its own threads; the listener only records the change
(``demand.Demand``) and sets a flag, and a timer of the node's executor (every
``RECONCILE_PERIOD``) creates and destroys the subscriptions. The executor is rclpy's
``EventsExecutor`` (it dispatches in C++: 30% less bridge CPU than the default executor with a
client on every channel, BENCHMARKS.md "Watching in Foxglove"), which takes no guard
conditions, hence the flag and the timer. A client never waits on the graph and the graph never
waits on a client: the SDK queues at most ``backlog`` messages per client and drops the oldest
beyond that (docs/foxglove.md).
The SDK's server listens on a free loopback port behind ``relay.Relay`` on the bridge's
``address:port``: the SDK accepts only the subprotocol name ``foxglove.sdk.v1``, the relay also
``foxglove.websocket.v1`` (Foxglove Studio 1.x, ws-protocol 0.8), then copies bytes unchanged.
The bridge publishes nothing into the graph unless ``client_publish`` is true, and then only on
the contract's topics of its namespace, as CDR of their own type.
"""
from __future__ import annotations

import threading
from dataclasses import dataclass
from functools import partial
from typing import Any

import foxglove
import rclpy.logging
from foxglove.websocket import Capability, ChannelView, Client, ClientChannel
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from rclpy.publisher import Publisher
from rclpy.qos import QoSProfile
from rclpy.subscription import Subscription

from tissue_contract import qos
from tissue_contract.runtime import ros_node
from tissue_contract.message_types import message_class
from tissue_contract.runtime.throttle import ThrottledWarnings

from .channels import (CONTRACT_CHANNELS, LATCHED, MESSAGE_ENCODING, RELIABLE, SCHEMA_ENCODING,
                       SENSOR_DATA, ChannelSpec)
from .demand import Demand, SdkNotices, Traffic
from .relay import Relay

NODE_NAME = "tissue_foxglove"
DEFAULT_PORT = 8765
DEFAULT_ADDRESS = "127.0.0.1"
SDK_HOST = "127.0.0.1"
"""Where the SDK's own server listens (a free port): only the relay, on this machine, reaches it."""
DEFAULT_BACKLOG = 128
"""Messages queued per client (the SDK's ``message_backlog_size``, its default is 1024): with the
largest message, a step's markers (168 kB), at most 22 MB per client; 16 steps of every topic."""
RECONCILE_PERIOD = 0.05
"""Seconds between two looks at what the clients asked for: how soon a subscription follows."""
REPORT_PERIOD = 30.0
"""Seconds between two traffic summaries in the log (only while something was forwarded)."""


def profile(kind: str) -> QoSProfile:
    """The ``tissue_contract.qos`` profile a reader of this kind of topic uses."""
    return {RELIABLE: qos.reliable, SENSOR_DATA: qos.sensor_data, LATCHED: qos.latched}[kind]()


def same_type(schema_name: str, msgtype: str) -> bool:
    """A client's schema name names ``msgtype`` ('nav_msgs/msg/Path' or 'nav_msgs/Path')."""
    return schema_name.replace("/msg/", "/") == msgtype.replace("/msg/", "/")


@dataclass
class Served:
    """One contract topic: its SDK channel and, while a client watches it, its subscription."""

    spec: ChannelSpec
    topic: str
    channel: foxglove.Channel
    subscription: Subscription | None = None
    resubscribe: bool = False


class Listener:
    """The SDK's server listener (called on the SDK's threads): records and wakes the node."""

    def __init__(self, bridge: FoxgloveBridge) -> None:
        self._bridge = bridge

    def on_subscribe(self, client: Client, channel: ChannelView) -> None:
        self._bridge.watch(client.id, channel.id, True)

    def on_unsubscribe(self, client: Client, channel: ChannelView) -> None:
        self._bridge.watch(client.id, channel.id, False)

    def on_client_advertise(self, client: Client, channel: ClientChannel) -> None:
        self._bridge.client_advertised(client.id, channel)

    def on_client_unadvertise(self, client: Client, client_channel_id: int) -> None:
        self._bridge.client_unadvertised(client.id, client_channel_id)

    def on_message_data(self, client: Client, client_channel_id: int, data: bytes) -> None:
        self._bridge.client_message(client.id, client_channel_id, data)


class FoxgloveBridge(Node):
    def __init__(self) -> None:
        super().__init__(NODE_NAME)
        p = partial(ros_node.declare, self)
        port = p("port", DEFAULT_PORT, "TCP port of the Foxglove WebSocket server (0: any free one)")
        address = p("address", DEFAULT_ADDRESS,
                    "address to listen on: 127.0.0.1 serves this machine only; 0.0.0.0 (or one "
                    "interface's address) opens the bridge to the network")
        backlog = p("backlog", DEFAULT_BACKLOG,
                    "messages queued per client before the oldest are dropped (a slow client "
                    "lags; the graph does not wait for it)")
        self.client_publish = p("client_publish", False,
                                "let Foxglove clients publish CDR onto the contract's topics of this "
                                "namespace (default false: client advertisements are refused)")
        if not isinstance(port, int) or not 0 <= port <= 65535:
            raise ValueError(f"port must be an integer in [0, 65535], got {port!r}")
        if not isinstance(backlog, int) or backlog < 1:
            raise ValueError(f"backlog must be an integer >= 1, got {backlog!r}")
        if not isinstance(address, str) or not address:
            raise ValueError(f"address must be a host address such as 127.0.0.1, got {address!r}")
        log = self.get_logger()
        self._warnings = ThrottledWarnings(log.warn)
        self._bridge_lock = threading.Lock()
        self._demand = Demand()
        self.traffic = Traffic()
        self._fg = foxglove.Context()
        self.served: dict[int, Served] = {}
        for spec in CONTRACT_CHANNELS:
            topic = self.resolve_topic_name(spec.name)
            schema = foxglove.Schema(name=spec.schema_name, encoding=SCHEMA_ENCODING,
                                     data=spec.schema_data())
            channel = foxglove.Channel(topic, schema=schema, message_encoding=MESSAGE_ENCODING,
                                       context=self._fg)
            self.served[channel.id()] = Served(spec, topic, channel)
        self._by_topic = {served.topic: served for served in self.served.values()}
        # client_publish: (client, client channel) -> the topic it publishes on; topic -> publisher
        self._client_channels: dict[tuple[int, int], Served] = {}
        self._client_publishers: dict[str, Publisher] = {}
        self._changed = threading.Event()
        self.create_timer(RECONCILE_PERIOD, self._reconcile_if_changed)
        self.notices = SdkNotices.install(log.info, log.warn)
        foxglove.set_log_level("INFO")
        # The SDK on a free loopback port, behind the relay on the public one (relay.py: the SDK
        # accepts only the subprotocol name foxglove.sdk.v1, older viewers offer only
        # foxglove.websocket.v1).
        self.server = foxglove.start_server(
            name=f"{NODE_NAME} {self.get_namespace()}", host=SDK_HOST, port=0,
            capabilities=[Capability.ClientPublish] if self.client_publish else [],
            supported_encodings=[MESSAGE_ENCODING] if self.client_publish else None,
            server_listener=Listener(self), context=self._fg, message_backlog_size=backlog)
        try:
            self.relay = Relay(address, port, (SDK_HOST, self.server.port), log.info,
                               self._warnings.warn)
        except OSError as err:  # a taken port, a bad address
            self.server.stop()
            self.notices.uninstall()
            raise ValueError(f"cannot serve on {address}:{port}: {err}") from None
        self.create_timer(REPORT_PERIOD, self._report)
        log.info(f"serving the graph of namespace {self.get_namespace()} on "
                 f"ws://{address}:{self.relay.port} ({len(self.served)} channels, cdr/ros2msg; "
                 f"client publishing {'on' if self.client_publish else 'off'}; backlog {backlog})")

    # --- SDK threads: record, wake the executor -------------------------------------------------
    def watch(self, client: int, channel: int, subscribed: bool) -> None:
        served = self.served.get(channel)
        if served is None:
            return
        if subscribed:
            first = self._demand.subscribe(client, channel)
            if not first and served.spec.qos == LATCHED:
                served.resubscribe = True  # DDS hands the latched message to a new reader only
        else:
            self._demand.unsubscribe(client, channel)
        self._changed.set()

    def client_advertised(self, client: int, channel: ClientChannel) -> None:
        # The SDK refuses an advertisement itself (an error status to the client) without
        # ClientPublish, so this runs only with client_publish.
        served = self._by_topic.get(channel.topic)
        if (not self.client_publish or served is None or channel.encoding != MESSAGE_ENCODING
                or not same_type(channel.schema_name, served.spec.msgtype)):
            self._warnings.warn(f"client {client} may not publish {channel.topic} "
                                f"({channel.encoding}, {channel.schema_name}): only the contract's "
                                "topics of this namespace, as cdr of their own type")
            return
        with self._bridge_lock:
            self._client_channels[(client, channel.id)] = served
        self._changed.set()

    def client_unadvertised(self, client: int, channel_id: int) -> None:
        with self._bridge_lock:
            self._client_channels.pop((client, channel_id), None)
        self._changed.set()

    def client_message(self, client: int, channel_id: int, data: bytes) -> None:
        with self._bridge_lock:
            served = self._client_channels.get((client, channel_id))
            publisher = self._client_publishers.get(served.topic) if served is not None else None
            if publisher is not None:
                publisher.publish(bytes(data))
                return
        self._warnings.warn(f"client {client}: message on channel {channel_id} dropped "
                            "(not advertised, refused, or its publisher not created yet)")

    # --- the executor's thread -----------------------------------------------------------------
    def _forwarder(self, served: Served) -> Any:
        # No QoS event handlers on the subscriptions (as the runner): each would be in every wait
        # set the executor builds, once per message.
        channel, topic, traffic, clock = served.channel, served.topic, self.traffic, self.get_clock()

        def forward(data: bytes) -> None:
            channel.log(data, log_time=clock.now().nanoseconds)
            traffic.add(topic, len(data))

        return forward

    def _reconcile_if_changed(self) -> None:
        if self._changed.is_set():
            self._changed.clear()  # first: a change made during this pass gets one of its own
            self._reconcile()

    def _reconcile(self) -> None:
        """Make the subscriptions (and client publishers) match what the clients ask for."""
        log = self.get_logger()
        watched = self._demand.watched()
        for channel_id, served in self.served.items():
            wanted = channel_id in watched
            if served.subscription is not None and (not wanted or served.resubscribe):
                self.destroy_subscription(served.subscription)
                served.subscription = None
                if not wanted:
                    log.info(f"{served.topic}: no client watches it, unsubscribed")
            served.resubscribe = False
            if wanted and served.subscription is None:
                served.subscription = self.create_subscription(
                    message_class(served.spec.msgtype), served.spec.name, self._forwarder(served),
                    profile(served.spec.qos), raw=True,
                    event_callbacks=SubscriptionEventCallbacks(use_default_callbacks=False))
                log.info(f"{served.topic}: subscribed for {self._demand.watchers(channel_id)} "
                         "client(s)")
        with self._bridge_lock:
            wanted_topics = {served.topic: served for served in self._client_channels.values()}
            for topic in set(self._client_publishers) - set(wanted_topics):
                self.destroy_publisher(self._client_publishers.pop(topic))
                log.info(f"{topic}: no client publishes on it any more, publisher destroyed")
            for topic, served in wanted_topics.items():
                if topic not in self._client_publishers:
                    kind = LATCHED if served.spec.qos == LATCHED else RELIABLE
                    self._client_publishers[topic] = self.create_publisher(
                        message_class(served.spec.msgtype), served.spec.name, profile(kind),
                        event_callbacks=PublisherEventCallbacks(use_default_callbacks=False))
                    log.warn(f"{topic}: a client publishes on it (client_publish is on)")

    def _report(self) -> None:
        summary = self.traffic.take()
        if summary is not None:
            clients = len(self._demand.clients())
            self.get_logger().info(f"{summary} to {clients} client(s); sdk notices "
                                   f"{self.notices.counts}")

    def destroy_node(self) -> None:
        relay = getattr(self, "relay", None)
        if relay is not None:
            relay.stop()
        server = getattr(self, "server", None)
        if server is not None:
            server.stop()  # no more listener calls after this
            self.notices.uninstall()
            # Not the node's logger: after a signal the context (and its /rosout) is gone.
            traffic = self.traffic
            rclpy.logging.get_logger(NODE_NAME).info(
                f"stopped; forwarded {traffic.total_messages} messages "
                f"({traffic.total_bytes / 1e6:.1f} MB) in all; sdk notices {self.notices.counts}")
        super().destroy_node()


def main(args: list[str] | None = None) -> None:
    ros_node.spin_node(FoxgloveBridge, args, name=NODE_NAME, executor=EventsExecutor)


if __name__ == "__main__":
    main()
