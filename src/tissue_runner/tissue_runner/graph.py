"""``tissue-graph``: start sim, estimator, planner and runner as separate processes from one
params file, prefix their logs, and stop them all when the runner finishes or on Ctrl-C."""
from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from datetime import datetime
from pathlib import Path
from typing import Any

from tissue_contract.launch import launched_environment
from tissue_estimator.estimators import METHODS
from tissue_model.scenarios import SCENARIOS

from .metrics import BAG_FOLDER
from .params import (DEFAULT_PARAMS, NODE_NAMES, PARAMS_FILE, consistent, load_params,
                     with_overrides, write_params)
from .reindex import METADATA, reindex
from .served import SERVE_FLAG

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


def _pump(stream, prefix: str) -> None:
    for line in iter(stream.readline, b""):
        sys.stdout.write(f"[{prefix}] {line.decode(errors='replace')}")
        sys.stdout.flush()


def run_graph(params: dict[str, Any], output: Path, quiet: bool = False,
              env: dict[str, str] | None = None, runner_output: int | None = None,
              stop: threading.Event | None = None, namespace: str | None = None,
              roles: Sequence[str] = tuple(NODE_NAMES)) -> int:
    """Run one graph to completion; returns the runner's exit code.

    The runner's own output (its progress bar) goes straight to the terminal (or to the file
    descriptor ``runner_output``); the others' lines are prefixed with their role, or dropped
    when ``quiet``. Setting ``stop`` ends the run early (all processes stopped, exit code 130).
    A ``namespace`` (e.g. ``/left_arm``) moves every node's names into it, so several graphs
    share one DDS domain. ``roles`` starts only some of the nodes (the others run elsewhere, e.g.
    on another host); without the runner it serves until stopped or until one of its nodes
    exits, and returns that node's exit code.
    """
    unknown = set(roles) - set(NODE_NAMES)
    if unknown or not roles:
        raise ValueError(f"roles must be some of {list(NODE_NAMES)}, got {list(roles)}")
    output = Path(output)
    output.mkdir(parents=True, exist_ok=True)
    params_file = output / PARAMS_FILE
    write_params(consistent(params, output), params_file)
    procs: dict[str, subprocess.Popen] = {}
    pumps = []
    child_env = launched_environment(env)
    try:
        for role in (role for role in NODE_NAMES if role in roles):
            cmd = node_command(role, params_file, namespace)
            if role == "runner":
                procs[role] = subprocess.Popen(cmd, start_new_session=True, env=child_env,
                                               stdout=runner_output, stderr=runner_output)
                continue
            procs[role] = subprocess.Popen(
                cmd, stdout=subprocess.DEVNULL if quiet else subprocess.PIPE,
                stderr=subprocess.STDOUT, start_new_session=True, env=child_env)
            if not quiet:
                pump = threading.Thread(target=_pump, args=(procs[role].stdout, role), daemon=True)
                pump.start()
                pumps.append(pump)
        return wait_for_exit([procs["runner"]] if "runner" in procs else list(procs.values()),
                             stop)
    except KeyboardInterrupt:
        return 130
    finally:
        # A second Ctrl-C must not cut the clean-up short and leave children running.
        in_main = threading.current_thread() is threading.main_thread()
        signals = (signal.SIGINT, signal.SIGTERM) if in_main else ()
        saved = {sig: signal.signal(sig, signal.SIG_IGN) for sig in signals}
        try:
            # The runner first, so it closes its bag while the others are still up; then the
            # others together (one at a time cost a graph about a second).
            stop_process(procs.get("runner"))
            stop_processes([procs[r] for r in ("planner", "estimator", "sim") if r in procs])
            for pump in pumps:
                pump.join(timeout=2)
            recover_bag(output / BAG_FOLDER)
        finally:
            for sig, handler in saved.items():
                signal.signal(sig, handler)


def wait_for_exit(watched: list[subprocess.Popen], stop: threading.Event | None = None) -> int:
    """Wait until one of ``watched`` exits and return its exit code; 130 as soon as ``stop``
    is set (the processes are left running: the caller stops them)."""
    while all(proc.poll() is None for proc in watched):
        if stop is not None and stop.is_set():
            return 130
        try:
            watched[0].wait(timeout=0.5)
        except subprocess.TimeoutExpired:
            pass
    return next(proc.returncode for proc in watched if proc.returncode is not None)


def recover_bag(bag: Path) -> None:
    """A runner that died without closing its bag (killed, out of memory) left an MCAP file
    without summary or metadata.yaml: rebuild it from its complete records."""
    if not bag.is_dir() or (bag / METADATA).exists() or not any(bag.glob("*.mcap")):
        return
    try:
        result = reindex(bag)
    except (OSError, ValueError) as err:
        print(f"could not reindex {bag}: {err}", file=sys.stderr)
        return
    print(f"runner did not close {bag}; reindexed: {sum(result.counts.values())} messages kept",
          file=sys.stderr)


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


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--params", type=Path, default=DEFAULT_PARAMS,
                        help="params YAML (one block per node)")
    parser.add_argument("--output", type=Path, help="run folder (default bags/graph-<time>)")
    parser.add_argument("--episodes", type=int)
    parser.add_argument("--steps", type=int)
    parser.add_argument("--seed", type=int)
    parser.add_argument("--scenario", choices=list(SCENARIOS))
    parser.add_argument("--method", choices=METHODS, help="estimator: " + " | ".join(METHODS))
    parser.add_argument("--num-candidates", type=int)
    parser.add_argument("--namespace", help="namespace of every node, e.g. /left_arm (default: none)")
    parser.add_argument("--roles", nargs="+", choices=list(NODE_NAMES), default=list(NODE_NAMES),
                        help="start only these nodes, e.g. `--roles sim runner` on the robot's "
                        "host and `--roles estimator planner` on another (default: all four)")
    parser.add_argument("--quiet", action="store_true", help="drop the other nodes' logs")
    args = parser.parse_args(argv)
    try:
        params = load_params(args.params)
    except (OSError, ValueError) as err:
        parser.error(str(err))
    params = with_overrides(params, episodes=args.episodes, steps=args.steps, seed=args.seed,
                            scenario=args.scenario, method=args.method,
                            num_candidates=args.num_candidates)
    output = args.output or Path("bags") / f"graph-{datetime.now():%Y%m%d-%H%M%S}"
    signal.signal(signal.SIGTERM, interrupt_on_signal)
    sys.exit(run_graph(params, output, quiet=args.quiet, namespace=args.namespace,
                       roles=args.roles))


if __name__ == "__main__":
    main()
