"""Reading a run folder: experiment.json, and per condition its metrics.json, bag and params,
each read once; in parallel where a core is idle, or in the background while a study runs.

``BackgroundLoader`` reads each condition's folder as soon as its runner has ended, with the
same ``load_condition`` the report uses otherwise (so the numbers are the same), in one process
at nice 19 in a session of its own: with Linux's autogroup scheduling a process's nice counts
only within its session's group, and every node of the study runs in a session of its own.
"""
from __future__ import annotations

import json
import multiprocessing
import os
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import Future, ProcessPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.highlevel import AnyReaderError

from tissue_contract.runtime.lifetime import end_with
from tissue_contract.topics import MESH_TRUE_TOPIC, TARGET_TOPIC
from tissue_model.exposure import exposure_batch
from tissue_model.grasp import GRASP_TOLERANCE
from tissue_record.bag.steplog import StepLog
from tissue_record.layout import BAG_FOLDER, FRAMES_KEY, METRICS_FILE
from tissue_record.metrics import EpisodeRecord, RunInfo, metrics_from_json
from tissue_record.params_file import SIM_NODE, Params, node_value, run_params

from ..twin_prefix import bag_folder, prefix_of
from ..study import SCENARIO_ORDER, Condition, condition_names, condition_of_run


@dataclass(frozen=True)
class LoadedCondition:
    """One condition's folder: its metrics, its bag's step log and its simulator settings."""

    name: str
    folder: Path
    condition: Condition | None
    """The study's condition of this name (None: a name the study does not define)."""
    info: RunInfo
    records: list[EpisodeRecord]
    stored: dict[str, Any]
    """metrics.json as written; its summary fields are cross-checked, never used."""
    log: StepLog | None
    """The bag's content; None without a (readable) bag."""
    bag_error: str | None
    grasp_tolerance: float
    params: Params = field(default_factory=dict)
    """The merged parameters it ran with (its params.yaml; {} without one)."""
    prefix_of: str | None = None
    """The condition whose run's first steps these episodes are (``tissue_study.twin_prefix``);
    ``log`` is that run's bag restricted to them. None: a run of its own."""

    @cached_property
    def improvement(self) -> dict[int, float]:
        """Improvement of each completed episode, by episode index."""
        return {r.index: r.improvement for r in self.records if r.improvement is not None}

    @property
    def completed(self) -> list[EpisodeRecord]:
        return [r for r in self.records if r.improvement is not None]

    @property
    def has_bag(self) -> bool:
        """Whether its records have a bag (a missing source's is an unreadable bag)."""
        return self.prefix_of is not None or (self.folder / BAG_FOLDER).is_dir()


Loaded = dict[str, LoadedCondition]
"""A scenario's loaded conditions, by name."""


def grasp_tolerance(params: Params) -> float:
    """The simulator's grasp_tolerance in the condition's merged params, else its default."""
    value = node_value(params, SIM_NODE, "grasp_tolerance", GRASP_TOLERANCE)
    try:
        return float(value)
    except (TypeError, ValueError):
        return GRASP_TOLERANCE


def load_condition(folder: Path) -> LoadedCondition:
    """OSError, ValueError, KeyError or TypeError for a metrics.json that cannot be used."""
    stored = json.loads((folder / METRICS_FILE).read_text())
    info, records = metrics_from_json(stored)
    source, bag = prefix_of(stored), bag_folder(folder, stored)
    log, error = None, None
    if bag.is_dir():
        try:
            log = StepLog.from_bag(bag)
        except (OSError, AnyReaderError) as err:
            error = f"unreadable bag: {err}"
    elif source is not None:
        error = f"its episodes are {source}'s first steps, and {bag} is missing"
    if log is not None and source is not None:
        # Every frame of the steps (one per step with one frame per observation).
        log = log.restricted({f for r in records for s in r.stamps for f in log.step_frames(s)},
                             {s for r in records for s in r.stamps[:-1]})
    merged = run_params(folder)
    condition = condition_of_run(folder.name, info.method, info.steps, info.num_candidates)
    return LoadedCondition(folder.name, folder, condition, info, records,
                           stored, log, error, grasp_tolerance(merged), merged, source)


def load_or_reason(folder: Path) -> LoadedCondition | str:
    try:
        return load_condition(folder)
    except (OSError, ValueError, KeyError, TypeError) as err:
        return f"{type(err).__name__}: {err}"


Mapper = Callable[[Callable[[Any], Any], Iterable[Any]], Iterable[Any]]
"""``map`` or a process pool's ``map``: how the conditions' folders are loaded (and the
scenarios' plots drawn)."""


def load_scenario(folder: Path, mapper: Mapper = map) -> tuple[dict[str, LoadedCondition],
                                                                dict[str, str]]:
    """A scenario's conditions (study order, then any others by name) and the unreadable ones
    with the reason; ``mapper`` loads the folders (``load_conditions_in_parallel``)."""
    loaded, unreadable = {}, {}
    folders = [p.parent for p in sorted(folder.glob(f"*/{METRICS_FILE}"))] if folder.is_dir() else []
    for path, result in zip(folders, mapper(load_or_reason, folders)):
        if isinstance(result, str):
            unreadable[path.name] = result
        else:
            loaded[path.name] = result
    names = condition_names()
    order = [n for n in names if n in loaded] + sorted(set(loaded) - set(names))
    return {n: loaded[n] for n in order}, unreadable


LOAD_WORKERS = 2
"""Processes that read the bags at most (each condition's bag is read by one; the main job's
machine has 2 cores). The result is the same with any number."""


