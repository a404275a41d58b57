"""Recordings: zstd chunks readable by rosbags and mcap, checkpoints, reindexing a killed
runner's bag (a real SIGKILL)."""
from __future__ import annotations

import json
import shutil
import signal
import subprocess
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader
from rosbags.highlevel import AnyReader, AnyReaderError

from conftest import executable

from tissue_contract.codecs import stamp_to_ns
from tissue_record.bag.reindex import reindex
from tissue_record.bag.steplog import StepLog
from tissue_record.bag.typestore import TYPESTORE
from tissue_record.bag.writer import BagRecorder
from tissue_record.metrics import load_metrics
from tissue_study.report.load import exposures_from_log


TOPICS = {"/a": "std_msgs/msg/String", "/b": "std_msgs/msg/String"}


def _string(text: str) -> bytes:
    msg = TYPESTORE.types["std_msgs/msg/String"](data=text)
    return bytes(TYPESTORE.serialize_cdr(msg, "std_msgs/msg/String"))


def _rosbags(bag: Path) -> list[tuple[str, int, bytes]]:
    with AnyReader([bag], default_typestore=TYPESTORE) as reader:
        return [(c.topic, t, bytes(d)) for c, t, d in reader.messages()]


def _mcap(bag: Path) -> tuple[list[tuple[str, int, bytes]], set[str]]:
    """Messages through Foxglove's mcap reader (decompressing with zstandard), and the chunk
    compressions its summary lists."""
    (path,) = bag.glob("*.mcap")
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        messages = [(c.topic, m.log_time, bytes(m.data)) for _, c, m in reader.iter_messages()]
    return messages, {c.compression for c in summary.chunk_indexes}


def _write(rec: BagRecorder, start: int, count: int) -> list[tuple[str, int, bytes]]:
    written = []
    for k in range(start, start + count):
        topic = "/a" if k % 3 else "/b"
        data = _string(f"message {k} " + "x" * (k % 50))
        rec.write(topic, 1000 + k, data)
        written.append((topic, 1000 + k, data))
    return written


def test_zstd_chunks_read_back_through_rosbags_and_mcap(tmp_path: Path):
    rec = BagRecorder(tmp_path / "bag", TOPICS)
    written = _write(rec, 0, 500)
    rec.checkpoint()  # a chunk boundary mid-bag
    written += _write(rec, 500, 500)
    rec.close()
    assert _rosbags(tmp_path / "bag") == written
    messages, compressions = _mcap(tmp_path / "bag")
    assert messages == written and compressions == {"zstd"}


def test_reindex_keeps_everything_up_to_the_last_checkpoint(tmp_path: Path):
    rec = BagRecorder(tmp_path / "bag", TOPICS)
    kept = _write(rec, 0, 300)
    rec.checkpoint()
    kept += _write(rec, 300, 300)
    rec.checkpoint()
    _write(rec, 600, 100)  # in flight: in memory only, never checkpointed
    (path,) = (tmp_path / "bag").glob("*.mcap")
    # What a SIGKILL leaves: the bytes on disk now, plus a torn tail of a chunk being written.
    for name, tail in (("killed", b""), ("torn", b"\x06" + b"\x40" * 11)):
        bag = tmp_path / name
        bag.mkdir()
        (bag / path.name).write_bytes(path.read_bytes() + tail)
        with pytest.raises((AnyReaderError, OSError)):  # no metadata.yaml: not a bag yet
            _rosbags(bag)
        result = reindex(bag)
        assert result.counts == {"/a": 400, "/b": 200}
        assert (result.dropped_bytes > 0) == bool(tail)
        assert _rosbags(bag) == kept
        messages, compressions = _mcap(bag)
        assert messages == kept and compressions == {"zstd"}
        assert sorted(p.name for p in bag.iterdir()) == sorted([path.name, "metadata.yaml"])
    rec.close()
    with pytest.raises(ValueError, match="nothing to reindex"):
        reindex(tmp_path / "bag")


def _completed(metrics: Path) -> int:
    try:
        return json.loads(metrics.read_text())["episodes_completed"]
    except (FileNotFoundError, json.JSONDecodeError, KeyError):
        return 0


def test_a_sigkilled_runner_loses_at_most_the_episode_in_flight(start_node, tmp_path: Path):
    out = tmp_path / "run"
    start_node("tissue-sim", "--ros-args", "-p", "seed:=4")
    start_node("tissue-estimator", "--ros-args", "-p", "method:=naive")
    start_node("tissue-planner", "--ros-args", "-p", "num_candidates:=50")
    runner = start_node("tissue-runner", "--ros-args", "-p", "episodes:=1000", "-p", "steps:=2",
                        "-p", "seed:=4", "-p", f"output:={out}", "-p", "progress:=false")
    deadline = time.monotonic() + 90
    while _completed(out / "metrics.json") < 4:
        assert time.monotonic() < deadline and runner.alive(), runner.log()
        time.sleep(0.05)
    runner.stop(signal.SIGKILL)
    bag = out / "bag"
    assert runner.proc.returncode == -signal.SIGKILL
    assert not (bag / "metadata.yaml").exists()  # what a killed runner leaves
    killed = tmp_path / "killed-bag"
    shutil.copytree(bag, killed)
    proc = subprocess.run([executable("tissue-replay"), str(bag), "--reindex"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert "reindexed" in proc.stdout

    info, records = load_metrics(out / "metrics.json")
    finished = [r for r in records if r.failed is None]
    assert len(finished) >= 4 and info.steps == 2
    # rosbags: every finished episode's true meshes, observations and estimates are there.
    log = StepLog.from_bag(bag)
    for r in finished:
        assert set(r.stamps) <= set(log.true) & set(log.observations) & set(log.estimates)
        assert set(r.stamps[:-1]) <= set(log.pulls)
    assert exposures_from_log(finished, log) == [r.exposures for r in finished]
    # The mcap reader agrees message for message.
    messages, compressions = _mcap(bag)
    assert messages == _rosbags(bag) and compressions == {"zstd"}
    true_stamps = [stamp_to_ns(log_msg.header.stamp) for log_msg in _true_meshes(bag)]
    assert len(true_stamps) >= 3 * len(finished)
    # The same recovery happens by itself when tissue-graph finds a runner's bag unclosed.
    from tissue_study.graphs.graph import recover_bag
    recover_bag(killed)
    assert _rosbags(killed) == _rosbags(bag)


def _true_meshes(bag: Path) -> list:
    with AnyReader([bag], default_typestore=TYPESTORE) as reader:
        conns = [c for c in reader.connections if c.topic == "/tissue/mesh_true"]
        return [reader.deserialize(d, c.msgtype) for c, _, d in reader.messages(connections=conns)]


@pytest.mark.graph
def test_reindex_on_the_command_line_refuses_a_closed_bag(tmp_path: Path):
    rec = BagRecorder(tmp_path / "bag", TOPICS)
    _write(rec, 0, 10)
    rec.close()
    proc = subprocess.run([executable("tissue-replay"), str(tmp_path / "bag"), "--reindex"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "nothing to reindex" in proc.stderr
    assert "Traceback" not in proc.stderr
