"""The workspace builds with colcon (ament_python) and installs every entry point."""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import REPO


pytestmark = pytest.mark.graph
"""Starts node processes or studies: the graph tier (tests/conftest.py)."""


ENTRY_POINTS = {"tissue_contract": [], "tissue_model": [], "tissue_sim": ["tissue-sim"],
                "tissue_estimator": ["tissue-estimator", "tissue-train"],
                "tissue_planner": ["tissue-planner"],
                "tissue_record": [],
                "tissue_runner": ["tissue-runner", "tissue-replay"],
                "tissue_study": ["tissue-graph", "tissue-experiment", "tissue-report"],
                "tissue_foxglove": ["tissue-foxglove"],
                "tissue_gym": ["tissue-gym-planner", "tissue-gym-train"]}


def test_colcon_build_installs_every_package(tmp_path: Path):
    colcon = Path(sys.executable).parent / "colcon"
    if not colcon.exists():
        pytest.fail("colcon is not installed in the venv (requirements.txt pins it)")
    env = {**os.environ, "PATH": f"{Path(sys.executable).parent}:{os.environ['PATH']}"}
    proc = subprocess.run(
        [str(colcon), "build", "--build-base", str(tmp_path / "build"),
         "--install-base", str(tmp_path / "install"), "--event-handlers", "console_direct-"],
        cwd=REPO / "ros_ws", env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    for package, scripts in ENTRY_POINTS.items():
        prefix = tmp_path / "install" / package
        assert (prefix / "share" / package / "package.xml").exists()
        assert (prefix / "share" / "ament_index" / "resource_index" / "packages" / package).exists()
        for script in scripts:
            assert (prefix / "lib" / package / script).exists(), f"{package}: {script} missing"
    assert (tmp_path / "install" / "tissue_sim" / "share" / "tissue_sim" / "config" / "sim.yaml").exists()
    # Subpackages are installed too (the contract's runtime, the report, the bags, the replay),
    # and the study's config.
    for package, sub in (("tissue_contract", "runtime"), ("tissue_study", "report"),
                         ("tissue_study", "graphs"),
                         ("tissue_study", "experiment"), ("tissue_record", "bag"),
                         ("tissue_runner", "replay")):
        assert list((tmp_path / "install" / package).rglob(f"{package}/{sub}/__init__.py")), sub
    assert list((tmp_path / "install" / "tissue_study").rglob("tissue_study/config/graph.yaml"))
    assert list((tmp_path / "install" / "tissue_gym").rglob("tissue_gym/models/sheet_policy.safetensors"))
    shutil.rmtree(tmp_path / "build", ignore_errors=True)