def load_workers() -> int:
    """``LOAD_WORKERS``, or fewer where the machine has no core to spare: the CPUs this
    process may use less the load average (on a busy machine a second process only adds the
    cost of sending the logs back)."""
    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    try:
        idle = (cpus or 1) - os.getloadavg()[0]
    except (AttributeError, OSError):  # no load average here: assume the machine is busy
        return 1
    return max(1, min(LOAD_WORKERS, int(idle + 0.5)))


@contextmanager
def parallel_mapper(workers: int | None = None) -> Iterator[Mapper]:
    """A ``Mapper`` over ``workers`` forked processes (default ``load_workers()``; plain
    ``map`` for one worker, or where fork is not available)."""
    workers = load_workers() if workers is None else workers
    if workers <= 1 or "fork" not in multiprocessing.get_all_start_methods():
        yield map
        return
    with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("fork")) as pool:
        yield pool.map


def scenarios_of(run_dir: Path, experiment: dict[str, Any]) -> list[str]:
    """Scenarios named by experiment.json or found on disk, in the study's order."""
    found = {p.name for p in run_dir.iterdir()
             if p.is_dir() and any(p.glob(f"*/{METRICS_FILE}"))}
    named = [s for s in experiment.get("scenarios", []) if isinstance(s, str)]
    everything = set(found) | set(named)
    return ([s for s in SCENARIO_ORDER if s in everything]
            + sorted(everything - set(SCENARIO_ORDER)))


def exposures_from_log(records: list[EpisodeRecord], log: StepLog) -> list[list[float]]:
    """Each episode's exposures recomputed from the log's true meshes and target; ValueError
    if the log lacks the target or a recorded stamp. All meshes are scored in one
    ``exposure_batch`` call (a state's exposure does not depend on its batch)."""
    if log.target is None:
        raise ValueError(f"the bag has no {TARGET_TOPIC}")
    for r in records:
        missing = [s for s in r.stamps if s not in log.true]
        if missing:
            raise ValueError(f"episode {r.index}: no {MESH_TRUE_TOPIC} with stamp {missing[0]}")
    stamps = [s for r in records for s in r.stamps]
    if not stamps:
        return [[] for _ in records]
    values = exposure_batch(np.stack([log.true[s] for s in stamps]), log.target).tolist()
    out, start = [], 0
    for r in records:
        out.append(values[start:start + len(r.stamps)])
        start += len(r.stamps)
    return out


def frames_of(cond: LoadedCondition) -> int:
    """Frames per observation the condition ran with (metrics.json; 1 for a run without)."""
    try:
        return int(cond.info.extra.get(FRAMES_KEY, 1))
    except (TypeError, ValueError):
        return 1


def planned_on_only(cond: LoadedCondition) -> LoadedCondition:
    """With more than one frame per observation, the condition with its log restricted to the
    frames its plans were made on (and its final observations' last frames): the estimates a
    step's metrics use. One frame: the condition as it is."""
    if frames_of(cond) == 1 or cond.log is None:
        return cond
    stamps = {s for r in cond.records for s in r.stamps}
    pulled = {s for r in cond.records for s in r.stamps[:-1]}
    return replace(cond, log=cond.log.restricted(stamps, pulled))


NICENESS = 19
"""How much lower than the study the loading process runs."""


def lower_priority(niceness: int = NICENESS, parent: int | None = None) -> None:
    """Run this process (and its autogroup, where the kernel has one) at ``niceness``; with
    ``parent``, end when that process dies (a killed experiment would leave it waiting)."""
    if parent is not None:
        end_with(parent)
    try:
        os.setsid()  # a session of its own: an autogroup of its own
    except OSError:
        pass  # already a session leader
    try:
        Path("/proc/self/autogroup").write_text(f"{niceness}\n")
    except OSError:
        pass  # no autogroup scheduling here: the process's nice is what counts
    os.nice(niceness)


class BackgroundLoader:
    """One low-priority process reading finished conditions' folders; ``close`` when done."""

    def __init__(self, niceness: int = NICENESS) -> None:
        # spawn, not fork: the experiment runs threads (workers, progress bar) when it forks.
        self._pool = ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn"),
                                         initializer=lower_priority,
                                         initargs=(niceness, os.getpid()))
        # Start the process now, from this thread: the pool starts it in the thread of the first
        # submit, and Linux's parent-death signal (``end_with``) follows the *thread* that
        # started it, so an experiment worker thread that submitted first and then ended would
        # end the loader with it.
        self._pool.submit(os.getpid)
        self._futures: dict[Path, Future] = {}

    def submit(self, folder: Path) -> None:
        """Read ``folder`` (a condition's, its runner ended) in the background."""
        self._futures[Path(folder).resolve()] = self._pool.submit(load_or_reason, Path(folder))

    @contextmanager
    def mapper(self, workers: int | None = None) -> Iterator[Mapper]:
        """A ``Mapper`` that serves the folders read in the background and reads the rest
        with ``workers`` processes (``parallel_mapper``)."""
        with parallel_mapper(workers) as fallback:
            def mapped(fn: Callable[[Any], Any], items: Iterable[Any]) -> Iterator[Any]:
                items = list(items)
                futures = self._futures if fn is load_or_reason else {}
                ready = {i: futures[key] for i in items if (key := Path(i).resolve()) in futures}
                missing = [i for i in items if i not in ready]
                rest = dict(zip(missing, fallback(fn, missing)))
                for item in items:
                    yield ready[item].result() if item in ready else rest[item]
            yield mapped

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)
