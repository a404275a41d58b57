"""The closed loop through the ROS graph: tissue-graph runs, bags, metrics, failure handling."""
from __future__ import annotations

import json
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from tissue_contract.codecs import stamp_to_ns
from tissue_contract.grid import COLS, ROWS
from tissue_model.exposure import exposure
from tissue_model.scenarios import get_scenario
from tissue_record.metrics import load_metrics

from conftest import executable
from fixtures.bags import read_bag

EPISODES, STEPS = 3, 2


pytestmark = pytest.mark.graph
"""Starts node processes or studies: the graph tier (tests/conftest.py)."""


def mesh_of(msg) -> np.ndarray:
    data = np.frombuffer(bytes(msg.data), dtype="<f4").reshape(ROWS, COLS, 3)
    return data[..., :2].copy()


@pytest.fixture(scope="module")
def graph_run(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("graph") / "run"
    cmd = [executable("tissue-graph"), "--episodes", str(EPISODES), "--steps", str(STEPS),
           "--method", "gaussian", "--seed", "5", "--output", str(out), "--quiet"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=180)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return out


def test_metrics_list_every_episode_and_exposure(graph_run):
    info, records = load_metrics(graph_run / "metrics.json")
    assert info.method == "gaussian" and info.num_candidates == 200 and info.steps == STEPS
    assert [r.index for r in records] == list(range(EPISODES))
    # The warm-up episode ran unrecorded, and the simulator was rewound to it.
    assert info.extra["warm_up_tries"] >= 1
    for r in records:
        assert r.failed is None and len(r.exposures) == STEPS + 1 and len(r.stamps) == STEPS + 1
    data = json.loads((graph_run / "metrics.json").read_text())
    improvements = [r.exposures[-1] - r.exposures[0] for r in records]
    assert data["mean_improvement"] == pytest.approx(np.mean(improvements))
    assert data["success_rate"] == pytest.approx(np.mean(np.array(improvements) > 0.05))


def test_bag_opens_and_matches_metrics(graph_run):
    bag = graph_run / "bag"
    assert (bag / "metadata.yaml").exists()
    msgs = read_bag(bag)
    meshes = EPISODES * (STEPS + 1)
    assert len(msgs["/tissue/mesh_true"]) == meshes
    assert len(msgs["/tissue/observation"]) == meshes
    assert len(msgs["/tissue/mesh_estimate"]) == meshes
    # The simulator asks for a plan on every observation but each episode's final one, and
    # resets the estimator's belief before each episode's first frame; the planner plans only
    # when asked.
    _, records = load_metrics(graph_run / "metrics.json")
    assert [stamp_to_ns(m.stamp) for m in msgs["/tissue/plan_request"]] == [
        s for r in records for s in r.stamps[:-1]]
    resets = [stamp_to_ns(m.stamp) for m in msgs["/tissue/reset_belief"]]
    assert len(resets) == EPISODES and all(
        reset < r.stamps[0] for reset, r in zip(resets, records))
    assert len(msgs["/tissue/pull_command"]) == EPISODES * STEPS
    assert len(msgs["/tissue/target"]) == 1
    assert "/tissue/markers" not in msgs  # a view of the others: published, not recorded
    # Estimates without their posterior modes (the planner's input), covariance kept.
    fields = {f.name for f in msgs["/tissue/mesh_estimate"][0].fields}
    assert {"x", "y", "z", "cov_xx", "cov_xy", "cov_yy"} == fields
    # Exposures recomputed from the bag's true meshes equal metrics.json's.
    _, records = load_metrics(graph_run / "metrics.json")
    target = get_scenario("paper").target
    by_stamp = {stamp_to_ns(m.header.stamp): mesh_of(m) for m in msgs["/tissue/mesh_true"]}
    for r in records:
        assert [exposure(by_stamp[s], target) for s in r.stamps] == r.exposures
    # The same file through the mcap reader.
    mcap_files = list(bag.glob("*.mcap"))
    assert len(mcap_files) == 1
    with open(mcap_files[0], "rb") as f:
        summary = make_reader(f).get_summary()
    assert {c.compression for c in summary.chunk_indexes} == {"zstd"}
    # One chunk at least per episode: the runner checkpoints after each.
    assert len(summary.chunk_indexes) >= EPISODES
    counts = {summary.channels[c].topic: n for c, n in summary.statistics.channel_message_counts.items()}
    assert counts["/tissue/mesh_true"] == meshes


def test_graph_equals_in_process_loop(graph_run):
    from tissue_estimator.registry import make_estimator
    from tissue_planner.planner import Planner, paper_budget
    from tissue_study.graphs.inprocess import run_inprocess

    _, records = load_metrics(graph_run / "metrics.json")
    scenario = get_scenario("paper")
    local = run_inprocess("paper", seed=5, episodes=EPISODES, steps=STEPS,
                          estimator=make_estimator("gaussian", "paper"),
                          planner=Planner(scenario.target, paper_budget()))
    assert [r.exposures for r in local] == [r.exposures for r in records]


def _wait_for(predicate, timeout, what):
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.1)


def _completed(metrics: Path) -> int:
    try:
        return json.loads(metrics.read_text())["episodes_completed"]
    except (FileNotFoundError, json.JSONDecodeError):
        return 0


