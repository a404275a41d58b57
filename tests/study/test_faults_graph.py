"""A faulty sensor through the whole graph: outliers, swaps and blind steps from the simulator's
parameters, recorded in the run's params; blind steps answered with the prior; every estimate
what the in-process tracker makes of the recorded messages, and the same exposures as the
in-process loop with the same faults."""
from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np
import pytest
import yaml

from tissue_estimator.registry import make_estimator
from tissue_estimator.fusion import BeliefFilter
from tissue_planner.planner import Planner, paper_budget
from tissue_study.graphs.inprocess import run_inprocess, run_from_params
from tissue_record.metrics import load_metrics
from tissue_record.params_file import SIM_NODE, node_params, read_params, write_params
from tissue_study.configure import load_params
from tissue_runner.precision import DEFAULT_POSITION_BITS, round_mantissa
from tissue_contract.codecs import (decode_estimate_report, decode_mesh, decode_observation,
                                    decode_pull, stamp_to_ns)
from tissue_sim.faults import SensorFaults, fault_rng
from tissue_contract.observation import Observation
from tissue_model.scenarios import get_scenario

from conftest import executable
from fixtures.bags import read_bag

EPISODES, STEPS, SEED = 3, 2, 5
pytestmark = pytest.mark.graph
"""Starts node processes or studies: the graph tier (tests/conftest.py)."""


FAULTS = SensorFaults(outlier_share=0.1, swap_share=0.1, blind_probability=0.4)
EMPTY = Observation(indices=np.zeros(0, np.uint32), points=np.zeros((0, 2), np.float32))


@pytest.fixture(scope="module")
def faulty_run(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("faulty")
    params = load_params()
    node_params(params, SIM_NODE).update(outlier_share=FAULTS.outlier_share,
                                    swap_share=FAULTS.swap_share,
                                    blind_probability=FAULTS.blind_probability)
    write_params(params, folder / "params.yaml")
    out = folder / "run"
    cmd = [executable("tissue-graph"), "--params", str(folder / "params.yaml"),
           "--episodes", str(EPISODES), "--steps", str(STEPS), "--method", "gaussian",
           "--seed", str(SEED), "--output", str(out), "--quiet"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=180)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return out


def test_the_faults_are_recorded_and_blind_steps_answered(faulty_run):
    recorded = yaml.safe_load((faulty_run / "params.yaml").read_text())[SIM_NODE]["ros__parameters"]
    assert (recorded["outlier_share"], recorded["swap_share"], recorded["blind_probability"]) == \
        (0.1, 0.1, 0.4)
    blind = {(e, s) for e in range(EPISODES) for s in range(STEPS + 1)
             if fault_rng(SEED, e, s).random() < FAULTS.blind_probability}
    assert (0, 0) in blind and (1, 1) in blind  # a blind first step and one after a pull
    msgs = read_bag(faulty_run / "bag")
    observations = {stamp_to_ns(m.header.stamp): decode_observation(m).observation
                    for m in msgs["/tissue/observation"]}
    assert sum(o.indices.size == 0 for o in observations.values()) == len(blind)
    # Estimates are recorded at the runner's stated precision (``precision``): compare at it.
    estimates = {stamp_to_ns(m.header.stamp): decode_mesh(m) for m in msgs["/tissue/mesh_estimate"]}

    def recorded(mesh: np.ndarray) -> np.ndarray:
        return round_mantissa(mesh, DEFAULT_POSITION_BITS)

    assert estimates.keys() == observations.keys()  # every step answered, blind ones too
    reports = {stamp_to_ns(m.header.stamp): decode_estimate_report(m)
               for m in msgs["/tissue/estimate_diagnostics"]}
    assert reports.keys() == observations.keys()
    assert all((reports[s].points == 0) == (o.indices.size == 0) for s, o in observations.items())
    assert sum(r.discounted for r in reports.values()) > 0  # outliers and swaps were discounted
    # The first observation of episode 0 is blind: the scenario prior.
    first = min(observations)
    assert observations[first].indices.size == 0
    np.testing.assert_array_equal(
        estimates[first], recorded(make_estimator("gaussian", "paper").estimate_full(EMPTY).mesh))
    # Every estimate, blind ones after a pull too, is what the tracker makes of the same messages.
    executed = {stamp_to_ns(m.header.stamp): decode_pull(m) for m in msgs["/tissue/pull_executed"]}
    tracker = BeliefFilter(make_estimator("gaussian", "paper"))
    resets = sorted(stamp_to_ns(m.stamp) for m in msgs["/tissue/reset_belief"])
    previous = None
    fused_blind = 0
    for stamp in sorted(observations):
        if previous in executed:
            tracker.on_pull(previous, *executed[previous])
        for reset in resets:  # a new episode: the simulator reset the estimator's belief
            if (previous or 0) < reset < stamp:
                tracker.reset(reset)
        want = tracker.on_observation(stamp, observations[stamp])
        np.testing.assert_array_equal(estimates[stamp], recorded(want.mesh))
        assert reports[stamp].fused == tracker.fused_last
        fused_blind += tracker.fused_last and observations[stamp].indices.size == 0
        previous = stamp
    assert fused_blind >= 1


def test_the_faulty_graph_equals_the_faulty_in_process_loop(faulty_run):
    _, records = load_metrics(faulty_run / "metrics.json")
    planner = Planner(get_scenario("paper").target, paper_budget())
    local = run_inprocess("paper", seed=SEED, episodes=EPISODES, steps=STEPS,
                          estimator=make_estimator("gaussian", "paper"), planner=planner,
                          faults=FAULTS)
    assert [r.exposures for r in local] == [r.exposures for r in records]
    # The same loop set up from the very file the graph's nodes started with.
    recorded = run_from_params(read_params(faulty_run / "params.yaml"),
                          make_estimator("gaussian", "paper"), planner)
    assert [r.exposures for r in recorded] == [r.exposures for r in records]
