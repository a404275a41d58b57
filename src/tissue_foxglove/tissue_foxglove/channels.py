"""The bridge's channels: one per topic of the wire contract, as foxglove_bridge advertises them.

No rclpy here. Every channel carries the ROS 2 message's CDR bytes as they came off DDS
(message encoding ``cdr``) and the message's full definition text as its schema (schema
encoding ``ros2msg``): the main ``.msg`` text, then for every type it uses, directly or not, a
line of 80 ``=`` and ``MSG: pkg/Type`` with that type's text. That is what foxglove_bridge sends
and what rosbag2 writes into MCAP schemas; rosbags' typestore generates it (the project's
recorder writes its bags' schemas the same way), so Foxglove decodes the bridge's messages as it
decodes the bags'.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import cache

from tissue_contract import topics

MESSAGE_ENCODING = "cdr"
SCHEMA_ENCODING = "ros2msg"

RELIABLE, SENSOR_DATA, LATCHED = "reliable", "sensor_data", "latched"
"""Names of the ``tissue_contract.qos`` profiles the bridge subscribes with."""


@dataclass(frozen=True)
class ChannelSpec:
    """One contract topic: its relative name, ROS message type and the QoS a reader uses."""

    name: str
    msgtype: str
    qos: str

    @property
    def schema_name(self) -> str:
        """The channel's schema name, the type as rosbag2 and foxglove_bridge name it."""
        return self.msgtype

    def schema_data(self) -> bytes:
        return message_definition(self.msgtype).encode()


CONTRACT_CHANNELS: tuple[ChannelSpec, ...] = (
    # A viewer reads the observations best effort, as the estimator does (a best-effort camera
    # works; a slow viewer never makes the simulator resend).
    ChannelSpec(topics.OBSERVATION_TOPIC, "sensor_msgs/msg/PointCloud2", SENSOR_DATA),
    ChannelSpec(topics.MESH_TRUE_TOPIC, "sensor_msgs/msg/PointCloud2", RELIABLE),
    ChannelSpec(topics.MESH_ESTIMATE_TOPIC, "sensor_msgs/msg/PointCloud2", RELIABLE),
    ChannelSpec(topics.ESTIMATE_DIAGNOSTICS_TOPIC, "diagnostic_msgs/msg/DiagnosticArray", RELIABLE),
    ChannelSpec(topics.PULL_COMMAND_TOPIC, "nav_msgs/msg/Path", RELIABLE),
    ChannelSpec(topics.PULL_EXECUTED_TOPIC, "nav_msgs/msg/Path", RELIABLE),
    ChannelSpec(topics.RESET_BELIEF_TOPIC, "std_msgs/msg/Header", RELIABLE),
    ChannelSpec(topics.PLAN_REQUEST_TOPIC, "std_msgs/msg/Header", RELIABLE),
    # Transient local: a viewer that connects mid-run still gets the target.
    ChannelSpec(topics.TARGET_TOPIC, "geometry_msgs/msg/PolygonStamped", LATCHED),
    ChannelSpec(topics.MARKERS_TOPIC, "visualization_msgs/msg/MarkerArray", RELIABLE),
)
"""Every topic of the contract (``topics.CONTRACT_NAMES`` but the reset service)."""


@cache
def message_definition(msgtype: str) -> str:
    """The concatenated ``ros2msg`` definition of ``msgtype`` ('sensor_msgs/msg/PointCloud2')."""
    from rosbags.typesys import Stores, get_typestore

    text, _ = get_typestore(Stores.ROS2_JAZZY).generate_msgdef(msgtype, ros_version=2)
    return text


def channel_for(name: str) -> ChannelSpec | None:
    """The spec of a contract name (relative, or resolved in any namespace); None otherwise."""
    contract = topics.contract_name(topics.resolve(name))
    return next((spec for spec in CONTRACT_CHANNELS if spec.name == contract), None)
