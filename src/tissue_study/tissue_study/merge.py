"""Shard folders (``tissue-experiment --shard i/n``) merged into one run folder, which the
report then reads like any other. No rclpy.

The shards must be one study's complete set: the same seed, episodes, scenarios, condition plan
and graph parameters (experiment.json's ``params_sha256``), the same shard count, every shard
from 1 to n once, and every run of the plan in exactly one shard. Anything else is a
``MergeError`` naming the folders and what differs; nothing is written then.

The merged folder holds each run's ``<scenario>/<condition>/`` (files hard-linked where the
file system allows, copied otherwise, so the shard folders may be deleted afterwards), each
shard's ``runner.log`` as ``runner-shard<i>.log`` and its ``sessions/`` logs under
``sessions/shard<i>/``, and an experiment.json with the study's
settings, every run's elapsed time and exit code, the runs read off a longer twin's first
steps (``prefix.PREFIX_KEY``; each shard writes them beside their twin), and per shard its
machine, start, elapsed time and runs (``shard.MERGED_KEY``).
"""
from __future__ import annotations

import json
import os
import shutil
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tissue_record.layout import (EXPERIMENT_FILE, MERGED_KEY, PREFIX_KEY, RUNNER_LOG, SESSIONS,
                                  SHARD_KEY, read_json)

STUDY_KEYS = ("seed", "episodes", "scenarios", "conditions", "params_sha256")
"""What every shard of one study has alike in its experiment.json."""


class MergeError(ValueError):
    """Shard folders that are not one study's complete set of shards."""


@dataclass(frozen=True)
class ShardFolder:
    """A shard's folder and its experiment.json."""

    folder: Path
    record: dict[str, Any]

    @property
    def index(self) -> int:
        return int(self.record[SHARD_KEY]["index"])

    @property
    def count(self) -> int:
        return int(self.record[SHARD_KEY]["count"])

    @property
    def runs(self) -> list[str]:
        return list(self.record[SHARD_KEY]["runs"])

    def __str__(self) -> str:
        return f"shard {self.index}/{self.count} ({self.folder})"


def read_shard(folder: Path) -> ShardFolder:
    """A shard folder; MergeError if it has no experiment.json or that records no shard."""
    folder = Path(folder)
    if not (folder / EXPERIMENT_FILE).is_file():
        raise MergeError(f"{folder}: no {EXPERIMENT_FILE} (not a tissue-experiment run "
                         f"folder, or one interrupted before its end)")
    record = read_json(folder / EXPERIMENT_FILE)
    entry = record.get(SHARD_KEY)
    if not (isinstance(entry, dict) and isinstance(entry.get("index"), int)
            and isinstance(entry.get("count"), int) and isinstance(entry.get("runs"), list)):
        raise MergeError(f"{folder}: its {EXPERIMENT_FILE} records no shard (run with "
                         f"tissue-experiment --shard i/n)")
    return ShardFolder(folder, record)


def planned_runs(record: dict[str, Any]) -> list[str]:
    """The study's full plan of run keys (``<scenario>/<condition>``), in plan order."""
    named = record.get("conditions")
    named = named if isinstance(named, dict) else {}
    return [f"{s}/{c}" for s in record.get("scenarios") or [] for c in named.get(s, [])]


def check_shards(shards: Sequence[ShardFolder]) -> None:
    """MergeError unless the shards are one study's complete set, each run in one shard."""
    if not shards:
        raise MergeError("no shard folder given")
    first = shards[0]
    for other in shards[1:]:
        for key in STUDY_KEYS:
            if other.record.get(key) != first.record.get(key):
                raise MergeError(f"the shards are not one study: {key} is "
                                 f"{first.record.get(key)!r} in {first.folder} but "
                                 f"{other.record.get(key)!r} in {other.folder}")
        if other.count != first.count:
            raise MergeError(f"{first} and {other}: different numbers of shards")
    by_index: dict[int, ShardFolder] = {}
    for s in shards:
        if s.index in by_index:
            raise MergeError(f"{by_index[s.index].folder} and {s.folder} are both shard "
                             f"{s.index}/{s.count}")
        by_index[s.index] = s
    missing = [i for i in range(1, first.count + 1) if i not in by_index]
    if missing:
        raise MergeError(f"shard(s) {', '.join(f'{i}/{first.count}' for i in missing)} missing: "
                         f"give all {first.count} shard folders")
    plan = planned_runs(first.record)
    owner: dict[str, ShardFolder] = {}
    for s in shards:
        for run in s.runs:
            if run in owner:
                raise MergeError(f"{run} is in {owner[run]} and in {s}")
            if run not in plan:
                raise MergeError(f"{s} ran {run}, which is not in the study's plan")
            owner[run] = s
    unrun = [r for r in plan if r not in owner]
    if unrun:
        raise MergeError(f"no shard ran {', '.join(unrun)} (shards split by different "
                         f"versions of tissue-experiment?)")


