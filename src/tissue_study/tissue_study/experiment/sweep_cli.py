"""``tissue-sweep``: the sensing sweep (issue 32, ``tissue_study.sweep``) through the ROS graph,
then its report (``tissue_study.report.sweep``).

Every estimator (built-ins and installed plugins) at one step in each scenario, under each
sensor setting: observation density 10, 20, 40, 80 points at sigma 0.02 and noise 0.01, 0.02,
0.05 at 40 points, with the paper's uniform sensor and with the camera-like one (``--grid``:
every density x noise x sensor), the oracle as reference. The study's machinery runs it: its
conditions (``study.Condition`` with ``observed``, ``noise``, ``camera``), its sessions (one
simulator, estimator and planner per scenario and setting and worker; each worker keeps to one
setting's runs) and its runners. Output: ``bags/<run>/report.md`` (the sweep's section),
``sweep.json`` (every number), ``plots/sweep_<scenario>.png``.
"""
from __future__ import annotations

import argparse
import json
import signal
import sys
import time
from datetime import datetime
from pathlib import Path

from tissue_contract.runtime.lifetime import INTERRUPTED
from tissue_estimator.registry import METHODS

from tissue_record.layout import STOPPED_KEY

from ..graphs.processes import interrupt_on_signal
from ..record import read_record
from ..report.sweep import SETTINGS_FILE, build_sweep_report
from ..shard import Run
from ..study import SCENARIO_ORDER
from ..sweep import (DENSITIES, NOISES, SENSORS, SWEEP_EPISODES, Setting, axis_settings,
                     grid_settings, setting_of, sweep_conditions)
from .run import run_experiment


def session_group(run: Run) -> tuple[str, Setting]:
    """The runs that share a session: one scenario's, under one sensor setting."""
    return run[0], setting_of(run[1])


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=SWEEP_EPISODES,
                        help=f"episodes per condition (default {SWEEP_EPISODES})")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--scenarios", nargs="+", choices=SCENARIO_ORDER)
    parser.add_argument("--estimators", nargs="+", metavar="NAME", choices=METHODS,
                        help="these estimators only (the oracle always runs; default: every "
                             "registered one: " + ", ".join(METHODS) + ")")
    parser.add_argument("--densities", nargs="+", type=int, default=list(DENSITIES),
                        metavar="M", help="points per observation (default: %(default)s)")
    parser.add_argument("--noises", nargs="+", type=float, default=list(NOISES), metavar="SIGMA",
                        help="observation noise std (default: %(default)s)")
    parser.add_argument("--sensors", nargs="+", choices=SENSORS, default=list(SENSORS))
    parser.add_argument("--grid", action="store_true",
                        help="every density x noise x sensor (default: the density axis at "
                             "sigma 0.02 and the noise axis at 40 points, per sensor)")
    parser.add_argument("--run", help="run name (default: sweep-<time>)")
    parser.add_argument("--root", type=Path, default=Path("bags"),
                        help="where run folders go (default: bags)")
    parser.add_argument("--jobs", type=int, default=2, help="settings run concurrently")
    parser.add_argument("--retries", type=int, default=1,
                        help="times the runs that failed are run again (a node that did not "
                             "answer in time on a loaded machine; default 1)")
    args = parser.parse_args(argv)
    if args.episodes < 2:
        parser.error("--episodes must be at least 2 (a CI needs two episodes)")
    try:
        settings = (grid_settings if args.grid else axis_settings)(
            args.densities, args.noises, args.sensors)
    except ValueError as err:
        parser.error(str(err))
    run_dir = args.root / (args.run or f"sweep-{datetime.now():%Y%m%d-%H%M%S}")
    if run_dir.exists() and any(run_dir.iterdir()):
        parser.error(f"{run_dir} exists and is not empty; choose another --run")
    chosen = sweep_conditions(settings, args.estimators)
    scenarios = list(dict.fromkeys(args.scenarios or SCENARIO_ORDER))
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / SETTINGS_FILE).write_text(json.dumps({
        "settings": [s.__dict__ for s in settings], "grid": args.grid,
        "episodes": args.episodes, "seed": args.seed, "scenarios": scenarios,
        "estimators": args.estimators}, indent=1))
    signal.signal(signal.SIGTERM, interrupt_on_signal)
    try:
        record: dict = {}
        for attempt in range(1 + args.retries):
            # A retry runs again only what failed (the study's resume: complete runs are kept).
            record = run_experiment(run_dir, args.episodes, args.seed, scenarios, args.jobs,
                                    chosen=chosen, prefixes=False, group_of=session_group,
                                    previous=read_record(run_dir) if attempt else None)
            if STOPPED_KEY in record or not _failed(record):
                break
            print(f"tissue-sweep: {len(_failed(record))} run(s) failed; running them again",
                  file=sys.stderr)
    except KeyboardInterrupt:
        print(f"interrupted; what ran is in {run_dir}")
        raise SystemExit(INTERRUPTED) from None
    if STOPPED_KEY in record:
        print(f"tissue-sweep: {record[STOPPED_KEY]}", file=sys.stderr)
        raise SystemExit(1)
    started = time.monotonic()
    build_sweep_report(run_dir)
    failed = _failed(record)
    print(f"report: {run_dir / 'report.md'} (sweep {record['total_elapsed_s']:.0f} s, "
          f"{len(chosen) * len(scenarios)} runs, report {time.monotonic() - started:.0f} s)")
    if failed or len(record["exit_codes"]) < record["planned"]:
        print(f"conditions with failed episodes or errors: {failed} {record.get('errors', '')}",
              file=sys.stderr)
        raise SystemExit(1)


def _failed(record: dict) -> dict[str, int]:
    return {k: v for k, v in record["exit_codes"].items() if v != 0}


if __name__ == "__main__":
    main()
