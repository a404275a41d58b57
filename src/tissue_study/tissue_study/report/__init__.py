"""``tissue-report``: the main experiment's report, from a run folder. No rclpy.

Input: ``RUN/experiment.json`` (optional) and, per scenario and condition,
``RUN/<scenario>/<condition>/{metrics.json, bag/, params.yaml}``. Output: ``RUN/summary.json``
(every number of the report), ``RUN/report.md`` and ``RUN/plots/*.png``.

Where the numbers come from, so anyone can recompute them:
- every per-condition outcome (improvement, CI, success, recovery, episode counts, tests,
  oracle analysis, distribution) from the *episode records* of metrics.json, never from the
  summary fields stored beside them (those are only cross-checked);
- estimation error (RMSE), pull statistics (missed grasps) and the exposure re-check from the
  bag: true meshes, estimates and pulls are matched by header stamp, the target is the bag's
  ``/tissue/target``, decoded with the same codecs and exposure function the runner uses;
- per observation of the episodes, RMSE and calibration (true vertices inside the 95% ellipse
  of the estimate's published covariance) from the bag (``stats.step_accuracy``);
- the study's comparisons (best estimator against the paper's MLP, ``gaussian`` and the
  oracle; fusion on/off; planner objective on/off) as paired t-tests with the difference each
  could detect at 200 and 1,000 episodes (``effects``), and its targets, met or missed
  (``paper``; "not judged" below ``stats.JUDGED_FROM_EPISODES`` episodes);
- the verdict on report.md's first screen (``effects.verdict``): per scenario and step count the
  built-in estimator to use, its recovery and interval, the runner-up's paired p and the
  difference detectable at that n, and what the planner's default search adds.

The package runs by layer: load (files) -> compute (``stats``: every figure's one definition;
``effects``, ``leaderboard``, ``summary``: summary.json's numbers, typed in ``schema``) -> render
(``sections``, ``text``: report.md; ``plots``). The study's own judgement of its data (the
paper's figures, the targets, the findings) is ``paper``; the sensing sweep's report ``sweep``.

``python -m tissue_study.report RUN_DIR``; ``tissue-report --merge SHARD_DIR... --output RUN_DIR``
merges the folders of ``tissue-experiment --shard i/n`` into one run folder first (``merge``).
"""
from __future__ import annotations

import argparse
import json
from dataclasses import replace
from pathlib import Path
from typing import Any

from tissue_record.bag.steplog import StepLog
from tissue_record.layout import METRICS_FILE, REPORT_FILE, SUMMARY_FILE
from tissue_record.metrics import metrics_from_json

from ..merge import MergeError, merge_shards
from ..twin_prefix import bag_folder
from .paper import paper_inconsistencies
from .load import BackgroundLoader, exposures_from_log, load_workers, parallel_mapper
from .plots import draw_plots
from .schema import RunSummary, to_dict
from .summary import summarise_folder
from .sweep import SETTINGS_FILE as SWEEP_SETTINGS, build_sweep_report
from .text import report_text


__all__ = ["MergeError", "RunSummary", "build_report", "main", "merge_shards",
           "paper_inconsistencies",
           "recompute_metrics_from_bag", "summarise_run", "to_dict"]


def recompute_metrics_from_bag(condition_dir: Path) -> list[list[float]]:
    """Each episode's exposures (metrics.json order) recomputed from the bag's true meshes.

    The true mesh of each recorded stamp is decoded from ``bag/`` (float32, as the runner
    decodes it; a condition read off a longer one's first steps, ``tissue_study.twin_prefix``:
    from that one's bag) and scored with ``tissue_model.exposure.exposure`` against the target decoded
    from the bag's ``/tissue/target``: the result must equal metrics.json exactly. ValueError
    if the bag lacks the target or a recorded stamp.
    """
    condition_dir = Path(condition_dir)
    stored = json.loads((condition_dir / METRICS_FILE).read_text())
    _, records = metrics_from_json(stored)
    return exposures_from_log(records, StepLog.from_bag(bag_folder(condition_dir, stored)))


