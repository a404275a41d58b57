"""Sessions: one simulator, estimator and planner serving a scenario's conditions one runner at a
time (tissue_study.graphs.session), against a whole graph per condition."""
from __future__ import annotations

import pytest

import dataclasses
import json
from pathlib import Path

import numpy as np

from tissue_record.bag.steplog import StepLog
from tissue_record.metrics import load_metrics
from tissue_record.params_file import ESTIMATOR_NODE, PLANNER_NODE, SIM_NODE, node_params
from tissue_sim.faults import FAULT_PARAMETERS, SensorFaults
from tissue_study.configure import condition_params, load_params
from tissue_study.experiment.run import run_experiment
from tissue_study.graphs.session import NODE_RUNTIME_DEFAULTS, runner_settings, session_key
from tissue_study.study import Condition


BASE = load_params()
# Fusion off, then on (the node default must come back), a faulty sensor the next condition must
# undo, an oracle in between (the true-mesh subscription), and a planner objective that the next
# condition must undo.
CONDITIONS = [Condition("gaussian", 2, fuse="off"), Condition("gaussian", 2, sensor="faulty"),
              Condition("oracle", 1, 500), Condition("gaussian", 2, 1000, samples=32),
              Condition("gaussian", 2), Condition("naive", 1, objective="mean"),
              Condition("gaussian", 1)]


def _params(c: Condition, scenario: str = "beyond_edge", seed: int = 1):
    return condition_params(BASE, scenario, seed, 2, c)


def test_a_scenarios_conditions_share_a_session_and_other_settings_do_not():
    keys = {session_key(_params(c)) for c in CONDITIONS}
    assert len(keys) == 1
    assert session_key(_params(CONDITIONS[0], scenario="paper")) not in keys
    assert session_key(_params(CONDITIONS[0], seed=2)) not in keys
    other = _params(CONDITIONS[0])
    node_params(other, ESTIMATOR_NODE)["posterior_modes"] = 4  # read at start-up only
    assert session_key(other) not in keys


def test_clean_and_faulty_conditions_share_a_session():
    # The faults are the simulator's run-time parameters, under the names it declares.
    assert FAULT_PARAMETERS == tuple(f.name for f in dataclasses.fields(SensorFaults))
    assert tuple(NODE_RUNTIME_DEFAULTS[SIM_NODE]) == FAULT_PARAMETERS  # the session sets them
    faulty = _params(Condition("residual_mlp", 2, sensor="faulty"))
    assert session_key(faulty) == session_key(_params(CONDITIONS[0]))
    assert "tissue_sim.outlier_share=0.1" in runner_settings(faulty)


def test_every_runtime_value_is_set_defaults_included():
    assert runner_settings(_params(Condition("gaussian", 2, fuse="off"), seed=1)) == [
        "tissue_estimator.method=gaussian", "tissue_estimator.fuse_pulls=false",
        "tissue_estimator.robust=true", "tissue_planner.num_candidates=200",
        "tissue_planner.objective=expected", "tissue_planner.num_samples=16",
        "tissue_planner.top_k=16", "tissue_sim.outlier_share=0.0",
        "tissue_sim.swap_share=0.0", "tissue_sim.blind_probability=0.0"]
    unfused_then_default = runner_settings(_params(Condition("naive", 1, objective="mean")))
    assert "tissue_estimator.fuse_pulls=true" in unfused_then_default
    assert "tissue_planner.objective=mean" in unfused_then_default
    assert PLANNER_NODE in json.dumps(unfused_then_default)
    larger = runner_settings(_params(Condition("residual_mlp", 2, 1000, samples=32)))
    assert {"tissue_planner.num_candidates=1000", "tissue_planner.num_samples=32",
            "tissue_planner.top_k=32"} <= set(larger)


def _steps(folder: Path) -> tuple[list[list[float]], list[np.ndarray]]:
    _, records = load_metrics(folder / "metrics.json")
    log = StepLog.from_bag(folder / "bag")
    estimates = [log.estimates[s] for r in records for s in r.stamps]
    return [r.exposures for r in records], estimates


@pytest.mark.graph
def test_conditions_in_one_session_equal_a_graph_each(tmp_path: Path):
    """Same exposures and bit-identical estimates at every step, condition by condition."""
    # prefixes=False: every condition runs (gaussian_1step is not read off gaussian_2step).
    shared = run_experiment(tmp_path / "shared", 2, 1, ["beyond_edge"], chosen=CONDITIONS,
                            prefixes=False)
    fresh = run_experiment(tmp_path / "fresh", 2, 1, ["beyond_edge"], chosen=CONDITIONS,
                           fresh_graphs=True, prefixes=False)
    for record in (shared, fresh):
        assert all(code == 0 for code in record["exit_codes"].values()), record
    assert shared["graphs"] == "sessions" and fresh["graphs"] == "one per condition"
    assert len(list((tmp_path / "shared" / "sessions").iterdir())) == 1  # one session served all
    for c in CONDITIONS:
        a, b = (_steps(tmp_path / run / "beyond_edge" / c.name) for run in ("shared", "fresh"))
        assert a[0] == b[0], c.name
        assert len(a[1]) == len(b[1])
        for x, y in zip(a[1], b[1]):
            np.testing.assert_array_equal(x, y)
