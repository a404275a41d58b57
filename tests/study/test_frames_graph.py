"""The simulator as a camera through the graph (issue 22): with K frames per observation every
frame is estimated and recorded, the belief holds the frames of its state, one plan is asked per
step on its last frame, and a step's metrics use that frame; with one frame the exposures are the
ones a stored run of the code before frames had (tests/fixtures/k1_exposures.json)."""
from __future__ import annotations

import json

import pytest

from tissue_contract.codecs import decode_estimate_report, stamp_to_ns
from tissue_model.exposure import exposure
from tissue_record.bag.steplog import StepLog
from tissue_record.layout import FRAMES_KEY
from tissue_record.metrics import load_metrics
from tissue_study.experiment.run import run_experiment
from tissue_study.study import Condition

from conftest import REPO
from fixtures.bags import read_bag

pytestmark = pytest.mark.graph
"""Starts node processes or studies: the graph tier (tests/conftest.py)."""


FRAMES = 4


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    out = tmp_path_factory.mktemp("frames")
    chosen = [Condition("gaussian", 2, frames=FRAMES), Condition("residual_mlp", 2),
              Condition("gaussian", 2, fuse="off"), Condition("naive", 1)]
    record = run_experiment(out / "run", 6, 0, ["beyond_edge", "paper"], chosen=chosen,
                            prefixes=False)
    return out / "run", record


def test_every_frame_is_estimated_and_recorded_and_one_plan_is_asked_per_step(runs):
    run_dir, record = runs
    folder = run_dir / "paper" / f"gaussian_2step_frames-{FRAMES}"
    assert record["exit_codes"][f"paper/{folder.name}"] == 0, record.get("errors")
    info, records = load_metrics(folder / "metrics.json")
    assert info.extra[FRAMES_KEY] == FRAMES and len(records) == 6
    log = StepLog.from_bag(folder / "bag")
    assert len(log.observations) == len(log.estimates) == len(log.true) == 6 * 3 * FRAMES
    assert log.requests == [s for r in records for s in r.stamps[:-1]]
    assert len(log.resets) == 6 and len(log.pulls) == len(log.executed) == 6 * 2
    diagnostics = {stamp_to_ns(m.header.stamp): decode_estimate_report(m)
                   for m in read_bag(folder / "bag")["/tissue/estimate_diagnostics"]}
    for r in records:
        for stamp in r.stamps:
            frames = log.step_frames(stamp)
            assert len(frames) == FRAMES and frames[-1] == stamp  # the plan's is the last
            # the belief holds its state's frames: after a reset 1..K, after a pull 1..K too
            assert [diagnostics[f].frames for f in frames] == list(range(1, FRAMES + 1))
            assert all(diagnostics[f].fused for f in frames[1:])
        assert r.exposures == [exposure(log.true[s], log.target) for s in r.stamps]
    # One frame per step: a request per step, a frame per observation.
    one = StepLog.from_bag(run_dir / "paper" / "gaussian_2step_fuse-off" / "bag")
    assert len(one.requests) == 6 * 2 and len(one.observations) == 6 * 3


def test_one_frame_per_step_gives_the_stored_runs_exposures(runs):
    run_dir, record = runs
    stored = json.loads((REPO / "tests" / "fixtures" / "k1_exposures.json").read_text())
    for key, exposures in stored.items():
        assert record["exit_codes"][key] == 0
        _, records = load_metrics(run_dir / key / "metrics.json")
        assert [r.exposures for r in records] == exposures, key


def test_the_first_frames_rmse_is_the_planned_ones_where_there_is_one_frame(runs):
    """One RMSE definition in the frames table: with one frame per observation the first frame
    is the one planned on, so its two RMSE columns agree; with K frames the first frames' error
    is larger than the last's (the filter has seen one frame of the state)."""
    from tissue_study.report import stats
    from tissue_study.report.effects import first_frame_rmse
    from tissue_study.report.load import load_condition, planned_on_only

    run_dir, _ = runs
    one = planned_on_only(load_condition(run_dir / "paper" / "gaussian_2step_fuse-off"))
    assert one.log is not None
    assert first_frame_rmse(one) == pytest.approx(stats.rmse(one.log)[0], rel=1e-12)
    many = load_condition(run_dir / "paper" / f"gaussian_2step_frames-{FRAMES}")
    planned = planned_on_only(many)
    assert planned.log is not None
    assert first_frame_rmse(many) > stats.rmse(planned.log)[0]
