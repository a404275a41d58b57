"""``tissue-graph``: start sim, estimator, planner and runner as separate processes from one
params file, prefix their logs, and stop them all when the runner finishes or on Ctrl-C."""
from __future__ import annotations

import argparse
import signal
import subprocess
import sys
import threading
from collections.abc import Sequence
from datetime import datetime
from pathlib import Path
from typing import Any

from tissue_contract.runtime.lifetime import INTERRUPTED, launched_environment
from tissue_estimator.registry import METHODS
from tissue_model.scenarios import SCENARIOS
from tissue_record.bag.reindex import recover_bag
from tissue_record.layout import BAG_FOLDER, METRICS_FILE, PARAMS_FILE
from tissue_record.metrics import load_metrics
from tissue_record.params_file import NODE_NAMES, write_params

from ..configure import DEFAULT_PARAMS, consistent, load_params, with_overrides
from ..outside_nodes import outside_command
from .processes import (interrupt_on_signal, node_command, pump_output, stop_process,
                        stop_processes, wait_for_exit)


def run_graph(params: dict[str, Any], output: Path, quiet: bool = False,
              env: dict[str, str] | None = None, runner_output: int | None = None,
              stop: threading.Event | None = None, namespace: str | None = None,
              roles: Sequence[str] = tuple(NODE_NAMES),
              commands: dict[str, str] | None = None) -> int:
    """Run one graph to completion; returns the runner's exit code.

    The runner's own output (its progress bar) goes straight to the terminal (or to the file
    descriptor ``runner_output``); the others' lines are prefixed with their role, or dropped
    when ``quiet``. Setting ``stop`` ends the run early (all processes stopped, exit code 130).
    A ``namespace`` (e.g. ``/left_arm``) moves every node's names into it, so several graphs
    share one DDS domain. ``roles`` starts only some of the nodes (the others run elsewhere, e.g.
    on another host); without the runner it serves until stopped or until one of its nodes
    exits, and returns that node's exit code. ``commands``: role -> an outside node's command
    that plays it instead of the built-in node (``tissue_study.outside_nodes``).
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
            outside = (commands or {}).get(role)
            cmd = (node_command(role, params_file, namespace) if outside is None
                   else outside_command(outside, namespace))
            if role == "runner":
                procs[role] = subprocess.Popen(cmd, start_new_session=True, env=child_env,
                                               stdout=runner_output, stderr=runner_output)
                continue
            procs[role] = subprocess.Popen(
                cmd, stdout=subprocess.DEVNULL if quiet else subprocess.PIPE,
                stderr=subprocess.STDOUT, start_new_session=True, env=child_env)
            if not quiet:
                pump = threading.Thread(target=pump_output, args=(procs[role].stdout, role), daemon=True)
                pump.start()
                pumps.append(pump)
        return wait_for_exit([procs["runner"]] if "runner" in procs else list(procs.values()),
                             stop)
    except KeyboardInterrupt:
        return INTERRUPTED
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
    parser.add_argument("--frames-per-step", type=int,
                        help="frames the simulator publishes per observation (default 1)")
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
                            num_candidates=args.num_candidates,
                            frames_per_step=args.frames_per_step)
    output = args.output or Path("bags") / f"graph-{datetime.now():%Y%m%d-%H%M%S}"
    signal.signal(signal.SIGTERM, interrupt_on_signal)
    code = run_graph(params, output, quiet=args.quiet, namespace=args.namespace,
                     roles=args.roles)
    if code == INTERRUPTED:
        print(kept_line(output), flush=True)
    sys.exit(code)


def kept_line(output: Path) -> str:
    """What a graph stopped by Ctrl-C kept: its episodes in metrics.json and the bag."""
    try:
        _, records = load_metrics(output / METRICS_FILE)
    except (OSError, ValueError, KeyError):
        return f"stopped: no episode kept in {output}"
    done = sum(r.failed is None for r in records)
    return (f"stopped: kept {len(records)} episode(s) ({done} completed) in "
            f"{output / METRICS_FILE} and {output / BAG_FOLDER}")


if __name__ == "__main__":
    main()
