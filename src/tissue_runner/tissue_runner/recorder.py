"""A rosbag2 (MCAP storage) recorder that writes received CDR bytes as they are. No rclpy."""
from __future__ import annotations

from pathlib import Path

from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)


class BagRecorder:
    """Append serialized messages to a new bag; ``close`` (idempotent) writes metadata.yaml."""

    def __init__(self, path: Path, topics: dict[str, str]) -> None:
        """``topics`` maps topic name to message type, e.g. 'sensor_msgs/msg/PointCloud2'."""
        self.path = Path(path)
        if self.path.exists():
            raise FileExistsError(f"bag {self.path} already exists; choose a new output")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._writer = Writer(self.path, version=9, storage_plugin=StoragePlugin.MCAP)
        self._writer.open()
        self._connections = {topic: self._writer.add_connection(topic, msgtype, typestore=TYPESTORE)
                             for topic, msgtype in topics.items()}
        self.counts = {topic: 0 for topic in topics}
        self._open = True

    def write(self, topic: str, timestamp_ns: int, data: bytes) -> None:
        if not self._open:
            return
        self._writer.write(self._connections[topic], int(timestamp_ns), bytes(data))
        self.counts[topic] += 1

    def close(self) -> None:
        if self._open:
            self._open = False
            self._writer.close()
