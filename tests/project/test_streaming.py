"""A real sensor streams (issue 22): our own 30 Hz tracker against the estimator and planner
nodes, no simulator (bench/bench_streaming.py's exchange, shorter; the latency figures are the
bench's, in BENCHMARKS.md). One estimate per frame, the belief sharpening over a static sheet, no
pull unasked, one pull per request stamped with its estimate, an executed pull placed by its
stamp while frames kept coming, a reset back to a fresh estimator, and bad input warned about
without a crash."""
from __future__ import annotations

import importlib.util

import pytest

from conftest import REPO

pytestmark = pytest.mark.graph


def _bench(name: str):
    """A bench script as a module (bench/ is scripts, not a package)."""
    spec = importlib.util.spec_from_file_location(name, REPO / "bench" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


run = _bench("bench_streaming").run


def test_a_streaming_tracker_gets_a_filtered_estimate_per_frame_and_one_plan_when_it_asks(
        tmp_path):
    result = run(static=40, after=35, rate=30.0, log_dir=tmp_path)
    assert result["answered_share"] >= 0.9, result
    assert result["static_rmse_ratio_30"] <= 0.5, result["static_rmse"]
    assert result["pulls_without_request"] == 0
    assert result["request_answer_stamp_ok"] and result["request_answer_s"] <= 0.5, result
    assert result["pulls_answering_the_request"] == 1
    assert result["post_pull_ratio_30"] <= 0.8, result["post_pull_rmse"]
    assert result["post_pull_frames_in_belief"][0] == 1  # the pull's belief, then frame by frame
    assert result["new_tissue_equals_fresh"], result
    assert result["bad_input_pulls"] == 0 and all(result["nodes_alive"].values()), result
    assert all(result["warnings"].values()), result["warnings"]
