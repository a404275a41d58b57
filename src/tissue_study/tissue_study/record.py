"""Resuming a study (``tissue-experiment --resume RUN``): the settings a run folder records,
which of its runs are done, and the experiment record, rewritten as the study goes. No rclpy.

``experiment.json`` is written when a study starts and again after every run (atomically: a
new file, then a rename), so a study stopped in any way (Ctrl-C, SIGKILL, a full disk, a
reboot) leaves its settings and the runs it finished. A resumed study runs only what the folder
lacks, with the settings it recorded:

- a run through a graph is done when its ``metrics.json`` holds every episode and its bag reads
  back (closed, with ``metadata.yaml``); one cut short is run again from scratch (its folder
  removed first), since that is exact: the same seed gives the same episodes from the start;
- a run read off a longer twin's first steps (``prefix``) is done when its ``metrics.json``
  holds every episode; otherwise it is written again once its twin is done.

The resumed record keeps the done runs' exit codes (a run that finished after the record was
last written gets its runner's, from its metrics) and elapsed times, and lists each resumption
under ``resumed`` (when it started, the runs it ran, its jobs).
"""
from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from tissue_record.layout import BAG_FOLDER, EXPERIMENT_FILE, METADATA, METRICS_FILE, SETTINGS_KEY
from tissue_record.metrics import load_metrics
from tissue_runner.loop import exit_status


@dataclass(frozen=True)
class StudySettings:
    """Everything that decides a study's numbers, as ``tissue-experiment`` was given it."""

    episodes: int
    seed: int
    scenarios: list[str]
    conditions: list[str] | None
    """The conditions chosen with ``--conditions``; None: the study's every condition."""
    params: dict[str, Any]
    """The graph parameters the study started from (the content, not the file's path)."""
    fresh_graphs: bool
    prefixes: bool
    """Whether one-step conditions are read off their two-step twins."""
    shard: str | None
    """``I/N`` for one shard of the study, else None."""
    estimators: list[str] | None = None
    """The estimators chosen with ``--estimators``; None: every registered one."""
    outside: dict[str, Any] | None = None
    """The outside nodes (``outside.OutsideNodes.as_dict``); None: none."""

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_record(cls, record: dict[str, Any], source: Path) -> StudySettings:
        """The settings of an experiment record; ValueError naming what is wrong."""
        stored = record.get(SETTINGS_KEY)
        if not isinstance(stored, dict):
            raise ValueError(f"{source} records no settings (made before --resume existed, or "
                             "by another tool): it cannot be resumed")
        try:
            return cls(**stored)
        except TypeError as err:
            raise ValueError(f"{source}: unreadable settings: {err}") from None


def write_record(run_dir: Path, record: dict[str, Any]) -> None:
    """Write experiment.json atomically: a reader never sees half a file. OSError as it comes."""
    path = Path(run_dir) / EXPERIMENT_FILE
    partial = path.with_name(path.name + ".tmp")
    partial.write_text(json.dumps(record, indent=1))
    os.replace(partial, path)


def read_record(run_dir: Path) -> dict[str, Any]:
    """A run folder's experiment.json; ValueError if it has none or it does not parse."""
    path = Path(run_dir) / EXPERIMENT_FILE
    try:
        record = json.loads(path.read_text())
    except FileNotFoundError:
        raise ValueError(f"{run_dir} has no {EXPERIMENT_FILE}: not a tissue-experiment run") from None
    except (OSError, ValueError) as err:
        raise ValueError(f"{path}: unreadable: {err}") from None
    if not isinstance(record, dict):
        raise ValueError(f"{path}: not an experiment record")
    return record


def why_not_done(folder: Path, episodes: int, with_bag: bool) -> str | None:
    """Why the run in ``folder`` is not done (None: it is): too few episodes in its metrics, or
    (``with_bag``) a bag that does not read back."""
    try:
        records = _episode_records(folder)
    except FileNotFoundError:
        return "not run"
    except (OSError, ValueError, KeyError, TypeError) as err:
        return f"unreadable {METRICS_FILE}: {err}"
    if len(records) < episodes:
        return f"{len(records)} of {episodes} episodes"
    if with_bag:
        return _bag_problem(folder / BAG_FOLDER)
    return None


def recorded_status(folder: Path) -> int:
    """The exit status the runner of a done run had (``loop.exit_status`` of its metrics): for
    a run that finished after the study last wrote its record (it was killed in between)."""
    return exit_status(*load_metrics(folder / METRICS_FILE))


def _bag_problem(bag: Path) -> str | None:
    from rosbags.highlevel import AnyReader

    if not (bag / METADATA).is_file():
        return "its bag was not closed"
    try:
        with AnyReader([bag]) as reader:
            if not reader.message_count:
                return "its bag holds no messages"
    except Exception as err:  # noqa: BLE001 - any reader error means: not readable
        return f"its bag does not read back: {err}"
    return None


def completed_episodes(folder: Path) -> int:
    """Episodes the run folder's metrics.json holds so far (0 without one)."""
    try:
        return len(_episode_records(folder))
    except (OSError, ValueError, KeyError):
        return 0


def first_failure(folder: Path) -> str | None:
    """The first failed episode's reason in the run folder's metrics.json (None: none, or no
    readable file)."""
    try:
        return next((str(r["failed"]) for r in _episode_records(folder) if r.get("failed")),
                    None)
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return None


def _episode_records(folder: Path) -> list[Any]:
    """The episode records of the run folder's metrics.json as stored; OSError, ValueError,
    KeyError or TypeError as they come."""
    return json.loads((folder / METRICS_FILE).read_text())["episode_records"]
