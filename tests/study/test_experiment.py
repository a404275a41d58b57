"""The main job on a short run: tissue-experiment through the ROS graph, then its report.

summary.json's numbers must be recomputable from the per-condition metrics.json files, and
those from the bags.
"""
from __future__ import annotations

import json
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from conftest import executable

from tissue_record.metrics import SUCCESS_THRESHOLD, load_metrics
from tissue_study.report import recompute_metrics_from_bag


pytestmark = pytest.mark.graph
"""Starts node processes or studies: the graph tier (tests/conftest.py)."""


CONDITIONS = ["oracle_1step", "learned_1step", "naive_2step", "oracle_1step_2000cand"]
EPISODES = 3


@pytest.fixture(scope="module")
def short_run(tmp_path_factory):
    root = tmp_path_factory.mktemp("experiment")
    cmd = [executable("tissue-experiment"), "--episodes", str(EPISODES), "--scenarios", "beyond_edge",
           "--root", str(root), "--run", "short", "--conditions", *CONDITIONS,
           # One graph at a time: eight processes starting at once on two cores sometimes lost
           # a graph's first observation (a start-up race the runner cannot yet recover from).
           "--jobs", "1"]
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
    initial = {name: [r.exposures[0]
                      for r in load_metrics(short_run / "beyond_edge" / name / "metrics.json")[1]]
               for name in CONDITIONS}
    assert len({tuple(v) for v in initial.values()}) == 1


def _processes_mentioning(text: str) -> list[str]:
    found = []
    for proc in Path("/proc").iterdir():
        try:
            cmdline = (proc / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        if text in cmdline:
            found.append(cmdline)
    return found


def test_interrupting_the_experiment_stops_every_node(tmp_path):
    run_dir = tmp_path / "interrupted"
    proc = subprocess.Popen([executable("tissue-experiment"), "--episodes", "500", "--scenarios",
                             "paper", "--root", str(tmp_path), "--run", "interrupted",
                             "--conditions", "naive_1step", "oracle_1step"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    metrics = run_dir / "paper" / "naive_1step" / "metrics.json"
    deadline = time.monotonic() + 60
    while not (metrics.exists() and json.loads(metrics.read_text())["episode_records"]):
        assert time.monotonic() < deadline and proc.poll() is None, "no episode ran"
        time.sleep(0.2)
    proc.send_signal(signal.SIGINT)
    assert proc.wait(timeout=60) == 130
    assert _processes_mentioning(str(run_dir)) == []  # no node of the run is left behind
    for condition in ("naive_1step", "oracle_1step"):
        assert (run_dir / "paper" / condition / "bag" / "metadata.yaml").exists()
