"""The package layering: the contract imports without rclpy or any other project package, the
estimator and planner never load the simulator, and package imports run downward only
(contract <- model <- sim, planner <- estimator; model <- record <- runner <- study)."""
from __future__ import annotations

import pytest

import ast
import json
import pkgutil
import subprocess
import sys
from pathlib import Path

from conftest import REPO
from fixtures.fresh_interpreter import PACKAGES, loaded_after_importing


ROS_MODULES = ("tissue_contract.runtime.ros_node", "tissue_contract.runtime.discovery")
"""The modules of the contract that import rclpy (the node runner; discovery: the
matched publisher and the graph's roles)."""

ALLOWED = {
    "tissue_contract": set(),
    "tissue_model": {"tissue_contract"},
    "tissue_sim": {"tissue_contract", "tissue_model"},
    "tissue_planner": {"tissue_contract", "tissue_model"},
    "tissue_estimator": {"tissue_contract", "tissue_model", "tissue_planner"},
    # A run's files need no ROS and no method: the contract and the model (the grasp rule).
    "tissue_record": {"tissue_contract", "tissue_model"},
    # The runner node measures and records; only the offline replay runs an estimator.
    "tissue_runner": {"tissue_contract", "tissue_model", "tissue_record", "tissue_estimator"},
    "tissue_study": {"tissue_contract", "tissue_model", "tissue_sim", "tissue_estimator",
                     "tissue_planner", "tissue_record", "tissue_runner"},
    # The Foxglove bridge installs alone next to any graph: the contract, nothing else.
    "tissue_foxglove": {"tissue_contract"},
    # The Gymnasium environments sit on the graph's modules; the study does not import them.
    "tissue_gym": {"tissue_contract", "tissue_model", "tissue_sim", "tissue_estimator",
                   "tissue_planner"},
}
"""The project packages each package may import (tissue_estimator's rollouts use the planner)."""


def _modules(package: str) -> list[str]:
    root = REPO / "src" / package / package
    names = [package]
    for info in pkgutil.walk_packages([str(root)], prefix=package + "."):
        if not info.name.endswith("__main__"):
            names.append(info.name)
    return sorted(names)


@pytest.mark.graph
def test_the_contract_imports_without_rclpy_or_other_project_packages():
    modules = [m for m in _modules("tissue_contract") if m not in ROS_MODULES]
    assert {"tissue_contract.codecs", "tissue_contract.qos", "tissue_contract.grid",
            "tissue_contract.topics", "tissue_contract.target",
            "tissue_contract.runtime.throttle"} <= set(modules)
    loaded = loaded_after_importing(modules)
    assert not [m for m in loaded if m == "rclpy" or m.startswith("rclpy.")]
    assert not [m for m in loaded if m.startswith("tissue_") and m.split(".")[0] != "tissue_contract"]
    assert set(modules) <= set(loaded)


@pytest.mark.graph
def test_the_estimator_and_planner_never_load_the_simulator():
    modules = _modules("tissue_estimator") + _modules("tissue_planner")
    assert "tissue_estimator.estimator_node" in modules and "tissue_planner.planner_node" in modules
    loaded = loaded_after_importing(modules)
    assert set(modules) <= set(loaded)
    assert [m for m in loaded if m.split(".")[0] == "tissue_sim"] == []


def _project_imports(path: Path) -> set[str]:
    """The project packages a module imports by absolute name."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and not node.level and node.module:
            out.add(node.module.split(".")[0])
        elif isinstance(node, ast.Import):
            out |= {a.name.split(".")[0] for a in node.names}
    return {name for name in out if name in PACKAGES}


def _sim_modules(path: Path) -> set[str]:
    return {node.module for node in ast.walk(ast.parse(path.read_text()))
            if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("tissue_sim")}


def test_package_imports_run_downward():
    for package in PACKAGES:
        for path in (REPO / "src" / package / package).rglob("*.py"):
            wrong = _project_imports(path) - ALLOWED[package] - {package}
            assert not wrong, f"{path.relative_to(REPO)} imports {sorted(wrong)}"
    # Only the in-process loop runs the simulator inside the study (the graph starts it as a
    # process; a session reads only its faults' names and defaults); only the offline replay runs an
    # estimator inside the runner.
    study = REPO / "src" / "tissue_study" / "tissue_study"
    users = {str(p.relative_to(study)): _sim_modules(p) for p in study.rglob("*.py")
             if "tissue_sim" in _project_imports(p)}
    assert users.pop("graphs/session.py") == {"tissue_sim.faults"}
    assert list(users) == ["graphs/inprocess.py"]
    runner = REPO / "src" / "tissue_runner" / "tissue_runner"
    users = sorted(str(p.relative_to(runner)) for p in runner.rglob("*.py")
                   if "tissue_estimator" in _project_imports(p))
    assert users == ["replay/cli.py", "replay/offline.py"]


@pytest.mark.graph
def test_the_runner_command_loads_no_study_method_or_simulator():
    # tissue-runner's module in a fresh interpreter: the node, its recording and the contract.
    code = ("import json, sys, tissue_runner.cli; print(json.dumps(sorted({m.split('.')[0] "
            "for m in sys.modules})))")
    loaded = set(json.loads(subprocess.run([sys.executable, "-c", code], capture_output=True,
                                           text=True, check=True, cwd=REPO).stdout))
    assert "tissue_record" in loaded and "rclpy" in loaded
    assert not loaded & {"tissue_study", "tissue_estimator", "tissue_planner", "tissue_sim",
                         "torch", "scipy"}


def test_qos_profiles_are_built_on_first_use_and_shared():
    from rclpy.qos import DurabilityPolicy, ReliabilityPolicy, qos_profile_sensor_data

    from tissue_contract import qos

    assert qos.reliable() is qos.reliable()
    assert (qos.reliable().depth, qos.reliable().reliability, qos.reliable().durability) == (
        100, ReliabilityPolicy.RELIABLE, DurabilityPolicy.VOLATILE)
    assert (qos.latched().depth, qos.latched().reliability, qos.latched().durability) == (
        1, ReliabilityPolicy.RELIABLE, DurabilityPolicy.TRANSIENT_LOCAL)
    assert qos.sensor_data() is qos_profile_sensor_data
