"""The wire contract's ROS side: QoS profiles and the node entry helper, plus the names.

Every node imports its names and QoS from here; ``docs/interfaces.md`` documents each message.
This is ROS plumbing (it imports ``rclpy``); the names themselves live in the rclpy-free
``topics`` (for offline tools) and the message codecs in ``codecs``.
"""
from __future__ import annotations

from collections.abc import Callable

import rclpy
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy,
                       qos_profile_sensor_data)

from .topics import (FRAME_ID, MARKERS_TOPIC, MESH_ESTIMATE_TOPIC, MESH_TRUE_TOPIC,  # noqa: F401
                     OBSERVATION_TOPIC, PULL_COMMAND_TOPIC, PULL_EXECUTED_TOPIC, RESET_SERVICE,
                     TARGET_TOPIC)

RELIABLE = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)
"""Publishers of the loop's topics: reliable, so both reliable and best-effort readers match."""

SENSOR_DATA = qos_profile_sensor_data
"""Subscribers to observations: best effort, so a best-effort real sensor matches too."""

LATCHED = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                     reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
"""The target: late joiners receive the last one."""


def declare(node: Node, name: str, default, description: str):
    """Declare a node parameter with its description and return its value."""
    return node.declare_parameter(name, default, ParameterDescriptor(description=description)).value


def spin_node(make_node: Callable[[], Node], args: list[str] | None = None) -> None:
    """Run one node in its own process until Ctrl-C, SIGTERM or shutdown; always clean up."""
    # rclpy.init's own handlers turn SIGINT and SIGTERM into a context shutdown that wakes the
    # executor, so the spin ends and the finally block runs (files closed) even when idle.
    rclpy.init(args=args)
    node = None
    try:
        node = make_node()
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
