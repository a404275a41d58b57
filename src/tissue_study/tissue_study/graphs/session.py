"""Several runs through one kept-alive simulator, estimator and planner: a *session*.

A graph's start-up (four Python processes, DDS discovery, the warm-up) costs seconds, as much
as 200 episodes. The study's conditions of one scenario differ only in values the running
nodes take at run time: the estimator's ``method``, ``fuse_pulls`` and ``robust``, the planner's
``num_candidates`` and ``objective``, and the simulator's sensor faults, ``pulls_per_episode`` and
``next_episode``. So the experiment starts those three nodes once per scenario and worker, and
a runner node per condition. Each runner node sets its condition's values
(``node_parameters``), rewinds the simulator to the first episode (``first_episode``) and runs
its warm-up, so a condition runs exactly the seeded episodes, with exactly the estimator and
planner settings, of a graph of its own (tested: same exposures). A condition whose other
parameters differ (``session_key``) gets a new session.

The runner is kept too: one ``tissue-runner --serve`` process (``runner_cli``) runs the
session's conditions one after another, each with a fresh runner node, so the interpreter, the
imports and the DDS participant's discovery are paid once per session, not per condition (each
new node's endpoints are still matched anew: usually 0.1-0.2 s). A runner that fails or dies is
replaced for the next condition.
"""
from __future__ import annotations

import dataclasses
import queue
import subprocess
import threading
from pathlib import Path
from typing import Any

import yaml

from tissue_contract.runtime.lifetime import INTERRUPTED, launched_environment
from tissue_estimator.fusion import DEFAULT_FUSE_PULLS
from tissue_estimator.registry import DEFAULT_ROBUST
from tissue_record.bag.reindex import recover_bag
from tissue_record.layout import BAG_FOLDER, PARAMS_FILE
from tissue_record.params_file import (ESTIMATOR_NODE, PLANNER_NODE, RUNNER_NODE, SIM_NODE, Params,
                                       node_params, node_value, write_params)
from tissue_runner.config import format_node_parameter
from tissue_runner.serve_protocol import parse_reply
from tissue_sim.faults import NO_FAULTS

from ..configure import consistent
from ..outside_nodes import NODE_PARAMETER, OutsideNodeError, describe, outside_command
from ..study import DEFAULT_OBJECTIVE
from .processes import node_command, served_runner_command, stop_process, stop_processes


NODE_RUNTIME_DEFAULTS: dict[str, dict[str, Any]] = {
    ESTIMATOR_NODE: {"method": None, "fuse_pulls": DEFAULT_FUSE_PULLS, "robust": DEFAULT_ROBUST},
    PLANNER_NODE: {"num_candidates": None, "objective": DEFAULT_OBJECTIVE, "num_samples": None,
                   "top_k": None},
    SIM_NODE: dataclasses.asdict(NO_FAULTS),  # the faults, none by default
}
"""Node -> the parameters a running node takes -> its default where a condition's params do
not set it (None: ``params.condition_params`` always sets it)."""
SIM_RUNTIME = ("pulls_per_episode", "next_episode", "frames_per_step")
"""The simulator's run-time parameters; every runner sets them itself."""
SERVED = ("sim", "estimator", "planner")
"""The roles a session keeps running."""


def session_key(params: Params, commands: dict[str, str] | None = None) -> str:
    """What must be equal for two conditions to share a session: every node's parameters but
    the run-time ones (and the runner's, which is started per condition), and the outside
    nodes' ``commands`` (role -> command) that play some of them."""
    fixed = consistent(params, Path("."))  # the runner's shared values into the others' blocks
    fixed.pop(RUNNER_NODE, None)
    for node, names in {**NODE_RUNTIME_DEFAULTS,
                        SIM_NODE: {**NODE_RUNTIME_DEFAULTS[SIM_NODE], **dict.fromkeys(SIM_RUNTIME)}}.items():
        block = node_params(fixed, node)
        for name in names:
            block.pop(name, None)
    return yaml.safe_dump(fixed, sort_keys=True) + repr(sorted((commands or {}).items()))


def runner_settings(params: Params) -> list[str]:
    """The runner's ``node_parameters``: every run-time value of the condition, defaults
    included, so nothing a previous condition set carries over; none for a node the runner
    does not ask (an outside node's role: ``outside.outside_params``)."""
    entries = []
    run = node_params(params, RUNNER_NODE)
    asked = {ESTIMATOR_NODE: run.get(NODE_PARAMETER["estimator"]) != "",
             PLANNER_NODE: run.get(NODE_PARAMETER["planner"]) != "", SIM_NODE: True}
    for node, names in NODE_RUNTIME_DEFAULTS.items():
        if not asked[node]:
            continue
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
    run = node_params(merged, RUNNER_NODE)
    run["node_parameters"] = runner_settings(merged)
    run["first_episode"] = int(node_value(merged, SIM_NODE, "first_episode", 0))
    return merged


