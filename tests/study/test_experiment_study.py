"""A short seeded experiment with the study's new kinds of condition: fusion off, and a planner
objective set per condition. Each goes into its node's params block; a node that does not
declare a parameter of its block (rclpy keeps undeclared overrides unused) still runs."""
from __future__ import annotations

import json

import numpy as np
import pytest
import yaml

from tissue_record.params_file import ESTIMATOR_NODE, PLANNER_NODE, RUNNER_NODE, node_params, node_value
from tissue_record import layout, params_file
from tissue_record.bag.steplog import StepLog
from tissue_study import configure
from tissue_study.experiment.run import run_experiment
from tissue_study.report import build_report
from tissue_study.report.summary import NODE_SETTINGS
from tissue_study.study import Condition


pytestmark = pytest.mark.graph
"""Starts node processes or studies: the graph tier (tests/conftest.py)."""


EPISODES = 3
SCENARIO = "beyond_edge"
FUSED, UNFUSED = Condition("gaussian", 2), Condition("gaussian", 2, fuse="off")
# The study's objective conditions are on study.BEST_METHOD; any estimator carries the parameter.
OBJECTIVE = Condition("gaussian", 1, objective="mean")
UNDECLARED = "not_declared_by_any_node"


@pytest.fixture(scope="module")
def short_run(tmp_path_factory):
    root = tmp_path_factory.mktemp("study")
    base = configure.load_params()
    for node in params_file.NODE_NAMES.values():
        node_params(base, node)[UNDECLARED] = 1
    graph_yaml = root / "graph.yaml"
    params_file.write_params(base, graph_yaml)
    run_dir = root / "run"
    record = run_experiment(run_dir, EPISODES, 0, [SCENARIO], jobs=1, params_file=graph_yaml,
                            chosen=[FUSED, UNFUSED, OBJECTIVE])
    build_report(run_dir)
    return run_dir, record


def test_every_condition_runs_with_its_parameters_in_its_nodes_block(short_run):
    run_dir, record = short_run
    assert record["exit_codes"] == {f"{SCENARIO}/{c.name}": 0 for c in (FUSED, UNFUSED, OBJECTIVE)}
    merged = {c: yaml.safe_load((run_dir / SCENARIO / c.name / layout.PARAMS_FILE).read_text())
              for c in (FUSED, UNFUSED, OBJECTIVE)}
    assert node_value(merged[UNFUSED], ESTIMATOR_NODE, configure.FUSE_PARAMETER) is False
    assert node_value(merged[FUSED], ESTIMATOR_NODE, configure.FUSE_PARAMETER) is None
    assert node_value(merged[OBJECTIVE], PLANNER_NODE,
                                  configure.OBJECTIVE_PARAMETER) == "mean"
    assert node_value(merged[OBJECTIVE], RUNNER_NODE, UNDECLARED) == 1


def test_fusion_off_changes_only_the_estimates_after_a_pull(short_run):
    run_dir, _ = short_run
    logs, stamps = {}, {}
    for c in (FUSED, UNFUSED):
        folder = run_dir / SCENARIO / c.name
        logs[c] = StepLog.from_bag(folder / "bag")
        stamps[c] = [r["stamps"] for r in json.loads((folder / "metrics.json").read_text())[
            "episode_records"]]
    first = [(logs[c].estimates[stamps[c][0][0]], logs[c].covariances[stamps[c][0][0]])
             for c in (FUSED, UNFUSED)]
    # Before any pull both condition the same observation on the prior: the same estimate ...
    assert np.array_equal(first[0][0], first[1][0]) and np.array_equal(first[0][1], first[1][1])
    # ... after it the fused estimate also conditions on the pushed-through posterior.
    after = [logs[c].estimates[stamps[c][0][1]] for c in (FUSED, UNFUSED)]
    assert not np.array_equal(after[0], after[1])


def test_the_report_compares_fusion_and_has_calibration_from_the_covariances(short_run):
    run_dir, _ = short_run
    s = json.loads((run_dir / "summary.json").read_text())["scenarios"][SCENARIO]
    fusion = [c for c in s["comparisons"] if c["group"] == "fusion"]
    assert [(c["test"]["a"], c["test"]["b"], c["test"]["n"]) for c in fusion] == [
        (FUSED.name, UNFUSED.name, EPISODES)]
    for c in (FUSED, UNFUSED, OBJECTIVE):
        accuracy = s["accuracy"][c.name]
        assert [a["observation"] for a in accuracy] == list(range(c.steps + 1))
        assert all(a["with_covariance"] == EPISODES and 0 < a["calibration"] <= 1
                   for a in accuracy)
    assert s["conditions"][OBJECTIVE.name]["recovery"] is None  # no oracle in this run
    checks = {c["check"]: c["passed"] for c in s["consistency"]}
    assert checks[f"{UNFUSED.name}: {NODE_SETTINGS}"]
