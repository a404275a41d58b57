"""Pure runner pieces: metrics, the bag recorder, markers and the graph's parameter merge."""
from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.highlevel import AnyReader
from sensor_msgs.msg import PointCloud2

from tissue_contract.codecs import decode_mesh, encode_mesh, ns_to_stamp
from tissue_contract.grid import REFERENCE
from tissue_model.scenarios import get_scenario
from tissue_record.bag.typestore import TYPESTORE
from tissue_record.bag.writer import BagRecorder
from tissue_record.metrics import EpisodeRecord, RunInfo, load_metrics, summarise, write_metrics
from tissue_runner.markers import MarkerEncoder, step_markers
from tissue_study.configure import consistent, load_params


def test_summary_of_known_records(tmp_path: Path):
    records = [EpisodeRecord(0, [0.5, 0.7], [1, 2]), EpisodeRecord(1, [1.0, 1.0], [3, 4]),
               EpisodeRecord(2, [0.8, 0.83], [5, 6]), EpisodeRecord(3, [0.6], [7], failed="x silent")]
    s = summarise(records)
    assert s["episodes_completed"] == 3 and s["episodes_failed"] == 1
    assert s["mean_improvement"] == pytest.approx((0.2 + 0.0 + 0.03) / 3)
    assert s["success_rate"] == pytest.approx(1 / 3)
    assert s["fully_exposed_share"] == pytest.approx(1 / 3)
    assert s["improvable_episodes"] == 2
    info = RunInfo("paper", "oracle", 200, 1, 0, 4)
    write_metrics(tmp_path / "metrics.json", info, records)
    info2, back = load_metrics(tmp_path / "metrics.json")
    assert info2 == info and back == records


def test_recorder_writes_a_bag_that_reads_back(tmp_path: Path):
    bag = tmp_path / "bag"
    rec = BagRecorder(bag, {"/tissue/mesh_true": "sensor_msgs/msg/PointCloud2"})
    state = REFERENCE + np.float32(0.01)
    data = serialize_message(encode_mesh(state, ns_to_stamp(42), "tissue"))
    rec.write("/tissue/mesh_true", 1000, data)
    rec.write("/tissue/mesh_true", 2000, data)
    rec.close()
    rec.close()  # idempotent
    assert (bag / "metadata.yaml").exists()
    with AnyReader([bag], default_typestore=TYPESTORE) as reader:
        got = [(t, bytes(d)) for _, t, d in reader.messages()]
    assert [t for t, _ in got] == [1000, 2000]
    np.testing.assert_array_equal(decode_mesh(deserialize_message(got[0][1], PointCloud2)), state)
    with pytest.raises(FileExistsError):
        BagRecorder(bag, {})


def test_markers_layout():
    target = get_scenario("paper").target
    grasp, release = np.array([0.5, 0.9]), np.array([0.5, 1.0])
    arr = step_markers(ns_to_stamp(5), "tissue", target, REFERENCE, None, (grasp, release))
    by_ns = {m.ns: m for m in arr.markers}
    assert set(by_ns) == {"target", "mesh_true", "mesh_estimate", "pull"}
    assert len(by_ns["mesh_true"].points) == 2 * (2 * 30 * 29)
    assert by_ns["mesh_estimate"].action == by_ns["mesh_estimate"].DELETE
    assert len(by_ns["target"].points) == 5 and by_ns["pull"].points[1].y == pytest.approx(1.0)
    assert all(m.header.frame_id == "tissue" for m in arr.markers)