def test_killed_estimator_is_reported_and_the_bag_survives(start_node, tmp_path):
    out = tmp_path / "run"
    # As from four terminals: only the runner knows steps, it sets the simulator's budget.
    sim = start_node("tissue-sim", "--ros-args", "-p", "seed:=2")
    est = start_node("tissue-estimator", "--ros-args", "-p", "method:=oracle")
    plan = start_node("tissue-planner", "--ros-args", "-p", "num_candidates:=50")
    runner = start_node("tissue-runner", "--ros-args", "-p", "episodes:=100", "-p", "steps:=1",
                        "-p", "seed:=2", "-p", f"output:={out}", "-p", "step_timeout:=1.5",
                        "-p", "max_consecutive_failures:=2", "-p", "progress:=false")
    _wait_for(lambda: _completed(out / "metrics.json") >= 3, 60, "three episodes")
    est.stop(signal.SIGKILL)
    runner.proc.wait(timeout=30)
    assert runner.proc.returncode == 1, runner.log()
    info, records = load_metrics(out / "metrics.json")
    done = [r for r in records if r.failed is None]
    failed = [r for r in records if r.failed is not None]
    assert len(done) >= 3 and len(failed) == 2
    # The episode after the kill has no estimate. The one in flight at the kill may have had
    # its estimate reach the runner but not the planner (a writer killed between its readers):
    # then its pull is what never comes.
    assert "/tissue/mesh_estimate silent" in failed[1].failed
    assert any(f"/tissue/{topic} silent" in failed[0].failed
               for topic in ("mesh_estimate", "pull_command")), failed[0].failed
    assert "/tissue/mesh_estimate silent" in runner.log()
    msgs = read_bag(out / "bag")
    stamps = {stamp_to_ns(m.header.stamp) for m in msgs["/tissue/mesh_true"]}
    for r in done:  # nothing recorded before the failure is lost
        assert set(r.stamps) <= stamps
    assert sim.alive() and plan.alive()
    assert "pulls_per_episode = 1 from the next reset" in sim.log()


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_runner_closes_its_bag_on_signals(start_node, tmp_path, sig):
    out = tmp_path / "run"
    start_node("tissue-sim", "--ros-args")
    start_node("tissue-estimator", "--ros-args", "-p", "method:=naive")
    start_node("tissue-planner", "--ros-args", "-p", "num_candidates:=50")
    runner = start_node("tissue-runner", "--ros-args", "-p", "episodes:=1000", "-p", "steps:=1",
                        "-p", f"output:={out}", "-p", "progress:=false")
    _wait_for(lambda: _completed(out / "metrics.json") >= 2, 60, "two episodes")
    runner.stop(sig)
    assert runner.proc.returncode == 130, runner.log()
    assert (out / "bag" / "metadata.yaml").exists()
    _, records = load_metrics(out / "metrics.json")
    msgs = read_bag(out / "bag")
    stamps = {stamp_to_ns(m.header.stamp) for m in msgs["/tissue/mesh_true"]}
    assert len(records) >= 2 and all(set(r.stamps) <= stamps for r in records if r.failed is None)


def test_markers_are_published_while_a_viewer_subscribes(client, tmp_path):
    """Markers cost more to build than the rest of a step, so the runner draws them only for a
    subscriber (a viewer such as Foxglove): every step once the runner has discovered it. The
    first episodes may run before it has (a new participant's discovery takes up to 3 s now and
    then), so the graph runs until ten steps were drawn and is then stopped with Ctrl-C."""
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from visualization_msgs.msg import MarkerArray

    from tissue_contract import topics

    markers: list = []
    # A history deep enough for a test process on a loaded machine: with the contract's keep
    # last 10, a reader that falls ten arrays (157 kB each, 25 a second) behind loses the
    # oldest, as this test did twice on a machine with load 5.
    deep = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=2000,
                      reliability=ReliabilityPolicy.RELIABLE)
    client.node.create_subscription(MarkerArray, topics.MARKERS_TOPIC, markers.append, deep)
    cmd = [executable("tissue-graph"), "--episodes", "2000", "--steps", "1", "--method",
           "gaussian", "--output", str(tmp_path / "run"), "--quiet"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        client.spin_until(lambda: len(markers) >= 10 or proc.poll() is not None, 120,
                          "ten steps' markers")
        proc.send_signal(signal.SIGINT)
        client.spin_until(lambda: proc.poll() is not None, 60, "the graph to stop")
        client.spin_for(0.5)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, proc.stdout.read().decode()[-3000:] if proc.stdout else ""
    _, records = load_metrics(tmp_path / "run" / "metrics.json")
    drawn = {stamp_to_ns(m.markers[0].header.stamp) for m in markers}
    assert len(markers) == len(drawn) >= 10
    # Every step from the first drawn one to the last, none skipped. Not those after it:
    # Ctrl-C may stop the runner while markers are still on the way (published, not yet
    # delivered), the last two episodes' once in a CI run on a slow host.
    since = [s for r in records if r.failed is None for s in r.stamps
             if min(drawn) <= s <= max(drawn)]
    assert len(since) >= 4 and set(since) <= drawn
    assert {m.ns for m in markers[0].markers} == {"target", "mesh_true", "mesh_estimate", "pull"}
