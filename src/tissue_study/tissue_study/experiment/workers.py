"""The experiment's workers: ``jobs`` threads that take the study's graph runs off one queue,
each keeping its session of nodes (``graphs.session.Session``) across the conditions of a
scenario, and the shared state they report into (``StudyState``: the record, written after
every run, the progress, the first failed write, which stops the study). No rclpy here: the
nodes are processes.
"""
from __future__ import annotations

import os
import threading
import time
from collections.abc import Callable, Hashable
from pathlib import Path
from typing import Any

from tissue_contract.runtime.lifetime import IO_ERROR
from tissue_record.layout import (ELAPSED_KEY, EXIT_CODES_KEY, EXPERIMENT_FILE, METRICS_FILE,
                                  RUNNER_LOG, SESSIONS, STOPPED_KEY)
from tissue_record.params_file import Params

from ..configure import condition_params
from ..graphs.graph import run_graph
from ..graphs.session import Session
from ..outside_nodes import OutsideNodeError, OutsideNodes, describe, outside_params
from ..twin_prefix import write_prefix_condition
from ..record import completed_episodes, first_failure, write_record
from ..shard import Run, run_folder, run_key
from .write_errors import io_line, runner_io_line


class StudyState:
    """What the workers share: the plan's queue, the record, the runs now active, progress."""

    def __init__(self, run_dir: Path, record: dict[str, Any], base: Params, seed: int,
                 episodes: int, queue: list[Run], read_off: dict[Run, list[Run]],
                 done: set[Run], stop: threading.Event,
                 on_finished: Callable[[Path], None] | None,
                 outside: OutsideNodes | None = None,
                 group_of: Callable[[Run], Hashable] | None = None) -> None:
        self.run_dir, self.record, self.base = run_dir, record, base
        self.group_of = group_of
        """Runs of one group share a session (the sensing sweep's sensor settings): a worker
        keeps to its group and starts on one no other worker holds (None: queue order)."""
        self._held: dict[int, Hashable] = {}
        self.outside = outside or OutsideNodes()
        self.seed, self.episodes = seed, episodes
        self.queue, self.read_off, self.done = queue, read_off, done
        self.stop, self.on_finished = stop, on_finished
        self.lock = threading.Lock()
        self.active: dict[str, Path] = {}
        self.finished = sum(completed_episodes(self.folder_of(r)) for r in done)

    def folder_of(self, run: Run) -> Path:
        return run_folder(self.run_dir, run)

    def io_failure(self, line: str) -> None:
        """The first failed write stops the study: later writes would fail the same way."""
        self.record.setdefault(STOPPED_KEY, line)
        self.stop.set()

    def save(self) -> None:
        try:
            write_record(self.run_dir, self.record)
        except OSError as err:
            self.io_failure(io_line(err, self.run_dir / EXPERIMENT_FILE, "the study's record"))

    def next_run(self, slot: int = 0) -> tuple[Run, str, Path] | None:
        """The next graph run to start for worker ``slot`` (marked active), or None once the
        queue is empty or the study is stopping. With ``group_of``: the first run of the
        worker's group, else of a group no other worker holds, else the first."""
        with self.lock:
            if not self.queue or self.stop.is_set():
                return None
            run = self.queue.pop(self._next_index(slot))
            key, folder = run_key(*run), self.folder_of(run)
            self.active[key] = folder
            return run, key, folder

    def _next_index(self, slot: int) -> int:
        if self.group_of is None:
            return 0
        groups = [self.group_of(r) for r in self.queue]
        others = {g for s, g in self._held.items() if s != slot}
        mine = self._held.get(slot)
        index = next((i for i, g in enumerate(groups) if g == mine),
                     next((i for i, g in enumerate(groups) if g not in others), 0))
        self._held[slot] = groups[index]
        return index

    def ended(self, run: Run, key: str, folder: Path, code: int, start: float) -> None:
        """A graph run ended with ``code``: recorded, reported, and its read-off runs written."""
        self._record_end(key, code, start, folder)
        if self.on_finished is not None and (folder / METRICS_FILE).exists():
            self.on_finished(folder)
        with self.lock:
            error = self.record.get("errors", {}).get(key)
        for other in self.read_off[run]:
            if other in self.done:
                continue
            if error is None or (folder / METRICS_FILE).exists():
                self.read_prefix(other, folder, code)
            else:  # nothing to read off: it fails as its source did
                self._record_end(run_key(*other), code, time.monotonic(), self.folder_of(other))
            if error is not None:
                self.failed(run_key(*other), error)

    def refuse(self, run: Run, line: str) -> None:
        """A graph run that is not started (a plugin that failed its pre-flight): it and the
        runs read off it fail with ``line``."""
        with self.lock:
            self.queue.remove(run)
        for other in [run, *self.read_off[run]]:
            key = run_key(*other)
            self.failed(key, line)
            self._record_end(key, -1, time.monotonic(), self.folder_of(other))

    def failed(self, key: str, error: str) -> None:
        """The record's line on why run ``key`` failed."""
        with self.lock:
            self.record.setdefault("errors", {})[key] = error

    def _record_end(self, key: str, code: int, start: float, folder: Path) -> None:
        """A run ended with ``code``: its time and exit code into the record, its episodes into
        the progress (it is no longer active), and the record saved."""
        with self.lock:
            self.record[ELAPSED_KEY][key] = round(time.monotonic() - start, 1)
            self.record[EXIT_CODES_KEY][key] = code
            self.active.pop(key, None)
            self.finished += completed_episodes(folder)
            self.save()

    def read_prefix(self, run: Run, source: Path, code: int) -> None:
        """Write a read-off run's folder from its source's; its exit code is the source's."""
        key, folder, start = run_key(*run), self.folder_of(run), time.monotonic()
        try:
            write_prefix_condition(source, folder, run[1], self.base, run[0], self.seed,
                                   self.episodes)
        except (OSError, ValueError, KeyError, TypeError) as err:
            code = -1
            self.failed(key, f"read off {source.name}: {err!r}")
            if isinstance(err, OSError):
                self.io_failure(io_line(err, folder, f"{key}, read off {source.name}"))
        self._record_end(key, code, start, folder)
        if self.on_finished is not None and code != -1:
            self.on_finished(folder)

    def progress(self) -> tuple[int, str]:
        """Episodes finished so far (the active runs' too) and the active runs' names."""
        with self.lock:
            return (self.finished + sum(completed_episodes(f) for f in self.active.values()),
                    ", ".join(self.active))


