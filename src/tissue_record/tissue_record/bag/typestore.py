"""The one type store of every bag this project writes and reads: ROS 2 Jazzy's message
definitions (rosbags), which name and serialise the common_interfaces types."""
from __future__ import annotations

from rosbags.typesys import Stores, get_typestore


TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
"""Jazzy's message types, for the bag writer, the readers and the replay."""
