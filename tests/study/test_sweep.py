"""The sensing sweep (tissue-sweep, tissue_study.sweep, report/sweep.py): its conditions and
the parameters they set, one session per sensor setting and a worker kept to one, the report's
statistics on made-up episodes, and a short sweep through the graph."""
from __future__ import annotations

import json
import os
import subprocess
import threading
from pathlib import Path

import numpy as np
import pytest

from conftest import executable

from tissue_record.params_file import ESTIMATOR_NODE, SIM_NODE, node_params
from tissue_study.configure import condition_params, consistent, load_params
from tissue_study.experiment.sweep_cli import session_group
from tissue_study.experiment.workers import StudyState
from tissue_study.graphs.session import session_key
from tissue_study.report.sweep import Reduced, summarise_sweep_scenario
from tissue_study.study import METHOD_ORDER, REFERENCE_METHOD, main_condition
from tissue_study.sweep import (CAMERA, PAPER_SETTING, UNIFORM, Setting, axis_settings,
                                check_setting, grid_settings, setting_of, sweep_conditions)


def test_the_paper_setting_is_the_main_condition_and_others_set_the_simulator():
    assert PAPER_SETTING.condition("gaussian") == main_condition("gaussian", 1)
    base = load_params()
    harsh = Setting(CAMERA, 10, 0.05).condition("gaussian")
    assert harsh.name == "gaussian_1step_observed-10_noise-0.05_camera-on"
    assert setting_of(harsh) == Setting(CAMERA, 10, 0.05)
    params = consistent(condition_params(base, "paper", 0, 5, harsh), Path("out"))
    sim = node_params(params, SIM_NODE)
    assert (sim["num_observed"], sim["noise_std"], sim["camera"]) == (10, 0.05, True)
    assert node_params(params, ESTIMATOR_NODE)["noise_std"] == 0.05  # the estimator assumes it
    plain = consistent(condition_params(base, "paper", 0, 5, main_condition("gaussian", 1)),
                       Path("out"))
    assert "camera" not in node_params(plain, SIM_NODE)  # the main job's params are as they were


def test_a_setting_is_a_session_and_its_estimators_share_it():
    base = load_params()

    def key(setting: Setting, method: str) -> str:
        return session_key(condition_params(base, "paper", 0, 5, setting.condition(method)))

    settings = axis_settings()
    keys = {s: key(s, "naive") for s in settings}
    assert len(set(keys.values())) == len(settings)
    assert all(key(s, "gaussian") == keys[s] for s in settings)


def test_the_sweep_runs_every_estimator_in_every_setting_and_the_oracle_twice():
    settings = axis_settings()
    assert len(settings) == 12 and len(grid_settings()) == 24
    assert Setting(UNIFORM, 40, 0.02) in settings and Setting(CAMERA, 80, 0.02) in settings
    chosen = sweep_conditions(settings)
    others = [m for m in METHOD_ORDER if m != REFERENCE_METHOD]
    assert len(chosen) == len(settings) * len(others) + 2
    oracles = [c for c in chosen if c.method == REFERENCE_METHOD]
    assert [setting_of(c) for c in oracles] == [PAPER_SETTING, check_setting(settings)]
    assert check_setting(settings) == Setting(CAMERA, 10, 0.02)
    assert len({c.name for c in chosen}) == len(chosen)
    for s in settings:
        assert {c.method for c in chosen if setting_of(c) == s} >= set(others)


def test_each_worker_keeps_to_one_setting(tmp_path):
    settings = [Setting(UNIFORM, m, 0.02) for m in (10, 20, 40)]
    queue = [("paper", c) for c in sweep_conditions(settings, ["naive", "gaussian", "idw"])]

    def state(group_of):
        return StudyState(tmp_path, {"elapsed_s": {}, "exit_codes": {}}, {}, 0, 2, list(queue),
                          {}, set(), threading.Event(), None, group_of=group_of)

    grouped = state(session_group)
    taken: dict[int, list] = {0: [], 1: []}
    for slot in (0, 1, 0, 1, 0, 1, 0, 1):
        run, _, _ = grouped.next_run(slot)
        taken[slot].append(session_group(run))
    # Each worker stays on its setting until it is used up; the two never share one.
    assert len(set(taken[0][:3])) == 1 and len(set(taken[1][:3])) == 1
    assert taken[0][0] != taken[1][0]
    plain = state(None)  # the main job: queue order, whatever the worker
    assert [plain.next_run(slot)[0] for slot in (0, 1, 0)] == queue[:3]


