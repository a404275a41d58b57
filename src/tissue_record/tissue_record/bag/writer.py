"""A rosbag2 (MCAP storage) recorder that writes received CDR bytes as they are. No rclpy.

Chunks are zstd-compressed (rosbags' ``CompressionMode.STORAGE``; the MCAP spec's ``zstd``
chunk compression, which the ``mcap`` readers and Foxglove decompress). ``checkpoint`` puts
everything written so far on disk as complete MCAP records, so a writer killed after it (SIGKILL,
power cut) leaves a file ``reindex.reindex`` recovers up to that point.
"""
from __future__ import annotations

import os
from pathlib import Path

from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer

from tissue_contract.runtime.lifetime import writing

from .typestore import TYPESTORE


class BagRecorder:
    """Append serialized messages to a new bag; ``close`` (idempotent) writes metadata.yaml."""

    def __init__(self, path: Path, topics: dict[str, str], compress: bool = True,
                 sync: bool = True) -> None:
        """``topics`` maps topic name to message type, e.g. 'sensor_msgs/msg/PointCloud2'.
        ``compress``: zstd chunks; ``sync``: ``checkpoint`` also fsyncs (survives a power cut,
        not only a killed process)."""
        self.path = Path(path)
        if self.path.exists():
            raise FileExistsError(f"bag {self.path} already exists; choose a new output")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.sync = sync
        self._writer = Writer(self.path, version=9, storage_plugin=StoragePlugin.MCAP)
        if compress:
            self._writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        self._writer.open()
        self._connections = {topic: self._writer.add_connection(topic, msgtype, typestore=TYPESTORE)
                             for topic, msgtype in topics.items()}
        self.counts = {topic: 0 for topic in topics}
        self._open = True
        if sync:  # the new file's directory entry, so a power cut leaves the file itself
            directory = os.open(self.path, os.O_RDONLY)
            try:
                os.fsync(directory)
            finally:
                os.close(directory)

    def write(self, topic: str, timestamp_ns: int, data: bytes) -> None:
        if not self._open:
            return
        with writing(self.path):
            self._writer.write(self._connections[topic], int(timestamp_ns), bytes(data))
        self.counts[topic] += 1

    def checkpoint(self) -> None:
        """Close the pending chunk and flush (and fsync, with ``sync``) the file: every message
        written so far is then in complete records on disk."""
        if not self._open:
            return
        # rosbags' McapWriter (pinned in requirements.txt) keeps the pending chunk in memory.
        storage = self._writer.storage
        with writing(self.path):
            if storage.chunk.bio.tell():  # type: ignore[union-attr]
                storage.close_chunk()  # type: ignore[union-attr]
            storage.bio.flush()  # type: ignore[union-attr]
            if self.sync:
                os.fsync(storage.bio.fileno())  # type: ignore[union-attr]

    def close(self) -> None:
        if self._open:
            self._open = False
            with writing(self.path):
                self._writer.close()
