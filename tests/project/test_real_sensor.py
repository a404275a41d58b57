"""examples/real_sensor/ run as a user runs it (issue 30): its own process, with the project's
installed packages only for the contract, against the real estimator and planner nodes, no
simulator and no runner. 300 frames at 30 Hz: an estimate for at least 99% of them, and one
pull for each of 3 plan requests within 0.5 s of the request."""
from __future__ import annotations

import pytest

import json
import subprocess
import sys

from conftest import REPO

pytestmark = pytest.mark.graph
"""Starts node processes or studies: the graph tier (tests/conftest.py)."""


EXAMPLE = REPO / "examples" / "real_sensor" / "tracker_client.py"


def test_the_real_sensor_example_gets_estimates_and_pulls(start_node, tmp_path):
    estimator = start_node("tissue-estimator", "--ros-args", "-p", "method:=gaussian")
    planner = start_node("tissue-planner")
    summary = tmp_path / "summary.json"
    run = subprocess.run([sys.executable, str(EXAMPLE), "--frames", "300", "--rate", "30",
                          "--requests", "3", "--summary", str(summary)],
                         capture_output=True, text=True, timeout=180)
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    result = json.loads(summary.read_text())
    assert result["estimates"] >= 0.99 * 300, result
    assert result["requests"] == 3 and len(result["pull_latency_s"]) == 3, result
    assert max(result["pull_latency_s"]) <= 0.5, result
    assert result["rmse_last"] < result["rmse_first"], result  # the filter sharpens
    assert estimator.alive() and planner.alive()
    assert "WARN" not in planner.log(), planner.log()
