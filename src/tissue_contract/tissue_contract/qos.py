"""QoS profiles of the wire contract, one per kind of endpoint.

``rclpy`` is imported when a profile is first asked for, not when this module is: the contract
package imports without ROS, so offline tools and its tests need no ROS graph. Each function
returns one shared profile object (built once).
"""
from __future__ import annotations

from functools import cache
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from rclpy.qos import QoSProfile


RELIABLE_DEPTH = 100
"""History depth of ``reliable``: 16 frames of 3 messages each, twice over, with room."""


@cache
def reliable() -> QoSProfile:
    """Publishers of the loop's topics: reliable, so both reliable and best-effort readers match.
    Keep last ``RELIABLE_DEPTH``: a burst of frames (the simulator's ``frames_per_step``) reaches
    a reader that falls behind (the runner records every message) without being overwritten."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=RELIABLE_DEPTH,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


@cache
def sensor_data() -> QoSProfile:
    """Subscribers to observations: best effort, so a best-effort real sensor matches too."""
    from rclpy.qos import qos_profile_sensor_data

    return qos_profile_sensor_data


@cache
def latched() -> QoSProfile:
    """The target: late joiners receive the last one."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)
