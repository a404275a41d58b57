"""Message types by the names bags and Foxglove channels give them, and back
(``sensor_msgs/msg/PointCloud2`` <-> the rclpy class)."""
from __future__ import annotations

import importlib


def type_name(cls: type) -> str:
    """An rclpy message class -> its type's name (``sensor_msgs/msg/PointCloud2``)."""
    module = cls.__module__.split(".")[0]
    return f"{module}/msg/{cls.__name__}"


def message_class(name: str) -> type:
    """A message type's name (``sensor_msgs/msg/PointCloud2``) -> its rclpy class."""
    package, kind, cls = name.split("/")
    return getattr(importlib.import_module(f"{package}.{kind}"), cls)
