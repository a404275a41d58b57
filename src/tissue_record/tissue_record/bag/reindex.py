"""Rebuild a bag whose writer died (SIGKILL, power cut): an MCAP file without its summary and no
metadata.yaml. No rclpy.

The file is read record by record (``mcap.stream_reader.StreamReader``) up to the first record
that is cut short or does not decode; every complete chunk's messages (the recorder checkpoints
after every episode, see ``recorder.BagRecorder.checkpoint``) are written, at their recorded
times and in recorded order, into a new file that replaces the old one, with its summary and
metadata.yaml. What rosbag2's ``ros2 bag reindex`` does for its own bags.
"""
from __future__ import annotations

import os
import shutil
import sys
from dataclasses import dataclass, field
from pathlib import Path

from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader

from ..layout import METADATA
from .writer import BagRecorder


@dataclass
class Reindexed:
    """What a reindex kept, and why it stopped reading."""

    counts: dict[str, int] = field(default_factory=dict)
    """Messages kept per topic."""
    stopped: str = "end of file"
    """'end of file' for a complete file, else the error at the first unusable record."""
    dropped_bytes: int = 0
    """Bytes of the old file after the last complete record (the cut-off tail)."""


def mcap_file(bag: Path) -> Path:
    """The bag folder's one MCAP file; ValueError for none or several."""
    files = sorted(Path(bag).glob("*.mcap"))
    if len(files) != 1:
        raise ValueError(f"{bag}: expected one .mcap file, found {len(files)}")
    return files[0]


def _read(path: Path) -> tuple[dict[int, Schema], dict[int, Channel], list[Message], Reindexed]:
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    messages: list[Message] = []
    result = Reindexed()
    good_end = 0
    with open(path, "rb") as f:
        reader = StreamReader(f, record_size_limit=2**30)
        try:  # a chunk's messages come out only once the whole chunk has been read and decoded
            for record in reader.records:
                if isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    channels[record.id] = record
                elif isinstance(record, Message):
                    messages.append(record)
                good_end = f.tell()
        except Exception as err:  # noqa: BLE001 - a cut-off or torn tail: stop reading there
            result.stopped = f"{type(err).__name__}: {err}" if str(err) else type(err).__name__
        size = f.seek(0, os.SEEK_END)
    result.dropped_bytes = max(0, size - good_end) if result.stopped != "end of file" else 0
    return schemas, channels, messages, result


def reindex(bag: Path) -> Reindexed:
    """Rewrite ``bag``'s MCAP file from its complete records and write metadata.yaml.

    ValueError if the folder already has metadata.yaml (a closed bag) or no single .mcap file.
    """
    bag = Path(bag)
    if (bag / METADATA).exists():
        raise ValueError(f"{bag} already has {METADATA}: it was closed, nothing to reindex")
    old = mcap_file(bag)
    schemas, channels, messages, result = _read(old)
    work = bag.parent / f".{bag.name}.reindex"
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir()
    try:
        new_folder = work / old.stem  # rosbags names the file <folder>.mcap
        topics = {c.topic: schemas[c.schema_id].name for c in channels.values()
                  if c.schema_id in schemas}
        recorder = BagRecorder(new_folder, topics, sync=True)
        by_id = {c.id: c.topic for c in channels.values() if c.topic in topics}
        for m in messages:
            if m.channel_id in by_id:
                recorder.write(by_id[m.channel_id], m.log_time, m.data)
        recorder.close()
        os.replace(new_folder / old.name, old)
        # metadata.yaml last: a bag folder with it is a complete bag.
        os.replace(new_folder / METADATA, bag / METADATA)
        result.counts = dict(recorder.counts)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return result


def recover_bag(bag: Path) -> None:
    """A runner that died without closing its bag (killed, out of memory) left an MCAP file
    without summary or metadata.yaml: rebuild it from its complete records."""
    if not bag.is_dir() or (bag / METADATA).exists() or not any(bag.glob("*.mcap")):
        return
    try:
        result = reindex(bag)
    except (OSError, ValueError) as err:
        print(f"could not reindex {bag}: {err}", file=sys.stderr)
        return
    print(f"runner did not close {bag}; reindexed: {sum(result.counts.values())} messages kept",
          file=sys.stderr)
