"""Relative names: two graphs share one DDS domain under two namespaces, each unchanged; a
runner that meets a simulator it cannot tell from its own stops with one error line."""
from __future__ import annotations

import pytest

import json
import time
from pathlib import Path

from tissue_contract.codecs import stamp_to_ns
from tissue_record.metrics import load_metrics

from fixtures.bags import read_bag

STEPS, EPISODES, CANDIDATES = 2, 2, 50


pytestmark = pytest.mark.graph
"""Starts node processes or studies: the graph tier (tests/conftest.py)."""


def _wait(procs, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    for proc in procs:
        proc.proc.wait(timeout=max(1.0, deadline - time.monotonic()))


def _start_graph(start_node, namespace: str, seed: int, method: str, out: Path):
    """The four nodes as four terminals would start them: only the runner knows ``steps``."""
    ros = ["--ros-args", "-r", f"__ns:={namespace}"]
    start_node("tissue-sim", *ros, "-p", f"seed:={seed}")
    start_node("tissue-estimator", *ros, "-p", f"method:={method}")
    start_node("tissue-planner", *ros, "-p", f"num_candidates:={CANDIDATES}")
    return start_node("tissue-runner", *ros, "-p", f"episodes:={EPISODES}", "-p", f"steps:={STEPS}",
                      "-p", f"seed:={seed}", "-p", f"output:={out}", "-p", "progress:=false")


def test_two_namespaced_graphs_share_a_domain_and_each_runs_unchanged(start_node, tmp_path):
    from tissue_estimator.registry import make_estimator
    from tissue_model.scenarios import get_scenario
    from tissue_planner.planner import Planner, PlannerConfig
    from tissue_study.graphs.inprocess import run_inprocess

    graphs = {"/a": (3, "oracle"), "/b": (4, "naive")}
    runners = {ns: _start_graph(start_node, ns, seed, method, tmp_path / ns.strip("/"))
               for ns, (seed, method) in graphs.items()}
    _wait(runners.values(), 120)
    target = get_scenario("paper").target
    for ns, (seed, method) in graphs.items():
        out = tmp_path / ns.strip("/")
        assert runners[ns].proc.returncode == 0, runners[ns].log()
        info, records = load_metrics(out / "metrics.json")
        assert info.method == method and info.num_candidates == CANDIDATES and info.seed == seed
        # Exactly the exposures of one graph alone (the in-process loop is tested equal to it).
        alone = run_inprocess("paper", seed=seed, episodes=EPISODES, steps=STEPS,
                              estimator=make_estimator(method, "paper"),
                              planner=Planner(target, PlannerConfig(num_candidates=CANDIDATES)))
        assert [r.exposures for r in records] == [r.exposures for r in alone]
        # The bag holds this graph's messages only, under the names they resolve to here.
        msgs = read_bag(out / "bag")
        assert {t.rsplit("/tissue/", 1)[0] for t in msgs} == {ns}
        true = [stamp_to_ns(m.header.stamp) for m in msgs[f"{ns}/tissue/mesh_true"]]
        assert true == [s for r in records for s in r.stamps]


def _one_error(runner) -> str:
    log = runner.log()
    errors = [line for line in log.splitlines() if "ERROR" in line or "FATAL" in line]
    assert len(errors) == 1 and "Traceback" not in log, log
    return errors[0]


def _no_episode_recorded(out: Path) -> None:
    metrics = out / "metrics.json"
    assert not metrics.exists() or json.loads(metrics.read_text())["episode_records"] == []


def test_a_runner_stops_on_a_simulator_with_other_settings(start_node, tmp_path):
    start_node("tissue-sim", "--ros-args", "-p", "seed:=7")  # another graph's simulator
    runner = start_node("tissue-runner", "--ros-args", "-p", "seed:=1", "-p", "episodes:=3",
                        "-p", f"output:={tmp_path / 'run'}", "-p", "startup_timeout:=1.0",
                        "-p", "progress:=false")
    runner.proc.wait(timeout=60)
    assert runner.proc.returncode == 1
    assert "runs with other settings than this runner: seed=7 (runner expects 1)" in _one_error(runner)
    _no_episode_recorded(tmp_path / "run")


def test_a_runner_stops_when_a_second_simulator_shares_its_namespace(start_node, client,
                                                                    tmp_path):
    start_node("tissue-sim", "--ros-args", "-p", "seed:=0")
    start_node("tissue-sim", "--ros-args", "-p", "seed:=0")  # same settings: indistinguishable
    # The case under test is two simulators in the graph when the runner looks: both started
    # (on a busy machine the second may still be importing when a runner's 3 s are up), and
    # a start-up long enough for the runner's own participant to discover both (at 3 s it named
    # the missing estimator and planner first in about half the runs, idle machine included).
    client.spin_until(lambda: client.node.count_publishers("/tissue/mesh_true") >= 2, 60,
                      "both simulators in the graph")
    runner = start_node("tissue-runner", "--ros-args", "-p", "episodes:=3",
                        "-p", f"output:={tmp_path / 'run'}", "-p", "startup_timeout:=8.0",
                        "-p", "progress:=false")
    runner.proc.wait(timeout=60)
    assert runner.proc.returncode == 1
    assert "2 simulators publish on /tissue/mesh_true" in _one_error(runner)
    _no_episode_recorded(tmp_path / "run")