def _reduced(name, method, setting, values):
    return Reduced(name, method, setting, dict(enumerate(values)), 0.05, [40] * len(values))


@pytest.mark.graph
def test_the_report_measures_recovery_and_tests_it_against_the_oracle():
    rng = np.random.default_rng(1)
    oracle = np.where(rng.random(60) < 0.5, 0.0, rng.uniform(0.05, 0.3, 60))
    setting = Setting(UNIFORM, 10, 0.02)
    cells = summarise_sweep_scenario([
        _reduced("oracle_1step", REFERENCE_METHOD, PAPER_SETTING, oracle),
        _reduced("oracle_check", REFERENCE_METHOD, setting, oracle),
        _reduced("a", "gaussian", setting, oracle * (1 + rng.normal(0, 0.01, 60))),
        _reduced("b", "learned", setting, oracle * 0.5 + rng.normal(0, 0.005, 60) * (oracle > 0)),
    ])
    assert cells["reference"]["checks"] == [{"setting": setting.__dict__, "episodes": 60,
                                             "identical": True}]
    by = {c["method"]: c for c in cells["cells"]}
    assert by["gaussian"]["best"] and not by["learned"]["best"]
    assert by["gaussian"]["recovery"] == pytest.approx(1.0, abs=0.02)
    assert by["learned"]["recovery"] == pytest.approx(0.5, abs=0.03)
    low, high = by["learned"]["recovery_ci"]
    assert low < by["learned"]["recovery"] < high and high < 0.8
    assert by["gaussian"]["p_within"] < 0.01 and by["gaussian"]["p_below"] > 0.5
    assert by["learned"]["p_below"] < 0.01 and by["learned"]["p_vs_best"] < 0.01


@pytest.mark.graph
def test_a_short_sweep_through_the_graph(tmp_path):
    """One estimator under the camera sensor with 10 points, and the oracle's check there:
    the report's section, its numbers and its plot; the oracle plans the same episodes."""
    env = {**os.environ, "ROS_LOG_DIR": str(tmp_path / "log")}
    proc = subprocess.run([executable("tissue-sweep"), "--episodes", "4", "--estimators",
                           "naive", "--densities", "10", "--noises", "0.02", "--sensors", "camera",
                           "--scenarios", "beyond_edge", "--jobs", "1", "--root", str(tmp_path),
                           "--run", "sweep"], capture_output=True, text=True, timeout=600, env=env)
    assert proc.returncode == 0, proc.stdout + proc.stderr[-3000:]
    run = tmp_path / "sweep"
    summary = json.loads((run / "sweep.json").read_text())["scenarios"]["beyond_edge"]
    assert summary["reference"]["n"] == 4
    assert summary["reference"]["checks"][0]["identical"]
    settings = {(c["sensor"], c["observed"], c["noise"]) for c in summary["cells"]}
    assert settings == {("camera", 10, 0.02), ("camera", 40, 0.02)}
    for cell in summary["cells"]:
        assert cell["n"] == 4 and cell["recovery"] is not None and cell["rmse"] > 0
        assert cell["mean_visible"] <= cell["observed"]
    report = (run / "report.md").read_text()
    assert "## Sensing sweep" not in report and "# Sensing sweep" in report
    assert "camera 10/0.02" in report and (run / "plots" / "sweep_beyond_edge.png").stat().st_size
    before = (run / "sweep.json").read_text()
    again = subprocess.run([executable("tissue-report"), str(run)], capture_output=True,
                           text=True, timeout=300, env=env)  # the sweep's report again
    assert again.returncode == 0 and "sensing sweep" in again.stdout, again.stderr
    assert (run / "sweep.json").read_text() == before
