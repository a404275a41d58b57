"""The paper's study through the ROS graph (``tissue-experiment``, ``experiment_cli``).

For each scenario (``paper``, then ``beyond_edge``) and on the same seeded episodes: every
estimator (``tissue_estimator.registry.METHODS``), single- and two-step, the paper's search
(200 candidates x 16 samples); the two-step conditions of the estimators that fuse with fusion
off as well; the best estimator (``study.BEST_METHOD``) with each planner objective, with a
faulty sensor, with more frames per observation and with the planner's default search (1,000
candidates x 32 samples, against the oracle with 1,000 candidates too); and the oracle with 500,
1,000 and 2,000 candidates (single step). ``tissue_study.study`` defines them. Each condition is one runner
process, with its bag and metrics under ``bags/<run>/<scenario>/<condition>/``, served by a
simulator, an estimator and a planner that each worker keeps running across a scenario's
conditions (``session``;
``--fresh-graphs``: a whole graph per condition); the report is ``bags/<run>/report.md``.

A single-step condition whose two-step twin is in the plan is not run: its episodes are the
twin's first steps (``study.longer_twin`` says why), so its folder is written from the twin's
once that has run (``prefix``: metrics.json and params.yaml; the twin's bag holds its messages).
``--run-every-condition`` runs it in a graph of its own instead.

``--shard I/N`` runs only shard I of N of those runs (``tissue_study.shard``: numbered from 1,
the same split on every machine); ``tissue-report --merge`` puts the N shard folders together.
"""
from __future__ import annotations

import os
import shutil
import sys
import threading
import time
from collections.abc import Callable, Hashable
from datetime import datetime
from pathlib import Path
from typing import Any

from tqdm import tqdm

from tissue_contract.runtime.lifetime import INTERRUPTED, wait_for_orphans
from tissue_estimator.registry import broken_methods
from tissue_record.layout import (ELAPSED_KEY, EXIT_CODES_KEY, EXPERIMENT_FILE, LAUNCHER_KEY,
                                  PREFIX_KEY, RESUMED_KEY, SETTINGS_KEY, SHARD_KEY)
from tissue_record.params_file import Params, params_digest

from ..configure import load_params
from ..outside_nodes import OutsideNodes
from ..preflight import preflight
from ..twin_prefix import split_plan
from ..record import StudySettings, read_record, recorded_status, why_not_done
from ..shard import (Run, Shard, expected_cost, parse_shard, run_folder, run_key, shard_plan,
                     shard_record)
from ..study import STEP_COUNTS, Condition, conditions, main_condition, condition_episodes
from .host import cpu_probe, kernel_record, machine
from .write_errors import io_line
from .workers import StudyState, Worker, domains_line


def plan_runs(scenarios: list[str], chosen: list[Condition], prefixes: bool = True
              ) -> tuple[list[Run], list[Run], dict[Run, Run]]:
    """The plan (each scenario with each chosen condition), the runs of it that need a graph,
    and each other run's source run (``prefix.split_plan``; with ``prefixes`` False, none)."""
    plan = [(s, c) for s in scenarios for c in chosen]
    graph_runs, sources = split_plan(plan) if prefixes else (list(plan), {})
    return plan, graph_runs, sources


def longest_first(runs: list[Run], scenarios: list[str], episodes: int) -> list[Run]:
    """The order the workers take the runs in: scenario by scenario (each worker keeps its
    session's nodes across a scenario's runs), the longest expected first within one
    (``shard.expected_cost``), so no long run is left to the end while the other workers idle.
    The results do not depend on the order."""
    return sorted(runs, key=lambda r: (scenarios.index(r[0]), -expected_cost(r[1], episodes)))


def extra_conditions(estimators: list[str] | None, outside: OutsideNodes) -> list[Condition]:
    """The conditions beside the study's own: the outside nodes', and (every estimator
    chosen) the main ones of each plugin that does not load, which fail with its line."""
    broken = sorted(broken_methods()) if estimators is None else []
    return outside.conditions() + [main_condition(m, s) for s in STEP_COUNTS for m in broken]


