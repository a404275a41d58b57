"""``tissue-experiment``: the paper's study through the ROS graph (``experiment``), then the
report; ``--resume RUN`` continues an interrupted one (``resume``).

A failed write (a full disk, any I/O error) ends the study with one line naming the path and
what was being written, exit status 1, the finished runs kept, and the command to continue.
"""
from __future__ import annotations

import argparse
import signal
import sys
import time
from datetime import datetime
from pathlib import Path
from typing import NoReturn

from tissue_contract.runtime.lifetime import INTERRUPTED
from tissue_estimator.registry import METHODS, broken_methods
from tissue_record.layout import STOPPED_KEY

from ..configure import load_params
from ..graphs.processes import interrupt_on_signal
from ..report import build_report
from ..report.load import LOAD_WORKERS, BackgroundLoader
from ..shard import Shard, parse_shard
from ..outside_nodes import OutsideNodes
from ..study import SCENARIO_ORDER, condition_names, conditions
from .write_errors import io_line
from .run import __doc__ as STUDY_DOC
from .run import extra_conditions, plan_runs, resume_experiment, run_experiment


def _shard_argument(text: str) -> Shard:
    try:
        return parse_shard(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err)) from None


_SETTING_FLAGS = ("episodes", "quick", "seed", "scenarios", "run", "root", "params", "conditions",
                  "fresh_graphs", "run_every_condition", "shard", "estimators",
                  "estimator_command", "estimator_name", "planner_command", "planner_name")
"""The flags that decide a study's numbers: --resume takes them from the run folder."""


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=STUDY_DOC,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int)
    parser.add_argument("--quick", action="store_true", help="a short run: 10 episodes")
    parser.add_argument("--seed", type=int)
    parser.add_argument("--scenarios", nargs="+", choices=SCENARIO_ORDER)
    parser.add_argument("--run", help="run name (default: experiment-<time>)")
    parser.add_argument("--root", type=Path, help="where run folders go (default: bags)")
    parser.add_argument("--jobs", type=int, default=2, help="conditions run concurrently")
    parser.add_argument("--params", type=Path, help="graph params YAML (default: the shipped one)")
    parser.add_argument("--conditions", nargs="+", metavar="NAME",
                        help="run only these conditions (default: all; e.g. "
                             f"{', '.join(condition_names()[:3])}, ...)")
    parser.add_argument("--fresh-graphs", action="store_true",
                        help="start a whole graph per condition (default: each worker keeps its "
                             "simulator, estimator and planner across a scenario's conditions)")
    parser.add_argument("--run-every-condition", action="store_true",
                        help="run each one-step condition in a graph of its own (default: read "
                             "it off its two-step twin's first steps, the same episodes)")
    parser.add_argument("--shard", type=_shard_argument, metavar="I/N",
                        help="run only shard I of N of the plan (numbered from 1; every shard "
                             "with the same other arguments); `tissue-report --merge` puts the "
                             "N shard folders together")
    parser.add_argument("--estimators", nargs="+", metavar="NAME",
                        help="run the study for these estimators only (the oracle always comes "
                             "along; default: every registered one, built-ins and installed "
                             "plugins: " + ", ".join((*METHODS, *broken_methods())) + ")")
    parser.add_argument("--estimator-command", action="append", metavar="CMD",
                        help="an estimator node of your own: CMD (with --ros-args appended "
                             "where the graph has a namespace) plays the estimator in the "
                             "conditions of the matching --estimator-name; repeatable")
    parser.add_argument("--estimator-name", action="append", metavar="NAME",
                        help="the name of --estimator-command's estimator in the study")
    parser.add_argument("--planner-command", action="append", metavar="CMD",
                        help="a planner node of your own, planning on the best estimator's "
                             "estimates in the conditions of the matching --planner-name")
    parser.add_argument("--planner-name", action="append", metavar="NAME",
                        help="the name of --planner-command's planner in the study")
    parser.add_argument("--resume", type=Path, metavar="RUN",
                        help="run what the interrupted study in RUN lacks, with the settings it "
                             "recorded (takes no other flag but --jobs), then its report")
    args = parser.parse_args(argv)
    if args.resume is not None:
        given = [f"--{f.replace('_', '-')}" for f in _SETTING_FLAGS if getattr(args, f)
                 not in (None, False)]
        if given:
            parser.error(f"--resume runs with the settings {args.resume} recorded; drop {given}")
        run_dir = args.resume
    else:
        outside = _outside(parser, args)
        run_dir = _new_run_dir(parser, args, outside)
    signal.signal(signal.SIGTERM, interrupt_on_signal)
    loader = BackgroundLoader()  # reads each finished condition's folder while the rest run
    try:
        try:
            if args.resume is not None:
                record = resume_experiment(run_dir, args.jobs, on_finished=loader.submit)
            else:
                record = run_experiment(
                    run_dir, 10 if args.quick else args.episodes or 200, args.seed or 0,
                    args.scenarios or list(SCENARIO_ORDER), args.jobs, args.params,
                    args.conditions, fresh_graphs=args.fresh_graphs, shard=args.shard,
                    on_finished=loader.submit, prefixes=not args.run_every_condition,
                    estimators=args.estimators, outside=outside)
        except KeyboardInterrupt:
            print(f"interrupted; what ran is in {run_dir}; continue with: "
                  f"tissue-experiment --resume {run_dir}")
            raise SystemExit(INTERRUPTED) from None
        except ValueError as err:  # a folder that cannot be resumed
            parser.error(str(err))
        if STOPPED_KEY in record:
            _stopped(record[STOPPED_KEY], run_dir)
        started = time.monotonic()
        # The study's processes have all ended, though the load average shows them for a
        # minute yet: every core the report may use is free.
        try:
            build_report(run_dir, workers=LOAD_WORKERS, preloaded=loader)
        except OSError as err:
            _stopped(io_line(err, run_dir, "the report"), run_dir)
    finally:
        loader.close()
    failed = {k: v for k, v in record["exit_codes"].items() if v != 0}
    print(f"report: {run_dir / 'report.md'} (study {record['total_elapsed_s']:.0f} s, "
          f"report {time.monotonic() - started:.0f} s)")
    if failed or len(record["exit_codes"]) < record["planned"]:
        print(f"conditions with failed episodes or errors: {failed} {record.get('errors', '')}")
        raise SystemExit(1)


