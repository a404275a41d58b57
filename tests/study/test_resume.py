"""``tissue-experiment --resume``: a study stopped by Ctrl-C, by SIGKILL of tissue-experiment or by
a full file system continues where it stopped and gives the summary an uninterrupted study gives
(timing aside); a failed write is one line naming the path, exit 1 and the command to resume."""
from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import time
from pathlib import Path

import pytest

from conftest import executable

from tissue_contract.runtime.lifetime import wait_for_orphans
from tissue_record.layout import RESUMED_KEY, SETTINGS_KEY
from tissue_study.record import why_not_done
from tissue_study.report.leaderboard import untimed


pytestmark = pytest.mark.graph
"""Starts node processes or studies: the graph tier (tests/conftest.py)."""


STUDY = ["--quick", "--scenarios", "paper", "--jobs", "1",
         "--conditions", "oracle_2step", "oracle_1step", "naive_2step"]
FIRST = "paper/oracle_2step"  # the first graph run of the plan
EPISODES = 10
TIMING = {"started", "total_elapsed_s", "elapsed_s", "jobs"}
"""Settings from the clock, and the workers (a resumed study may take other --jobs)."""


def _experiment(*args: str, **kwargs) -> subprocess.Popen:
    return subprocess.Popen([executable("tissue-experiment"), *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True, **kwargs)


def _finish(proc: subprocess.Popen, timeout: float = 240) -> tuple[int, str]:
    out, err = proc.communicate(timeout=timeout)
    return proc.returncode, out + err


def _outcome(run: Path) -> dict:
    """summary.json less its timing: the folder's name, the clock, receive times, workers."""
    summary = json.loads((run / "summary.json").read_text())
    settings = {k: v for k, v in summary["settings"].items() if k not in TIMING}
    return {**untimed(summary), "settings": settings}


@pytest.fixture(scope="module")
def whole_run(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("whole")
    code, output = _finish(_experiment(*STUDY, "--root", str(root), "--run", "whole"))
    assert code == 0, output[-3000:]
    return root / "whole"


@pytest.fixture(scope="module")
def uninterrupted(whole_run) -> dict:
    return _outcome(whole_run)


def _wait_until_first_run_is_done(run: Path, proc: subprocess.Popen) -> None:
    deadline = time.monotonic() + 120
    while why_not_done(run / FIRST, EPISODES, with_bag=False) is not None:
        assert proc.poll() is None, _finish(proc)[1][-3000:]
        assert time.monotonic() < deadline, "the first run did not finish in 120 s"
        time.sleep(0.2)


def _resume(run: Path) -> dict:
    code, output = _finish(_experiment("--resume", str(run), "--jobs", "2"))
    assert code == 0, output[-3000:]
    record = json.loads((run / "experiment.json").read_text())
    assert record[RESUMED_KEY][-1]["jobs"] == 2 and "stopped_by" not in record
    assert set(record["exit_codes"].values()) == {0}
    return _outcome(run)


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGKILL], ids=["sigint", "sigkill"])
def test_a_stopped_study_resumed_equals_an_uninterrupted_one(tmp_path, uninterrupted, sig):
    run = tmp_path / "run"
    proc = _experiment(*STUDY, "--root", str(tmp_path), "--run", "run")
    _wait_until_first_run_is_done(run, proc)
    os.kill(proc.pid, sig)
    code, output = _finish(proc, timeout=60)
    if sig == signal.SIGINT:
        assert code == 130 and f"tissue-experiment --resume {run}" in output, output[-2000:]
    else:
        assert code == -signal.SIGKILL
        left = wait_for_orphans(proc.pid, timeout=30)  # its nodes end with it (none serve on)
        assert not left, [Path(f"/proc/{pid}/status").read_text().splitlines()[:3] +
                          [Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()]
                          for pid in left]
    assert why_not_done(run / FIRST, EPISODES, with_bag=True) is None  # kept, and its bag reads back
    assert not (run / "summary.json").exists()
    assert _resume(run) == uninterrupted
    record = json.loads((run / "experiment.json").read_text())
    assert FIRST not in record[RESUMED_KEY][0]["runs"]  # what was done was not run again


def test_a_run_stopped_after_its_last_episode_counts_as_done(tmp_path, whole_run, uninterrupted):
    """Ctrl-C after a condition's runner wrote its last episode and closed its bag, before it
    answered: the record says 130, the folder says done. The resumed study runs nothing again
    and takes the run's own status, so it ends with status 0 and the uninterrupted summary."""
    run = tmp_path / "run"
    shutil.copytree(whole_run, run)
    record = json.loads((run / "experiment.json").read_text())
    record["exit_codes"]["paper/naive_2step"] = 130
    (run / "experiment.json").write_text(json.dumps(record))
    (run / "summary.json").unlink()
    assert _resume(run) == uninterrupted
    assert json.loads((run / "experiment.json").read_text())[RESUMED_KEY][-1]["runs"] == []


def test_resume_refuses_settings_and_folders_it_cannot_continue(tmp_path):
    code, output = _finish(_experiment("--resume", str(tmp_path), "--episodes", "3"))
    assert code == 2 and "drop ['--episodes']" in output
    code, output = _finish(_experiment("--resume", str(tmp_path)))
    assert code == 2 and "no experiment.json" in output
    (tmp_path / "experiment.json").write_text(json.dumps({"seed": 0}))
    code, output = _finish(_experiment("--resume", str(tmp_path)))
    assert code == 2 and "records no settings" in output
    record = {SETTINGS_KEY: {"episodes": 2}}
    (tmp_path / "experiment.json").write_text(json.dumps(record))
    code, output = _finish(_experiment("--resume", str(tmp_path)))
    assert code == 2 and "unreadable settings" in output


@pytest.fixture
def small_file_system(tmp_path):
    """A 400 kB tmpfs (the study needs about 1 MB), grown to 64 MB by the returned callable."""
    mount = tmp_path / "small"
    mount.mkdir()
    if shutil.which("mount") is None or subprocess.run(
            ["mount", "-t", "tmpfs", "-o", "size=400k", "tmpfs", str(mount)],
            capture_output=True).returncode != 0:
        pytest.skip("cannot mount a tmpfs here (needs root)")

    def grow() -> None:
        subprocess.run(["mount", "-o", "remount,size=64m", str(mount)], check=True)

    try:
        yield mount, grow
    finally:
        subprocess.run(["umount", "-l", str(mount)], check=False)


def test_a_full_file_system_stops_the_study_with_one_line_and_it_resumes(small_file_system,
                                                                         uninterrupted):
    mount, grow = small_file_system
    run = mount / "run"
    code, output = _finish(_experiment(*STUDY, "--root", str(mount), "--run", "run"))
    assert code == 1, output[-3000:]
    errors = [line for line in output.splitlines() if line.startswith("tissue-experiment: ")]
    assert len(errors) == 1 and "No space left on device" in errors[0] and str(run) in errors[0], \
        output[-3000:]
    assert f"continue with: tissue-experiment --resume {run}" in output
    assert "Traceback" not in output
    record = json.loads((run / "experiment.json").read_text())  # kept and readable
    for key, code in record["exit_codes"].items():  # what finished is complete
        if code == 0 and key != "paper/oracle_1step":
            assert why_not_done(run / key, EPISODES, with_bag=True) is None, key
    grow()
    assert _resume(run) == uninterrupted