def run_experiment(run_dir: Path, episodes: int, seed: int, scenarios: list[str],
                   jobs: int = 1, params_file: Path | None = None,
                   only: list[str] | None = None, stop: threading.Event | None = None,
                   chosen: list[Condition] | None = None, fresh_graphs: bool = False,
                   shard: Shard | None = None,
                   on_finished: Callable[[Path], None] | None = None,
                   prefixes: bool = True, params: Params | None = None,
                   previous: dict[str, Any] | None = None,
                   estimators: list[str] | None = None,
                   outside: OutsideNodes | None = None,
                   group_of: Callable[[Run], Hashable] | None = None) -> dict:
    """Run every condition (or those named in ``only``) of every scenario; returns the
    experiment record, also written to experiment.json when the study starts and after every
    run (``resume.write_record``). ``chosen``: these conditions instead of the study's (a
    custom study, tests). ``shard``: only that shard's part of the plan (``shard.shard_plan``;
    ValueError if the plan has fewer runs than shards); the record keeps the full plan in
    ``conditions`` and the shard's runs under ``shard``. Setting ``stop`` (Ctrl-C) stops the
    running graphs and starts no more. Each worker keeps its simulator, estimator and planner
    running across the conditions of a scenario (``session.Session``); ``fresh_graphs``: one
    whole graph per condition instead. ``on_finished`` is called with each condition's folder
    once its runner has ended (the report's ``BackgroundLoader``). ``prefixes``: a condition
    whose longer twin is in the plan (``study.longer_twin``) is read off the twin's run once it
    has ended (``prefix``; experiment.json's ``prefix.PREFIX_KEY``) instead of running a graph
    of its own; False: every condition runs. ``params``: the graph parameters themselves
    instead of ``params_file``'s. ``previous``: the record of an interrupted run of the same
    study in ``run_dir`` (``resume``): only the runs it did not finish are run.
    ``estimators``: the study's conditions for only these estimators (``study.conditions``;
    None: every registered one). ``outside``: estimators and planners of the user's own,
    started by their commands, with their conditions (``outside_nodes``). A plugin estimator that
    fails its pre-flight (``preflight``) fails its conditions with one line; the rest run.
    ``group_of``: runs of one group share a session, and each worker keeps to one group
    (``workers.StudyState``; the sensing sweep's sensor settings).

    A write that fails (a full disk, any I/O error) stops the study; the record's
    ``STOPPED_KEY`` then says which path and what was being written."""
    stop = stop or threading.Event()
    base = load_params(params_file) if params is None else params
    custom = only is not None or chosen is not None
    outside = outside or OutsideNodes()
    chosen = [c for c in (conditions(estimators, extra_conditions(estimators, outside))
                          if chosen is None else chosen)
              if only is None or c.name in only]
    plan, graph_runs, sources = plan_runs(scenarios, chosen, prefixes)
    settings = StudySettings(episodes, seed, list(scenarios),
                             [c.name for c in chosen] if custom else None, base, fresh_graphs,
                             prefixes, str(shard) if shard else None,
                             list(estimators) if estimators is not None else None,
                             outside.as_dict() if outside.estimators or outside.planners
                             else None)
    record: dict[str, Any] = {"seed": seed, "episodes": episodes, "scenarios": scenarios,
              "conditions": {s: [c.name for c in chosen] for s in scenarios},
              "params_sha256": params_digest(base),
              "elapsed_s": {}, "exit_codes": {}, "machine": machine(),
              "started": datetime.now().isoformat(timespec="seconds"), "jobs": jobs,
              "graphs": "one per condition" if fresh_graphs else "sessions",
              "cpu_probe_ms": {"start": cpu_probe()}, "kernels": kernel_record(),
              LAUNCHER_KEY: os.getpid(),
              SETTINGS_KEY: settings.as_dict()}
    if shard is not None:  # a read-off run goes with its source
        graph_runs = shard_plan(graph_runs, shard, episodes)
        sources = {run: source for run, source in sources.items() if source in graph_runs}
        record[SHARD_KEY] = shard_record(shard, [r for r in plan
                                                 if r in graph_runs or r in sources])
    if sources:
        record[PREFIX_KEY] = {run_key(*r): run_key(*source) for r, source in sources.items()}

    done: set[Run] = set()
    if previous is not None:
        # A killed study's nodes end with it, within seconds; until then they would answer
        # on the domains this run is about to use.
        left = wait_for_orphans(int(previous[LAUNCHER_KEY])) if LAUNCHER_KEY in previous else []
        if left:
            raise ValueError(f"processes {left} of the interrupted study are still running; "
                             "stop them first")
        done = {r for r in graph_runs if why_not_done(run_folder(run_dir, r),
                                                 condition_episodes(r[1], episodes), True) is None}
        done |= {r for r in sources if why_not_done(run_folder(run_dir, r),
                                               condition_episodes(r[1], episodes), False) is None}
        kept = {run_key(*r) for r in done}
        for key in ("started", "machine", "jobs", "cpu_probe_ms"):
            record[key] = previous.get(key, record[key])
        for key in ("elapsed_s", "exit_codes", "errors"):
            record[key] = {k: v for k, v in previous.get(key, {}).items() if k in kept}
        for run in done:
            key = run_key(*run)
            if record["exit_codes"].get(key) == INTERRUPTED:
                # stopped after its last episode and bag were written: its own status counts
                del record["exit_codes"][key]
            record["exit_codes"].setdefault(key, recorded_status(run_folder(run_dir, run)))
        record[RESUMED_KEY] = [*previous.get(RESUMED_KEY, []), {
            "started": datetime.now().isoformat(timespec="seconds"), "jobs": jobs,
            "runs": [run_key(*r) for r in plan if r not in done and (r in graph_runs or r in sources)]}]
        for run in [*graph_runs, *sources]:
            if run not in done:  # cut short: run again from scratch, which is exact
                shutil.rmtree(run_folder(run_dir, run), ignore_errors=True)
    read_off = {run: [r for r, source in sources.items() if source == run] for run in graph_runs}
    state = StudyState(run_dir, record, base, seed, episodes,
                       longest_first([run for run in graph_runs if run not in done], scenarios,
                                     episodes), read_off, done, stop, on_finished, outside,
                       group_of)

    start = time.monotonic()
    try:
        run_dir.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        state.io_failure(io_line(err, run_dir, "the run folder"))
        return record
    state.save()
    for run in list(state.queue):  # a plugin that cannot answer fails before any graph starts
        line = preflight(run[1].method, run[0])
        if line is not None:
            state.refuse(run, line)
    for run, source in sources.items():  # a resumed study's twins that are done already
        if run not in done and source in done:
            state.read_prefix(run, run_folder(run_dir, source),
                              previous[EXIT_CODES_KEY].get(run_key(*source), 0) if previous else 0)
    print(f"experiment: {domains_line(jobs)}", file=sys.stderr, flush=True)
    threads = [threading.Thread(target=Worker(state, slot, fresh_graphs).run)
               for slot in range(jobs)]
    for t in threads:
        t.start()
    try:
        with tqdm(total=sum(condition_episodes(r[1], episodes) for r in (*graph_runs, *sources)),
                  unit="ep",
                  desc="experiment", dynamic_ncols=True) as bar:
            while any(t.is_alive() for t in threads):
                done_now, active = state.progress()
                bar.set_postfix_str(active, refresh=False)
                bar.update(done_now - bar.n)
                time.sleep(0.5)
            bar.update(state.finished - bar.n)
    finally:
        # Ctrl-C: tell the workers, which stop their graphs (every process, bags closed).
        if any(t.is_alive() for t in threads):
            stop.set()
        for t in threads:
            t.join()
        record["planned"] = len(graph_runs) + len(sources)
        order = [run_key(*r) for r in plan]  # plan order, not the order the runs ended in
        for key in (ELAPSED_KEY, EXIT_CODES_KEY):
            record[key] = {k: record[key][k] for k in order if k in record[key]}
        record["total_elapsed_s"] = round(time.monotonic() - start, 1)
        record["cpu_probe_ms"]["end"] = cpu_probe()
        state.save()
    return record


def resume_experiment(run_dir: Path, jobs: int, stop: threading.Event | None = None,
                      on_finished: Callable[[Path], None] | None = None) -> dict:
    """Continue the study in ``run_dir`` with the settings its experiment.json recorded
    (``resume``); ValueError if it cannot be resumed."""
    previous = read_record(run_dir)
    settings = StudySettings.from_record(previous, run_dir / EXPERIMENT_FILE)
    outside = OutsideNodes.from_dict(settings.outside)
    known = [c.name for c in conditions(settings.estimators,
                                        extra_conditions(settings.estimators, outside))]
    unknown = [name for name in settings.conditions or [] if name not in known]
    if unknown:
        raise ValueError(f"{run_dir}: conditions {unknown} are not the study's: it cannot be "
                         "resumed")
    return run_experiment(run_dir, settings.episodes, settings.seed, settings.scenarios, jobs,
                          only=settings.conditions, stop=stop, fresh_graphs=settings.fresh_graphs,
                          shard=parse_shard(settings.shard) if settings.shard else None,
                          on_finished=on_finished, prefixes=settings.prefixes,
                          params=settings.params, previous=previous,
                          estimators=settings.estimators, outside=outside)
