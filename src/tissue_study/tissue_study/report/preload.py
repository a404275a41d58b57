"""Reading the conditions' folders while the study still runs, for the report at its end.

The main job is CPU-bound but not saturated: each worker's graph waits on DDS and on its start-
up now and then. ``BackgroundLoader`` reads each condition's folder as soon as its runner has
ended (``load.load_condition``, the same function the report uses otherwise, so the numbers are
the same) in one process at low priority, which takes little but what the study leaves idle:
nice 19, in a session of its own whose autogroup is niced too (with Linux's autogroup
scheduling, on by default, a process's nice only counts within its session's group, and every
node of the study runs in a session of its own; measured: at plain nice 10 the loader took 72%
of a core from the study). ``mapper`` then hands the report those results and reads any other
folder as ``load.parallel_mapper`` would.
"""
from __future__ import annotations

import multiprocessing
import os
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import Future, ProcessPoolExecutor
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from tissue_contract.launch import end_with

from .load import Mapper, load_or_reason, parallel_mapper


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
        """A ``load.Mapper`` that serves the folders read in the background and reads the rest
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
