"""Node processes: the command line of each node of the graph, the log pump that prefixes
their output, and stopping them (SIGINT to the process group, then SIGKILL). Used by
``graph`` (one graph), ``session`` (kept nodes) and ``netns`` (two hosts)."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

from tissue_contract.runtime.lifetime import INTERRUPTED
from tissue_runner.serve_protocol import SERVE_FLAG


EXECUTABLES = {"sim": "tissue-sim", "estimator": "tissue-estimator", "planner": "tissue-planner",
               "runner": "tissue-runner"}
"""Role -> console entry point; the roles are params.NODE_NAMES'."""


def _executable(name: str) -> str:
    beside = Path(sys.executable).parent / name
    return str(beside) if beside.exists() else name


def node_command(role: str, params_file: Path, namespace: str | None = None) -> list[str]:
    """The command line of one node of the graph: its params file and, optionally, the
    namespace every one of its relative names moves into."""
    cmd = [_executable(EXECUTABLES[role]), "--ros-args", "--params-file", str(params_file)]
    return cmd + (["-r", f"__ns:={namespace}"] if namespace else [])


def served_runner_command() -> list[str]:
    """The command line of a runner serving a session's runs (``runner_cli``)."""
    return [_executable(EXECUTABLES["runner"]), SERVE_FLAG]


def pump_output(stream, prefix: str) -> None:
    for line in iter(stream.readline, b""):
        sys.stdout.write(f"[{prefix}] {line.decode(errors='replace')}")
        sys.stdout.flush()


def wait_for_exit(watched: list[subprocess.Popen], stop: threading.Event | None = None) -> int:
    """Wait until one of ``watched`` exits and return its exit code; 130 as soon as ``stop``
    is set (the processes are left running: the caller stops them)."""
    while all(proc.poll() is None for proc in watched):
        if stop is not None and stop.is_set():
            return INTERRUPTED
        try:
            watched[0].wait(timeout=0.5)
        except subprocess.TimeoutExpired:
            pass
    return next(proc.returncode for proc in watched if proc.returncode is not None)


def stop_processes(running: list[subprocess.Popen], timeout: float = 10.0) -> None:
    """SIGINT to every process at once, then SIGKILL to those still up after ``timeout``."""
    for proc in running:
        if proc.poll() is None:
            try:
                os.killpg(proc.pid, signal.SIGINT)
            except ProcessLookupError:
                pass
    deadline = time.monotonic() + timeout
    for proc in running:
        try:
            proc.wait(timeout=max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            try:
                os.killpg(proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            proc.wait()


def stop_process(proc: subprocess.Popen | None, timeout: float = 10.0) -> None:
    if proc is None or proc.poll() is not None:
        return
    try:
        os.killpg(proc.pid, signal.SIGINT)
        proc.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    except ProcessLookupError:
        pass


def interrupt_on_signal(*_: object) -> None:
    # SIGTERM takes the same path as Ctrl-C: every child is stopped, the runner first.
    raise KeyboardInterrupt
