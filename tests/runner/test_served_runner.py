"""``tissue-runner --serve`` (tissue_runner.cli) against real nodes: several runs in one
process, each answered with its exit status, a bad one answered without ending the others."""
from __future__ import annotations

import pytest

import os
import subprocess
from pathlib import Path

import yaml

from conftest import executable

from tissue_record.metrics import load_metrics
from tissue_runner.serve_protocol import parse_reply, reply_line


pytestmark = pytest.mark.graph
"""Starts node processes or studies: the graph tier (tests/conftest.py)."""


def _params_file(folder: Path, **runner: object) -> Path:
    folder.mkdir(parents=True)
    path = folder / "params.yaml"
    settings = {"episodes": 2, "steps": 1, "seed": 2, "first_episode": 0, "progress": False,
                "output": str(folder), **runner}
    path.write_text(yaml.safe_dump({"tissue_runner": {"ros__parameters": settings}}))
    return path


def test_reply_lines_round_trip():
    assert parse_reply(reply_line(130)) == 130
    assert parse_reply("[INFO] exit 0") is None and parse_reply("exit soon") is None


def test_one_served_runner_runs_each_params_file_it_is_given(start_node, tmp_path: Path):
    start_node("tissue-sim", "--ros-args", "-p", "seed:=2")
    start_node("tissue-estimator", "--ros-args", "-p", "method:=naive")
    start_node("tissue-planner")
    log = open(tmp_path / "runner.log", "wb")
    runner = subprocess.Popen([executable("tissue-runner"), "--serve"], stdin=subprocess.PIPE,
                              stdout=subprocess.PIPE, stderr=log, start_new_session=True,
                              env=dict(os.environ))
    assert runner.stdin is not None and runner.stdout is not None
    try:
        requests = [_params_file(tmp_path / "a"), _params_file(tmp_path / "bad", steps=0),
                    _params_file(tmp_path / "b", steps=2)]
        codes = []
        for path in requests:
            runner.stdin.write(f"{path}\n".encode())
            runner.stdin.flush()
            codes.append(parse_reply(runner.stdout.readline().decode()))
        runner.stdin.close()  # end of input: the runner ends
        assert runner.wait(timeout=30) == 0
    finally:
        if runner.poll() is None:
            runner.kill()
        log.close()
    text = (tmp_path / "runner.log").read_text()
    assert codes == [0, 1, 0], text
    assert "cannot start: need steps >= 1" in text
    for folder, steps in (("a", 1), ("b", 2)):
        info, records = load_metrics(tmp_path / folder / "metrics.json")
        assert info.steps == steps and [r.index for r in records] == [0, 1]
        assert all(r.failed is None and len(r.exposures) == steps + 1 for r in records)
        assert (tmp_path / folder / "bag" / "metadata.yaml").exists()
    # The second run found the graph already discovered by the process's one DDS participant.
    b, _ = load_metrics(tmp_path / "b" / "metrics.json")
    assert b.extra["startup_s"]["node"] < 0.5
