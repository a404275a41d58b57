"""Several runs through one kept-alive simulator, estimator and planner: a *session*.

A graph's start-up (four Python processes, DDS discovery, the warm-up) costs seconds, as much
as 200 episodes. The study's conditions of one scenario differ only in values the running
nodes take at run time: the estimator's ``method``, ``fuse_pulls`` and ``robust``, the planner's
``num_candidates`` and ``objective``, and the simulator's ``pulls_per_episode`` and
``next_episode``. So the experiment starts those three nodes once per scenario and worker and
runs one runner process per condition. Each runner sets its condition's values
(``node_parameters``), rewinds the simulator to the first episode (``first_episode``) and runs
its warm-up, so a condition runs exactly the seeded episodes, with exactly the estimator and
planner settings, of a graph of its own (tested: same exposures). A condition whose other
parameters differ (``session_key``) gets a new session.
"""
from __future__ import annotations

import os
import subprocess
import threading
from pathlib import Path
from typing import Any

import yaml

from tissue_estimator.estimators import DEFAULT_ROBUST
from tissue_estimator.fusion import DEFAULT_FUSE_PULLS

from .graph import node_command, recover_bag, stop_process, stop_processes, wait_for_exit
from .params import (ESTIMATOR, PARAMS_FILE, PLANNER, RUNNER, SIM, Params, consistent,
                     format_node_parameter, node_params, node_value, write_params)
from .study import DEFAULT_OBJECTIVE

RUNTIME_PARAMETERS: dict[str, dict[str, Any]] = {
    ESTIMATOR: {"method": None, "fuse_pulls": DEFAULT_FUSE_PULLS, "robust": DEFAULT_ROBUST},
    PLANNER: {"num_candidates": None, "objective": DEFAULT_OBJECTIVE},
}
"""Node -> the parameters a running node takes -> its default where a condition's params do
not set it (None: ``params.condition_params`` always sets it)."""
SIM_RUNTIME = ("pulls_per_episode", "next_episode")
"""The simulator's run-time parameters; every runner sets them itself."""
SERVED = ("sim", "estimator", "planner")
"""The roles a session keeps running."""


def session_key(params: Params) -> str:
    """What must be equal for two conditions to share a session: every node's parameters but
    the run-time ones (and the runner's, which is started per condition)."""
    fixed = consistent(params, Path("."))  # the runner's shared values into the others' blocks
    fixed.pop(RUNNER, None)
    for node, names in {**RUNTIME_PARAMETERS, SIM: dict.fromkeys(SIM_RUNTIME)}.items():
        block = node_params(fixed, node)
        for name in names:
            block.pop(name, None)
    return yaml.safe_dump(fixed, sort_keys=True)


def runner_settings(params: Params) -> list[str]:
    """The runner's ``node_parameters``: every run-time value of the condition, defaults
    included, so nothing a previous condition set carries over."""
    entries = []
    for node, names in RUNTIME_PARAMETERS.items():
        for name, default in names.items():
            value = node_value(params, node, name, default)
            if value is None:
                raise ValueError(f"the condition's params do not set {node}'s {name}")
            entries.append(format_node_parameter(node, name, value))
    return entries


def session_params(params: Params, output: Path) -> Params:
    """The params file of one condition run in a session (written to its folder): the
    condition's merged params, with the runner told what to set and where to start."""
    merged = consistent(params, output)
    run = node_params(merged, RUNNER)
    run["node_parameters"] = runner_settings(merged)
    run["first_episode"] = int(node_value(merged, SIM, "first_episode", 0))
    return merged


class Session:
    """A simulator, an estimator and a planner, started once, serving one runner at a time."""

    def __init__(self, params: Params, folder: Path, env: dict[str, str] | None = None) -> None:
        """Start the three nodes with ``params`` (their blocks; the params file and the nodes'
        logs go to ``folder``)."""
        self.key = session_key(params)
        folder.mkdir(parents=True, exist_ok=True)
        self._env = {**os.environ, **(env or {})}
        params_file = folder / PARAMS_FILE
        write_params(consistent(params, folder), params_file)
        self._procs: dict[str, subprocess.Popen] = {}
        self._logs = []
        try:
            for role in SERVED:
                log = open(folder / f"{role}.log", "ab")
                self._logs.append(log)
                self._procs[role] = subprocess.Popen(
                    node_command(role, params_file), stdout=log, stderr=subprocess.STDOUT,
                    start_new_session=True, env=self._env)
        except BaseException:
            self.close()
            raise

    def serves(self, params: Params) -> bool:
        """Whether a condition with ``params`` can run here (and every node is still up)."""
        return session_key(params) == self.key and all(
            proc.poll() is None for proc in self._procs.values())

    def run(self, params: Params, output: Path, runner_output: int | None = None,
            stop: threading.Event | None = None) -> int:
        """Run one condition's runner to completion; returns its exit code (130 if ``stop``
        was set). Its bag, metrics.json and params.yaml go to ``output``."""
        output = Path(output)
        output.mkdir(parents=True, exist_ok=True)
        params_file = output / PARAMS_FILE
        write_params(session_params(params, output), params_file)
        runner = subprocess.Popen(node_command("runner", params_file), start_new_session=True,
                                  env=self._env, stdout=runner_output, stderr=runner_output)
        try:
            return wait_for_exit([runner], stop)
        finally:
            stop_process(runner)
            recover_bag(output / "bag")

    def close(self) -> None:
        """Stop the three nodes (SIGINT, then SIGKILL after 10 s)."""
        stop_processes(list(self._procs.values()))
        self._procs.clear()
        for log in self._logs:
            log.close()
        self._logs.clear()