def _outside(parser: argparse.ArgumentParser, args: argparse.Namespace) -> OutsideNodes:
    """The outside nodes of --estimator-command / --planner-command, each with its name;
    and the --estimators check (registered methods only, or an outside name)."""
    named = {}
    for role in ("estimator", "planner"):
        commands = getattr(args, f"{role}_command") or []
        names = getattr(args, f"{role}_name") or []
        if len(commands) != len(names):
            parser.error(f"give each --{role}-command its --{role}-name ({len(commands)} "
                         f"command(s), {len(names)} name(s))")
        taken = [n for n in names if n in METHODS or names.count(n) > 1]
        if taken:
            parser.error(f"--{role}-name {taken[0]}: the name is registered already or given "
                         "twice; choose another")
        named[role] = dict(zip(names, commands))
    known = (*METHODS, *broken_methods(), *named["estimator"])
    unknown = [m for m in args.estimators or [] if m not in known]
    if unknown:
        parser.error(f"--estimators: unknown {unknown}; registered: {', '.join(METHODS)}")
    if args.estimators is not None:  # an outside estimator is run through its command
        args.estimators = [m for m in args.estimators if m not in named["estimator"]]
    try:
        return OutsideNodes(named["estimator"], named["planner"])
    except ValueError as err:
        parser.error(str(err))


def _new_run_dir(parser: argparse.ArgumentParser, args: argparse.Namespace,
                 outside: OutsideNodes) -> Path:
    """The new run's folder, after the checks that need no graph (a bad params file, too many
    shards, a folder in use): each one error line."""
    try:
        load_params(args.params)  # a bad file is one error line, before any graph starts
    except (OSError, ValueError) as err:
        parser.error(str(err))
    chosen = conditions(args.estimators, extra_conditions(args.estimators, outside))
    unknown = [n for n in args.conditions or [] if n not in {c.name for c in chosen}]
    if unknown:
        parser.error(f"--conditions: {unknown} are not conditions of this study; its "
                     f"conditions: {', '.join(c.name for c in chosen)}")
    names = set(args.conditions or [c.name for c in chosen])
    runs = len(plan_runs(list(dict.fromkeys(args.scenarios or SCENARIO_ORDER)),
                         [c for c in chosen if c.name in names],
                         not args.run_every_condition)[1])
    if args.shard and args.shard.count > runs:
        parser.error(f"--shard {args.shard}: the plan has {runs} graph run(s) (scenarios x "
                     f"conditions, less those read off a longer twin), so at most {runs} shards")
    suffix = f"-shard{args.shard.index}of{args.shard.count}" if args.shard else ""
    root = args.root or Path("bags")
    run_dir = root / (args.run or f"experiment-{datetime.now():%Y%m%d-%H%M%S}{suffix}")
    if run_dir.exists() and any(run_dir.iterdir()):
        parser.error(f"{run_dir} exists and is not empty; choose another --run, or continue "
                     f"it with --resume {run_dir}")
    return run_dir


def _stopped(line: str, run_dir: Path) -> NoReturn:
    """A failed write: one line, what is kept, how to continue; exit 1."""
    print(f"tissue-experiment: {line}", file=sys.stderr)
    print(f"the finished runs are kept in {run_dir}; once the cause is fixed (e.g. space "
          f"freed), continue with: tissue-experiment --resume {run_dir}", file=sys.stderr)
    raise SystemExit(1)


if __name__ == "__main__":
    main()
