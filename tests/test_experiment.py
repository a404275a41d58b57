"""The main job on a short run: tissue-experiment through the ROS graph, then its report.

summary.json's numbers must be recomputable from the per-condition metrics.json files, and
those from the bags.
"""
from __future__ import annotations

import json
import subprocess

import numpy as np
import pytest

from tissue_runner.metrics import SUCCESS_THRESHOLD, load_metrics
from tissue_runner.report import recompute_metrics_from_bag

from conftest import executable

CONDITIONS = ["oracle_1step", "learned_1step", "naive_2step", "oracle_1step_2000cand"]
EPISODES = 3


@pytest.fixture(scope="module")
def short_run(tmp_path_factory):
    root = tmp_path_factory.mktemp("experiment")
    cmd = [executable("tissue-experiment"), "--episodes", str(EPISODES), "--scenarios", "beyond_edge",
           "--root", str(root), "--run", "short", "--conditions", *CONDITIONS]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return root / "short"


def test_the_report_and_its_plots_exist(short_run):
    report = (short_run / "report.md").read_text()
    assert "## Scenario `beyond_edge`" in report
    for plot in ("scatter_1step", "initial_exposure", "oracle_budget", "episodes"):
        path = short_run / "plots" / f"beyond_edge_{plot}.png"
        assert path.stat().st_size > 1000 and f"plots/{path.name}" in report
    experiment = json.loads((short_run / "experiment.json").read_text())
    assert set(experiment["exit_codes"]) == {f"beyond_edge/{c}" for c in CONDITIONS}
    assert all(code == 0 for code in experiment["exit_codes"].values())


def test_summary_is_recomputable_from_metrics_and_metrics_from_bags(short_run):
    summary = json.loads((short_run / "summary.json").read_text())
    conditions = summary["scenarios"]["beyond_edge"]["conditions"]
    for name in CONDITIONS:
        folder = short_run / "beyond_edge" / name
        info, records = load_metrics(folder / "metrics.json")
        assert len(records) == EPISODES and all(r.failed is None for r in records)
        improvements = np.array([r.exposures[-1] - r.exposures[0] for r in records])
        assert conditions[name]["mean_improvement"] == pytest.approx(improvements.mean(), abs=1e-12)
        assert conditions[name]["success_rate"] == pytest.approx((improvements > SUCCESS_THRESHOLD).mean())
        assert conditions[name]["n"] == EPISODES
        # ... and the metrics from the bag's true meshes.
        assert recompute_metrics_from_bag(folder) == [r.exposures for r in records]
    # Every condition ran on the same seeded episodes: same initial exposures.
    initial = {name: [r.exposures[0] for r in load_metrics(short_run / "beyond_edge" / name / "metrics.json")[1]]
               for name in CONDITIONS}
    assert len({tuple(v) for v in initial.values()}) == 1
