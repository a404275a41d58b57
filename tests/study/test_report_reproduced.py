"""The report reproduces itself: the same summary every time, from two processes as from one,
from folders read in the background, the golden outputs, the run's own grasp tolerance, and the
kernels the study computed with (the synthetic run of test_report)."""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from fixtures import make_report_golden

from test_report import reported_synthetic_run, write_synthetic_condition

from tissue_record import layout, params_file
from tissue_study import configure, report


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> dict:
    return reported_synthetic_run(tmp_path_factory.mktemp("run"))


def test_summary_is_deterministic(run: dict):
    built = json.loads((run["dir"] / "summary.json").read_text())
    built.pop("paper_inconsistencies")
    for s in built["scenarios"].values():
        s.pop("plots")
    assert json.loads(json.dumps(report.to_dict(report.summarise_run(run["dir"])))) == built


def _outputs(run_dir: Path) -> dict[Path, bytes]:
    """summary.json, report.md and the plots' bytes of a built report."""
    return {p.relative_to(run_dir): p.read_bytes() for p in
            [run_dir / "summary.json", run_dir / "report.md",
             *sorted((run_dir / "plots").glob("*.png"))]}


def _copy(run: dict, run_dir: Path) -> Path:
    """The run's folders without the report, in a folder named like every copy (the name is
    in report.md)."""
    shutil.copytree(run["dir"], run_dir, ignore=shutil.ignore_patterns(
        "summary.json", "report.md", "plots"))
    return run_dir


@pytest.fixture(scope="module")
def one_worker(run: dict, tmp_path_factory: pytest.TempPathFactory) -> dict[Path, bytes]:
    """The report of the synthetic run read and drawn by one process, every folder read by it."""
    run_dir = _copy(run, tmp_path_factory.mktemp("one_worker") / "run")
    report.build_report(run_dir, workers=1)
    return _outputs(run_dir)


def test_two_processes_give_the_report_of_one(run: dict, one_worker: dict, tmp_path: Path,
                                              monkeypatch: pytest.MonkeyPatch):
    """The report reads the bags and draws each scenario's plots in parallel where the machine
    has a core to spare: summary.json, report.md and the plots' bytes are the same."""
    from tissue_study.report import load
    monkeypatch.setattr(load, "load_workers", lambda: 2)
    monkeypatch.setattr(report, "load_workers", lambda: 2)
    run_dir = _copy(run, tmp_path / "run")
    report.build_report(run_dir)
    assert len(one_worker) > 2 and _outputs(run_dir) == one_worker


def test_folders_read_in_the_background_give_the_same_report(run: dict, one_worker: dict,
                                                             tmp_path: Path):
    """The experiment's BackgroundLoader reads some folders during the study, handed to it by
    a worker thread that ends before the report; the report made with them (the rest read as
    usual) has the same bytes as one that reads every folder."""
    import threading
    import time

    from tissue_study.report.load import BackgroundLoader

    def hand_over(loader: BackgroundLoader, chosen: list[Path]) -> None:
        for folder in chosen:
            loader.submit(folder)
        next(iter(loader._futures.values())).result()  # up and reading before the thread ends

    run_dir = _copy(run, tmp_path / "run")
    loader = BackgroundLoader()
    try:
        folders = sorted(p.parent for p in run_dir.glob("*/*/metrics.json"))
        worker = threading.Thread(target=hand_over, args=(loader, folders[::2]))
        worker.start()
        worker.join()
        time.sleep(0.5)  # a loader bound to the thread's life would be ended by now
        report.build_report(run_dir, workers=1, preloaded=loader)
    finally:
        loader.close()
    assert len(folders) > 2 and _outputs(run_dir) == one_worker


def test_report_reproduces_the_golden_outputs(run: dict, tmp_path: Path):
    """summary.json, report.md and the plots' pixels equal those the report made of the same
    synthetic run before its split into a package (tests/fixtures/report_golden)."""
    run_dir = tmp_path / make_report_golden.RUN_NAME
    shutil.copytree(run["dir"], run_dir, ignore=shutil.ignore_patterns(
        "summary.json", "report.md", "plots"))
    report.build_report(run_dir)
    got = make_report_golden.report_outputs(run_dir)
    for name, text in got.items():
        assert text == (make_report_golden.GOLDEN / name).read_text(), name


def test_pulls_are_judged_with_the_runs_own_grasp_tolerance(run: dict, tmp_path: Path):
    """The tolerance comes from the condition's merged params (params.py), default otherwise."""
    folder = tmp_path / "wide" / "paper" / "learned_1step"
    shutil.copytree(run["dir"] / "paper" / "learned_1step", folder)
    merged = configure.load_params()
    merged[params_file.SIM_NODE]["ros__parameters"]["grasp_tolerance"] = 5.0  # the off-sheet grasp lands
    params_file.write_params(merged, folder / layout.PARAMS_FILE)
    bag = report.to_dict(report.summarise_run(tmp_path / "wide"))[
        "scenarios"]["paper"]["conditions"]["learned_1step"]["bag"]
    assert bag["grasp_tolerance"] == 5.0 and bag["missed_grasps"] == 0
    default = run["summary"]["scenarios"]["paper"]["conditions"]["learned_1step"]["bag"]
    assert default["grasp_tolerance"] == 0.05 and default["missed_grasps"] == 1


def test_run_settings_say_which_kernels_the_study_computed_with(tmp_path: Path):
    run_dir = tmp_path / "kernels"
    write_synthetic_condition(run_dir / "paper" / "naive_2step", "naive", 2, [0.3, 0.9, 1.0], 0.1, 0)
    pinned = {"pinned": True, "reason": "", "openblas": ["Haswell"], "numpy_disabled": ["X86_V4"]}
    for state, words in ((pinned, "| numerical kernels | pinned (OpenBLAS Haswell; numpy without X86_V4) |"),
                         ({**pinned, "pinned": False, "reason": "TISSUE_NATIVE_KERNELS=1"},
                          "NOT pinned (TISSUE_NATIVE_KERNELS=1; OpenBLAS Haswell): numbers may differ"),
                         ({"pinned": True}, "| numerical kernels | n/a (unreadable record) |")):
        (run_dir / "experiment.json").write_text(json.dumps({"seed": 0, "kernels": state}))
        summary = report.build_report(run_dir, workers=1)
        assert summary.settings.kernels == state
        assert words in (run_dir / "report.md").read_text()
