"""tissue-replay: a recorded observation stream drives a new estimator, live and offline."""
from __future__ import annotations

import subprocess

import pytest
from sensor_msgs.msg import PointCloud2

from tissue_runner.replay import estimate_offline
from tissue_sim import interfaces as ifc
from tissue_sim.codecs import stamp_to_ns

from conftest import executable
from test_runner_graph import read_bag


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    out = tmp_path_factory.mktemp("replay") / "run"
    cmd = [executable("tissue-graph"), "--episodes", "2", "--steps", "2", "--method", "naive",
           "--output", str(out), "--quiet"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=180)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    return out / "bag"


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
                                          ifc.RELIABLE)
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