def merged_record(shards: Sequence[ShardFolder]) -> dict[str, Any]:
    """The merged experiment.json of checked shards (``check_shards``)."""
    shards = sorted(shards, key=lambda s: s.index)
    first = shards[0].record
    plan = planned_runs(first)
    record: dict[str, Any] = {key: first.get(key) for key in STUDY_KEYS}
    for key in ("elapsed_s", "exit_codes"):
        values = {k: v for s in shards for k, v in (s.record.get(key) or {}).items()}
        record[key] = {run: values[run] for run in plan if run in values}
    for key in ("errors", PREFIX_KEY):  # per run, where any shard has some
        values = {k: v for s in shards for k, v in (s.record.get(key) or {}).items()}
        if values:
            record[key] = values
    machines = [s.record.get("machine") for s in shards]
    record["machine"] = "; ".join(dict.fromkeys(str(m) for m in machines if m))
    started = [s.record["started"] for s in shards if isinstance(s.record.get("started"), str)]
    record["started"] = min(started) if started else None
    for key in ("jobs", "graphs"):  # how the shards ran, where they all ran alike
        alike = {s.record.get(key) for s in shards}
        record[key] = alike.pop() if len(alike) == 1 else None
    elapsed = [e for s in shards if isinstance(e := s.record.get("total_elapsed_s"), (int, float))]
    record["total_elapsed_s"] = round(sum(elapsed), 1) if len(elapsed) == len(shards) else None
    record["planned"] = len(plan)
    record[MERGED_KEY] = [{"index": s.index, "count": s.count, "folder": s.folder.name,
                           "machine": s.record.get("machine"), "started": s.record.get("started"),
                           "total_elapsed_s": s.record.get("total_elapsed_s"),
                           "jobs": s.record.get("jobs"), "graphs": s.record.get("graphs"),
                           "runs": s.runs} for s in shards]
    return record


def _link_or_copy(src: str, dst: str) -> str:
    try:
        os.link(src, dst)
    except OSError:  # another file system, or links not allowed: a copy
        shutil.copy2(src, dst)
    return dst


def merge_shards(folders: Sequence[Path], output: Path) -> dict[str, Any]:
    """Check the shard folders, put their runs and logs into ``output`` (new or empty) and
    write its experiment.json; returns that record. MergeError before anything is written."""
    output = Path(output)
    shards = [read_shard(f) for f in folders]
    check_shards(shards)
    if output.exists() and (not output.is_dir() or any(output.iterdir())):
        raise MergeError(f"{output} exists and is not an empty folder")
    output.mkdir(parents=True, exist_ok=True)
    for s in shards:
        for run in s.runs:
            if (s.folder / run).is_dir():  # a run whose graph never started has no folder
                shutil.copytree(s.folder / run, output / run, copy_function=_link_or_copy)
        if (s.folder / RUNNER_LOG).is_file():
            _link_or_copy(str(s.folder / RUNNER_LOG), str(output / f"runner-shard{s.index}.log"))
        if (s.folder / SESSIONS).is_dir():  # every shard names its sessions alike
            shutil.copytree(s.folder / SESSIONS, output / SESSIONS / f"shard{s.index}",
                            copy_function=_link_or_copy)
    record = merged_record(shards)
    (output / EXPERIMENT_FILE).write_text(json.dumps(record, indent=1))
    return record
