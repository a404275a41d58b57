"""tissue-replay: a recorded observation stream drives a new estimator, live and offline; a
replay at 10x keeps the recorded order and loses nothing."""
from __future__ import annotations

import subprocess

import pytest
from nav_msgs.msg import Path as PathMsg
from sensor_msgs.msg import PointCloud2
from visualization_msgs.msg import MarkerArray

from conftest import executable
from fixtures.bags import read_bag

from tissue_contract import qos
from tissue_contract.codecs import stamp_to_ns
from tissue_runner.replay.cli import split_ros_args
from tissue_runner.replay.offline import estimate_offline


pytestmark = pytest.mark.graph
"""Starts node processes or studies: the graph tier (tests/conftest.py)."""


def test_offline_re_estimation_writes_an_estimate_per_observation(recorded, tmp_path):
    counts = estimate_offline(recorded, tmp_path / "pca", "pca_map", "paper")
    original = read_bag(recorded)
    new = read_bag(tmp_path / "pca")
    obs_stamps = [stamp_to_ns(m.header.stamp) for m in original["/tissue/observation"]]
    assert counts["/tissue/mesh_estimate"] == len(obs_stamps) == 6
    assert [stamp_to_ns(m.header.stamp) for m in new["/tissue/mesh_estimate"]] == obs_stamps
    # pca_map is not naive: the new estimates differ from the recorded ones.
    assert [bytes(m.data) for m in new["/tissue/mesh_estimate"]] != \
        [bytes(m.data) for m in original["/tissue/mesh_estimate"]]
    oracle = estimate_offline(recorded, tmp_path / "oracle", "oracle", "paper")
    assert oracle["/tissue/mesh_estimate"] == 6  # paired with the recorded true meshes


def test_live_replay_drives_a_new_estimator(recorded, start_node, client):
    estimates: list[PointCloud2] = []
    sub = client.node.create_subscription(PointCloud2, "/replayed/estimate", estimates.append,
                                          qos.reliable())
    estimator = start_node("tissue-estimator", "--ros-args", "-p", "method:=pca_map",
                           "-r", "/tissue/observation:=/replayed/observation",
                           "-r", "/tissue/mesh_estimate:=/replayed/estimate")
    client.spin_until(lambda: sub.get_publisher_count() > 0, 30, "the estimator")
    replay = start_node("tissue-replay", str(recorded), "--topics", "/tissue/observation",
                        "--remap", "/tissue/observation:=/replayed/observation", "--rate", "4")
    client.spin_until(lambda: len(estimates) >= 6, 60, "an estimate per replayed observation")
    replay.proc.wait(timeout=30)
    assert replay.proc.returncode == 0, replay.log()
    recorded_stamps = [stamp_to_ns(m.header.stamp) for m in read_bag(recorded)["/tissue/observation"]]
    assert [stamp_to_ns(m.header.stamp) for m in estimates] == recorded_stamps
    assert estimator.alive()


def test_offline_replay_accepts_ros_arguments_and_refuses_unknown_flags(recorded, tmp_path):
    out = tmp_path / "naive"
    ok = subprocess.run([executable("tissue-replay"), str(recorded), "--offline-estimate",
                         str(out), "--method", "naive", "--ros-args", "--log-level", "warn"],
                        capture_output=True, text=True, timeout=60)
    assert ok.returncode == 0, ok.stderr
    assert (out / "metadata.yaml").exists()
    for wrong in (["--offline-estimat", str(tmp_path / "x")], ["--rate", "2", "--bogus"],
                  ["--method", "nonsense", "--offline-estimate", str(tmp_path / "y")]):
        proc = subprocess.run([executable("tissue-replay"), str(recorded), *wrong],
                              capture_output=True, text=True, timeout=60)
        assert proc.returncode == 2, (wrong, proc.stderr)
        assert proc.stderr.strip().splitlines()[-1].startswith("tissue-replay: error:"), proc.stderr
        assert "Traceback" not in proc.stderr
    assert not (tmp_path / "x").exists() and not (tmp_path / "y").exists()
    missing = subprocess.run([executable("tissue-replay"), str(tmp_path / "nothing")],
                             capture_output=True, text=True, timeout=60)
    assert missing.returncode == 2 and "is not a bag folder" in missing.stderr


