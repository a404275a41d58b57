"""``tissue-graph``: start sim, estimator, planner and runner as separate processes from one
params file, prefix their logs, and stop them all when the runner finishes or on Ctrl-C."""
from __future__ import annotations

import argparse
import copy
import os
import signal
import subprocess
import sys
import threading
from datetime import datetime
from pathlib import Path
from typing import Any

import yaml

DEFAULT_PARAMS = Path(__file__).resolve().parent / "config" / "graph.yaml"
NODES = {"sim": ("tissue-sim", "tissue_sim"), "estimator": ("tissue-estimator", "tissue_estimator"),
         "planner": ("tissue-planner", "tissue_planner"), "runner": ("tissue-runner", "tissue_runner")}


def _executable(name: str) -> str:
    beside = Path(sys.executable).parent / name
    return str(beside) if beside.exists() else name


def load_params(path: Path | None = None) -> dict[str, Any]:
    return yaml.safe_load(Path(path or DEFAULT_PARAMS).read_text())


def consistent(params: dict[str, Any], output: Path) -> dict[str, Any]:
    """Copy of ``params`` where the values several nodes must share are the runner's."""
    params = copy.deepcopy(params)
    node = {k: params.setdefault(n, {}).setdefault("ros__parameters", {}) for k, (_, n) in NODES.items()}
    run = node["runner"]
    run["output"] = str(output)
    scenario = run.setdefault("scenario", "paper")
    seed = run.setdefault("seed", 0)
    node["sim"].update(seed=seed, scenario=scenario, pulls_per_episode=run.setdefault("steps", 1))
    node["estimator"]["scenario"] = scenario
    # pca_map must assume the noise the simulator adds.
    node["estimator"]["noise_std"] = node["sim"].setdefault("noise_std", 0.02)
    return params


def _pump(stream, prefix: str) -> None:
    for line in iter(stream.readline, b""):
        sys.stdout.write(f"[{prefix}] {line.decode(errors='replace')}")
        sys.stdout.flush()


def run_graph(params: dict[str, Any], output: Path, quiet: bool = False,
              env: dict[str, str] | None = None, runner_output: int | None = None,
              stop: threading.Event | None = None) -> int:
    """Run one graph to completion; returns the runner's exit code.

    The runner's own output (its progress bar) goes straight to the terminal (or to the file
    descriptor ``runner_output``); the others' lines are prefixed with their role, or dropped
    when ``quiet``. Setting ``stop`` ends the run early (all processes stopped, exit code 130).
    """
    output = Path(output)
    output.mkdir(parents=True, exist_ok=True)
    params_file = output / "params.yaml"
    params_file.write_text(yaml.safe_dump(consistent(params, output), sort_keys=False))
    procs: dict[str, subprocess.Popen] = {}
    pumps = []
    child_env = {**os.environ, **(env or {})}
    try:
        for role, (exe, _) in NODES.items():
            cmd = [_executable(exe), "--ros-args", "--params-file", str(params_file)]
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
        while procs["runner"].poll() is None:
            if stop is not None and stop.is_set():
                return 130
            try:
                procs["runner"].wait(timeout=0.5)
            except subprocess.TimeoutExpired:
                pass
        return procs["runner"].returncode
    except KeyboardInterrupt:
        return 130
    finally:
        # A second Ctrl-C must not cut the clean-up short and leave children running.
        in_main = threading.current_thread() is threading.main_thread()
        saved = {sig: signal.signal(sig, signal.SIG_IGN) for sig in (signal.SIGINT, signal.SIGTERM)} if in_main else {}
        try:
            # The runner first, so it closes its bag while the others are still up.
            for role in ("runner", "planner", "estimator", "sim"):
                _stop(procs.get(role))
            for pump in pumps:
                pump.join(timeout=2)
        finally:
            for sig, handler in saved.items():
                signal.signal(sig, handler)


def _stop(proc: subprocess.Popen | None, timeout: float = 10.0) -> None:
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
    parser.add_argument("--params", type=Path, default=DEFAULT_PARAMS, help="params YAML (one block per node)")
    parser.add_argument("--output", type=Path, help="run folder (default bags/graph-<time>)")
    parser.add_argument("--episodes", type=int)
    parser.add_argument("--steps", type=int)
    parser.add_argument("--seed", type=int)
    parser.add_argument("--scenario")
    parser.add_argument("--method", help="estimator: learned | naive | pca_map | oracle")
    parser.add_argument("--num-candidates", type=int)
    parser.add_argument("--quiet", action="store_true", help="drop the other nodes' logs")
    args = parser.parse_args(argv)
    params = load_params(args.params)
    run = params.setdefault("tissue_runner", {}).setdefault("ros__parameters", {})
    for key in ("episodes", "steps", "seed", "scenario"):
        if getattr(args, key) is not None:
            run[key] = getattr(args, key)
    if args.method:
        params.setdefault("tissue_estimator", {}).setdefault("ros__parameters", {})["method"] = args.method
    if args.num_candidates:
        params.setdefault("tissue_planner", {}).setdefault("ros__parameters", {})["num_candidates"] = args.num_candidates
    output = args.output or Path("bags") / f"graph-{datetime.now():%Y%m%d-%H%M%S}"
    signal.signal(signal.SIGTERM, interrupt_on_signal)
    sys.exit(run_graph(params, output, quiet=args.quiet))


if __name__ == "__main__":
    main()