def summarise_run(run_dir: Path) -> RunSummary:
    """Every number of the report, from the per-condition metrics.json files and bags.

    Deterministic: the same run folder gives the same summary (no clock, no absolute paths).
    """
    return summarise_folder(Path(run_dir))[0]


_PLOTTING: tuple[Path, RunSummary, dict[str, Any]] | None = None
"""What ``build_report`` is drawing (run folder, summary, loaded conditions), for its workers."""


def _draw_scenario(name: str) -> dict[str, str]:
    assert _PLOTTING is not None
    run_dir, summary, loaded = _PLOTTING
    return draw_plots(run_dir, name, summary.scenarios[name], loaded[name])


def build_report(run_dir: Path, workers: int | None = None,
                 preloaded: BackgroundLoader | None = None) -> RunSummary:
    """Write run_dir/summary.json, run_dir/report.md and run_dir/plots/*.png; return the summary.
    ``workers``: processes reading the bags and drawing (default ``load.load_workers()``, from
    the load average); ``preloaded``: the folders it has read already (the experiment's)."""
    global _PLOTTING
    run_dir = Path(run_dir)
    workers = load_workers() if workers is None else workers
    if preloaded is None:
        summary, loaded = summarise_folder(run_dir, workers)
    else:
        with preloaded.mapper(workers) as mapper:
            summary, loaded = summarise_folder(run_dir, mapper=mapper)
    names = list(summary.scenarios)
    # Each scenario's plots in a process of its own where a core is idle: forked after this
    # assignment, the workers share the loaded logs instead of receiving copies.
    _PLOTTING = (run_dir, summary, loaded)
    try:
        with parallel_mapper(min(workers, len(names))) as mapper:
            drawn = list(mapper(_draw_scenario, names))
    finally:
        _PLOTTING = None
    scenarios = {name: replace(summary.scenarios[name], plots=plots)
                 for name, plots in zip(names, drawn)}
    summary = replace(summary, scenarios=scenarios, paper_inconsistencies=paper_inconsistencies())
    (run_dir / REPORT_FILE).write_text(report_text(summary))
    (run_dir / SUMMARY_FILE).write_text(json.dumps(to_dict(summary), indent=1, allow_nan=False))
    return summary


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run_dir", type=Path, nargs="?",
                        help="run folder holding <scenario>/<condition>/metrics.json")
    parser.add_argument("--merge", type=Path, nargs="+", metavar="SHARD_DIR",
                        help="the folders of every shard of one study (tissue-experiment "
                             "--shard i/n): merged into --output, then reported")
    parser.add_argument("--output", type=Path, help="with --merge: the merged run folder "
                                                    "(new or empty)")
    args = parser.parse_args(argv)
    if args.merge:
        if args.run_dir is not None or args.output is None:
            parser.error("--merge SHARD_DIR... takes --output RUN_DIR instead of a run folder")
        try:
            merge_shards(args.merge, args.output)
        except MergeError as err:
            parser.error(str(err))
        print(f"merged {len(args.merge)} shards into {args.output}")
        run_dir = args.output
    elif args.run_dir is None or args.output is not None:
        parser.error("give a run folder, or --merge SHARD_DIR... --output RUN_DIR")
    else:
        run_dir = args.run_dir
    if not run_dir.is_dir():
        parser.error(f"{run_dir} is not a folder")
    if (run_dir / SWEEP_SETTINGS).exists():  # a tissue-sweep folder: the sweep's report
        build_sweep_report(run_dir)
        print(f"wrote {run_dir / 'report.md'}, sweep.json and plots/ (sensing sweep)")
        return
    summary = build_report(run_dir)
    failed = [c.check for s in summary.scenarios.values() for c in s.consistency
              if c.passed is False]
    print(f"wrote {run_dir / 'report.md'}, summary.json and plots/ "
          f"({len(summary.scenarios)} scenario(s), {len(failed)} failed check(s))")