def test_ros_arguments_are_split_from_ours_without_taking_our_remaps():
    ours, ros = split_ros_args(["bag", "--remap", "/a:=/b", "--ros-args", "-r", "__ns:=/x",
                                "--log-level", "warn", "--", "--rate", "2", "--ros-args", "-p",
                                "use_sim_time:=false"])
    assert ours == ["bag", "--remap", "/a:=/b", "--rate", "2"]
    assert ros == ["--ros-args", "-r", "__ns:=/x", "--log-level", "warn", "--ros-args", "-p",
                   "use_sim_time:=false"]
    assert split_ros_args(["bag", "--topics", "/t"]) == (["bag", "--topics", "/t"], [])


RELIABLE_TOPICS = {"/tissue/observation": PointCloud2, "/tissue/mesh_true": PointCloud2,
                   "/tissue/mesh_estimate": PointCloud2, "/tissue/pull_command": PathMsg,
                   "/tissue/pull_executed": PathMsg}


def test_replay_at_rate_10_keeps_the_order_and_loses_nothing(recorded, start_node, client):
    got: dict[str, list[int]] = {t: [] for t in RELIABLE_TOPICS}
    markers: list[MarkerArray] = []
    for topic, cls in RELIABLE_TOPICS.items():  # subscribed as the contract's consumers do
        client.node.create_subscription(
            cls, "/rr" + topic, lambda m, t=topic: got[t].append(stamp_to_ns(m.header.stamp)),
            qos.reliable())
    client.node.create_subscription(MarkerArray, "/rr/tissue/markers", markers.append, qos.reliable())
    replay = start_node("tissue-replay", str(recorded), "--topics", *RELIABLE_TOPICS,
                        "--remap", *[f"{t}:=/rr{t}" for t in RELIABLE_TOPICS], "--rate", "10",
                        "--markers", "--ros-args", "-r", "__ns:=/rr")
    recorded_msgs = read_bag(recorded)
    expected = {t: [stamp_to_ns(m.header.stamp) for m in recorded_msgs[t]] for t in RELIABLE_TOPICS}
    client.spin_until(lambda: not replay.alive() and got == expected, 60,
                      "every replayed message, in recorded order")
    assert replay.proc.returncode == 0, replay.log()
    # The markers the runner drew, regenerated: one set per replayed pull command.
    assert [stamp_to_ns(m.markers[0].header.stamp) for m in markers] == \
        expected["/tissue/pull_command"]
    assert {m.ns for m in markers[0].markers} == {"target", "mesh_true", "mesh_estimate", "pull"}


def test_a_replay_into_an_estimator_that_has_run_gets_an_estimate_per_frame(
        start_node, client, tmp_path):
    """Issue 30: the estimator has run (its belief reset is newer than every recorded frame);
    the replay of a 5-episode bag's observations brings the bag's belief resets along, and the
    estimator answers every replayed frame instead of dropping them as older than its reset."""
    out = tmp_path / "five"
    proc = subprocess.run([executable("tissue-graph"), "--episodes", "5", "--steps", "2",
                           "--method", "naive", "--output", str(out), "--quiet"],
                          capture_output=True, text=True, timeout=180)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    estimates: list[PointCloud2] = []
    sub = client.node.create_subscription(PointCloud2, "/tissue/mesh_estimate", estimates.append,
                                          qos.reliable())
    # A fusing estimator (its belief has resets to take); pca-free and quick, so it keeps up
    # with the recorded pace.
    estimator = start_node("tissue-estimator", "--ros-args", "-p", "method:=gaussian",
                           "-p", "robust:=false", "-p", "posterior_modes:=0")
    client.spin_until(lambda: sub.get_publisher_count() > 0, 30, "the estimator")
    bag = out / "bag"
    frames = [stamp_to_ns(m.header.stamp) for m in read_bag(bag)["/tissue/observation"]]
    for _ in range(2):  # the first run makes it an estimator that has run
        estimates.clear()
        replay = start_node("tissue-replay", str(bag), "--topics", "/tissue/observation")
        replay.proc.wait(timeout=60)
        assert replay.proc.returncode == 0, replay.log()
        client.spin_for(1.0)
    answered = {stamp_to_ns(m.header.stamp) for m in estimates} & set(frames)
    assert len(frames) == 15 and len(answered) >= 0.95 * len(frames), (
        len(answered), estimator.log()[-3000:])
    assert "dropped frame" not in estimator.log(), estimator.log()
