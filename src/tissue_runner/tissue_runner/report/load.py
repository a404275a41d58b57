"""Reading a run folder: experiment.json, and per condition its metrics.json, bag and params,
each read once."""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

from rosbags.highlevel import AnyReaderError

from tissue_contract.topics import MESH_TRUE_TOPIC, TARGET_TOPIC
from tissue_model.exposure import exposure
from tissue_model.grasp import GRASP_TOLERANCE

from ..metrics import EpisodeRecord, RunInfo, metrics_from_json
from ..params import SIM, Params, node_value, run_params
from ..steplog import StepLog
from ..study import SCENARIO_ORDER, Condition, condition_named, condition_names

METRICS_FILE = "metrics.json"
BAG_FOLDER = "bag"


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

    @cached_property
    def improvement(self) -> dict[int, float]:
        """Improvement of each completed episode, by episode index."""
        return {r.index: r.improvement for r in self.records if r.improvement is not None}

    @property
    def completed(self) -> list[EpisodeRecord]:
        return [r for r in self.records if r.improvement is not None]

    @property
    def has_bag(self) -> bool:
        return (self.folder / BAG_FOLDER).is_dir()


def read_json(path: Path) -> dict[str, Any]:
    """A JSON object file, {} if missing or not an object."""
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return {}
    return data if isinstance(data, dict) else {}


def grasp_tolerance(params: Params) -> float:
    """The simulator's grasp_tolerance in the condition's merged params, else its default."""
    value = node_value(params, SIM, "grasp_tolerance", GRASP_TOLERANCE)
    try:
        return float(value)
    except (TypeError, ValueError):
        return GRASP_TOLERANCE


def load_condition(folder: Path) -> LoadedCondition:
    """OSError, ValueError, KeyError or TypeError for a metrics.json that cannot be used."""
    stored = json.loads((folder / METRICS_FILE).read_text())
    info, records = metrics_from_json(stored)
    log, error = None, None
    if (folder / BAG_FOLDER).is_dir():
        try:
            log = StepLog.from_bag(folder / BAG_FOLDER)
        except (OSError, AnyReaderError) as err:
            error = f"unreadable bag: {err}"
    merged = run_params(folder)
    return LoadedCondition(folder.name, folder, condition_named(folder.name), info, records,
                           stored, log, error, grasp_tolerance(merged), merged)


def load_scenario(folder: Path) -> tuple[dict[str, LoadedCondition], dict[str, str]]:
    """A scenario's conditions (study order, then any others by name) and the unreadable ones
    with the reason."""
    loaded, unreadable = {}, {}
    for path in sorted(folder.glob(f"*/{METRICS_FILE}")) if folder.is_dir() else []:
        try:
            loaded[path.parent.name] = load_condition(path.parent)
        except (OSError, ValueError, KeyError, TypeError) as err:
            unreadable[path.parent.name] = f"{type(err).__name__}: {err}"
    names = condition_names()
    order = [n for n in names if n in loaded] + sorted(set(loaded) - set(names))
    return {n: loaded[n] for n in order}, unreadable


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
    if the log lacks the target or a recorded stamp."""
    if log.target is None:
        raise ValueError(f"the bag has no {TARGET_TOPIC}")
    out = []
    for r in records:
        missing = [s for s in r.stamps if s not in log.true]
        if missing:
            raise ValueError(f"episode {r.index}: no {MESH_TRUE_TOPIC} with stamp {missing[0]}")
        out.append([exposure(log.true[s], log.target) for s in r.stamps])
    return out