def worker_domain(slot: int) -> int:
    """The DDS domain of worker ``slot``: each concurrent graph gets its own so their topics
    never mix, counted from this process's ``ROS_DOMAIN_ID``."""
    return (int(os.environ.get("ROS_DOMAIN_ID", "0")) + slot) % 101


def domains_line(jobs: int) -> str:
    """What the study says at start: the DDS domains it takes (localhost only)."""
    taken = ", ".join(str(worker_domain(slot)) for slot in range(jobs))
    base = os.environ.get("ROS_DOMAIN_ID", "0")
    return (f"DDS domain{'s' if jobs > 1 else ''} {taken} (ROS_DOMAIN_ID={base} plus one per "
            "--jobs worker, modulo 101), localhost only")


class Worker:
    """One of the study's concurrent workers: its own DDS domain, its session of nodes."""

    def __init__(self, state: StudyState, slot: int, fresh_graphs: bool) -> None:
        self.state, self.slot, self.fresh_graphs = state, slot, fresh_graphs
        self.env = {"ROS_DOMAIN_ID": str(worker_domain(slot)),
                    "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
        self.session: Session | None = None
        self.sessions = 0
        self.last_failure: str | None = None
        """What the last run's session knew of why it failed (a node that died)."""

    def run(self) -> None:
        """Take runs off the queue until it is empty or the study stops."""
        try:
            while (taken := self.state.next_run(self.slot)) is not None:
                self._run_one(*taken)
        finally:
            if self.session is not None:
                self.session.close()

    def _run_one(self, run: Run, key: str, folder: Path) -> None:
        state, (scenario, condition) = self.state, run
        start = time.monotonic()
        code = -1  # stays so if the graph could not even start
        try:
            commands = state.outside.commands(condition)
            params = outside_params(condition_params(state.base, scenario, state.seed,
                                                     state.episodes, condition), commands)
            with open(state.run_dir / RUNNER_LOG, "ab") as log:
                code = self._run_graph(params, scenario, folder, log.fileno(), commands)
            if code == IO_ERROR:  # the runner's status for a failed write
                state.io_failure(runner_io_line(state.run_dir / RUNNER_LOG, folder, key))
            elif code != 0:
                line = self._failure_line(commands, folder)
                if line is not None:
                    state.failed(key, line)
        except OutsideNodeError as err:
            state.failed(key, str(err))
        except OSError as err:
            state.failed(key, repr(err))
            state.io_failure(io_line(err, folder, f"{key}'s run folder"))
        except Exception as err:  # noqa: BLE001 - recorded, and the run fails at the end
            state.failed(key, repr(err))
        finally:
            state.ended(run, key, folder, code, start)

    def _failure_line(self, commands: dict[str, str], folder: Path) -> str | None:
        """Why a run failed, where it is known: a node of the session that died, or an outside
        node that never answered (the first failed episode's reason)."""
        if self.last_failure is not None:
            return self.last_failure
        if not commands:
            return None
        reason = first_failure(folder) or "no episode ran"
        who = " and ".join(describe(role, command) for role, command in commands.items())
        return f"{who} never answered: {reason}"

    def _run_graph(self, params: Params, scenario: str, folder: Path, log: int,
                   commands: dict[str, str]) -> int:
        self.last_failure = None
        if self.fresh_graphs:
            return run_graph(params, folder, quiet=True, env=self.env, runner_output=log,
                             stop=self.state.stop, commands=commands)
        if self.session is None or not self.session.serves(params, commands):
            if self.session is not None:
                self.session.close()
                self.session = None
            self.sessions += 1
            self.session = Session(params, self.state.run_dir / SESSIONS /
                                   f"{scenario}-worker{self.slot}-{self.sessions}", self.env,
                                   commands)
        code = self.session.run(params, folder, log, self.state.stop)
        self.last_failure = self.session.failure
        if code != 0:  # a node may be wedged: the next condition starts anew
            self.session.close()
            self.session = None
        return code