@pytest.mark.parametrize("scenario", ["paper", "beyond_edge"])
def test_marker_encoder_writes_step_markers_bytes(scenario):
    """The raw-publish fast path decodes to the message it stands for, field for field, in every
    layout (parts present or deleted), for float32 and float64 meshes, odd values and stamps.
    (Not the bytes: rclpy's serializer leaves CDR padding bytes as it finds them.)"""
    from builtin_interfaces.msg import Time
    from visualization_msgs.msg import MarkerArray

    target = get_scenario(scenario).target
    encoder = MarkerEncoder("tissue")
    rng = np.random.default_rng(3)
    for trial in range(24):
        true = (REFERENCE + rng.normal(0, 0.05, REFERENCE.shape)).astype(np.float32)
        estimate = REFERENCE + rng.normal(0, 0.05, REFERENCE.shape)  # float64
        if trial == 7:
            estimate[3, 4] = [1e300, -0.0]
        pull = (rng.normal(size=2), rng.normal(size=2).astype(np.float32))
        parts = [p if (trial >> k) & 1 else None for k, p in enumerate((true, estimate, pull))]
        stamp = Time(sec=int(rng.integers(-2**31, 2**31)), nanosec=int(rng.integers(0, 10**9)))
        got = deserialize_message(encoder.encode(stamp, target, *parts), MarkerArray)
        # What a subscriber of the message gets (its float32 colours as float32).
        sent = deserialize_message(serialize_message(step_markers(stamp, "tissue", target, *parts)),
                                   MarkerArray)
        assert got == sent, f"layout {trial % 8}"
    assert len(encoder._templates) == 8


def test_graph_params_agree_across_nodes(tmp_path: Path):
    params = load_params()
    params["tissue_runner"]["ros__parameters"].update(steps=2, seed=9, scenario="beyond_edge")
    before = copy.deepcopy(params)
    merged = consistent(params, tmp_path)
    sim = merged["tissue_sim"]["ros__parameters"]
    assert (sim["seed"], sim["scenario"]) == (9, "beyond_edge")
    assert "pulls_per_episode" not in sim  # the episode's shape: the runner sets it at run time
    assert merged["tissue_estimator"]["ros__parameters"]["scenario"] == "beyond_edge"
    assert merged["tissue_estimator"]["ros__parameters"]["noise_std"] == sim["noise_std"]
    assert merged["tissue_runner"]["ros__parameters"]["output"] == str(tmp_path)
    assert params == before  # the input untouched


def test_remote_parameters_ask_again_when_a_reply_is_lost():
    """A reply Fast DDS dropped (the server had not matched the reply reader yet) leaves a
    future that never completes; the runner asks again within its timeout instead of failing."""
    from rcl_interfaces.msg import SetParametersResult
    from rcl_interfaces.srv import SetParameters

    from tissue_runner import remote_params
    from tissue_runner.remote_params import RemoteParameters

    class Future:
        def __init__(self, answered: bool) -> None:
            self.answered = answered

        def done(self) -> bool:
            return self.answered

        def result(self):
            return SetParameters.Response(results=[SetParametersResult(successful=True)])

    class LossyClient:
        def __init__(self, lost: int) -> None:
            self.lost, self.sent, self.abandoned = lost, 0, 0

        def service_is_ready(self) -> bool:
            return True

        def call_async(self, request) -> Future:
            self.sent += 1
            return Future(answered=self.sent > self.lost)

        def remove_pending_request(self, future) -> None:
            self.abandoned += 1

    class Node:
        def __init__(self, client: LossyClient) -> None:
            self.client = client

        def get_namespace(self) -> str:
            return "/"

        def get_node_names_and_namespaces(self):
            return [("tissue_sim", "/")]

        def create_client(self, srv_type, name):
            return self.client

    def spin_until(done, timeout: float) -> bool:
        return done()  # no time passes: a lost reply stays lost

    original = remote_params.RESEND_AFTER
    remote_params.RESEND_AFTER = 0.0
    try:
        lossy = LossyClient(lost=2)
        remote = RemoteParameters(Node(lossy), spin_until, timeout=0.2)
        assert remote.set("tissue_sim", "seed", 3) is None
        assert (lossy.sent, lossy.abandoned) == (3, 2)
        # A service that never answers still fails, with the reason, once the timeout passes.
        silent = LossyClient(lost=10**9)
        remote = RemoteParameters(Node(silent), spin_until, timeout=0.05)
        assert "did not answer on its parameter service" in remote.set("tissue_sim", "seed", 3)
        assert silent.sent >= 2 and silent.abandoned == silent.sent
    finally:
        remote_params.RESEND_AFTER = original