class Session:
    """A simulator, an estimator and a planner, started once, serving one runner at a time."""

    def __init__(self, params: Params, folder: Path, env: dict[str, str] | None = None,
                 commands: dict[str, str] | None = None) -> None:
        """Start the three nodes with ``params`` (their blocks; the params file and the nodes'
        logs go to ``folder``); ``commands``: role -> an outside node's command that plays it
        instead of the built-in node (``outside_nodes``; OutsideNodeError if it does not start)."""
        self.commands = dict(commands or {})
        self.key = session_key(params, self.commands)
        self.folder = folder
        self.failure: str | None = None
        """Why the last run failed, where the session knows (a node that died)."""
        folder.mkdir(parents=True, exist_ok=True)
        self._env = launched_environment(env)
        params_file = folder / PARAMS_FILE
        write_params(consistent(params, folder), params_file)
        self._runner: subprocess.Popen | None = None
        self._replies: queue.Queue[int | None] = queue.Queue()
        self._procs: dict[str, subprocess.Popen] = {}
        self._logs = []
        try:
            for role in SERVED:
                log = open(folder / f"{role}.log", "ab")
                self._logs.append(log)
                outside = self.commands.get(role)
                command = (node_command(role, params_file) if outside is None
                           else outside_command(outside))
                try:
                    self._procs[role] = subprocess.Popen(
                        command, stdout=log, stderr=subprocess.STDOUT, start_new_session=True,
                        env=self._env)
                except OSError as err:
                    if outside is None:
                        raise
                    raise OutsideNodeError(f"{describe(role, outside)} did not start: "
                                           f"{type(err).__name__}: {err}") from None
        except BaseException:
            self.close()
            raise

    def serves(self, params: Params, commands: dict[str, str] | None = None) -> bool:
        """Whether a condition with ``params`` (and outside ``commands``) can run here (and
        every node is still up)."""
        return session_key(params, commands) == self.key and all(
            proc.poll() is None for proc in self._procs.values())

    def run(self, params: Params, output: Path, runner_output: int | None = None,
            stop: threading.Event | None = None) -> int:
        """Run one condition to completion on the session's runner; returns its exit code (130
        if ``stop`` was set; a runner that died: its exit status). Its bag, metrics.json and
        params.yaml go to ``output``; the runner's log to ``runner_output`` (a file descriptor,
        taken when the session's runner starts; default this process's stderr)."""
        output = Path(output)
        output.mkdir(parents=True, exist_ok=True)
        params_file = output / PARAMS_FILE
        write_params(session_params(params, output), params_file)
        runner = self._serving_runner(runner_output)
        code = None
        self.failure = None
        try:
            assert runner.stdin is not None
            runner.stdin.write(f"{params_file.resolve()}\n".encode())
            runner.stdin.flush()
            code = self._reply(stop)
        except OSError:  # the runner is gone: its exit status below
            pass
        if code is None:  # it exited without answering
            runner.wait()
            code = runner.returncode or 1
        elif code == INTERRUPTED:  # stopped in mid-run: interrupt it
            stop_process(runner)
        if code != 0:  # killed, interrupted or failed: the next condition gets a fresh runner
            self._stop_runner()
        recover_bag(output / BAG_FOLDER)
        return code

    def _serving_runner(self, runner_output: int | None) -> subprocess.Popen:
        if self._runner is not None and self._runner.poll() is None:
            return self._runner
        runner = subprocess.Popen(served_runner_command(), start_new_session=True, env=self._env,
                                  stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                  stderr=runner_output)
        replies: queue.Queue[int | None] = queue.Queue()

        def read_replies() -> None:
            assert runner.stdout is not None
            for line in runner.stdout:
                code = parse_reply(line.decode(errors="replace"))
                if code is not None:
                    replies.put(code)
            replies.put(None)  # end of output: the runner exited

        threading.Thread(target=read_replies, daemon=True).start()
        self._runner, self._replies = runner, replies
        return runner

    def _reply(self, stop: threading.Event | None) -> int | None:
        """The runner's answer to the current run; 130 as soon as ``stop`` is set; 1 as soon as
        a node of the session exits (``failure`` says which); None if the runner exited
        without answering."""
        while True:
            if stop is not None and stop.is_set():
                return INTERRUPTED
            died = self._died()
            if died is not None:
                self.failure = died
                return 1
            try:
                return self._replies.get(timeout=0.5)
            except queue.Empty:
                continue

    def _died(self) -> str | None:
        """A line on the first of the session's nodes that has exited, None while all run."""
        for role, proc in self._procs.items():
            if proc.poll() is not None:
                outside = self.commands.get(role)
                who = describe(role, outside) if outside else f"the {role} node"
                return (f"{who} exited with status {proc.returncode} "
                        f"(its log: {self.folder / f'{role}.log'})")
        return None

    def _stop_runner(self) -> None:
        """End the runner between runs: at the end of its input, or by signal if it lingers."""
        runner, self._runner = self._runner, None
        if runner is None:
            return
        if runner.stdin is not None:
            try:
                runner.stdin.close()  # an idle runner ends at the end of its input
            except OSError:
                pass
        try:
            runner.wait(timeout=2.0)
        except subprocess.TimeoutExpired:
            stop_process(runner)

    def close(self) -> None:
        """Stop the runner, then the three nodes (SIGINT, then SIGKILL after 10 s)."""
        self._stop_runner()
        stop_processes(list(self._procs.values()))
        self._procs.clear()
        for log in self._logs:
            log.close()
        self._logs.clear()
