"""A shorter condition read off a longer condition's run: its episodes are the longer one's
first steps. Plain logic and files; no rclpy.

The study's one-step conditions each have a two-step twin, the same in all but the steps
(``study.longer_twin`` says when, and why their first steps are the same episodes). The
experiment runs the twin and writes the one-step condition's folder from it: metrics.json with
each episode record cut to its first ``steps`` pulls and marked ``first_steps_of`` the twin,
and params.yaml as a run of its own would have it. It has no bag of its own: the report reads
the twin's bag, restricted to the steps the records name (``StepLog.restricted``). Measured on
the main job (``bags/full-11``), where both were still run: the 14 one-step conditions' 2,800
episodes equal their twins' first steps, exposure for exposure.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

from tissue_record.layout import BAG_FOLDER, BAG_KEY, METRICS_FILE, PARAMS_FILE, PREFIX_KEY
from tissue_record.metrics import EpisodeRecord, load_metrics, write_metrics
from tissue_record.params_file import Params, write_params

from .configure import condition_params, consistent
from .shard import Run
from .study import Condition, longer_twin


def prefix_record(record: EpisodeRecord, steps: int) -> EpisodeRecord:
    """An episode's record as a run of ``steps`` pulls would have measured it: its exposures
    and stamps before the first pull and after each of the first ``steps``. The shorter
    episode completed if the longer one measured that far (``episode.EpisodeMachine``: an
    episode of S pulls completes with S + 1 exposures; what failed later is not its failure)."""
    if steps < 1:
        raise ValueError(f"an episode needs at least one step, got {steps}")
    reached = len(record.exposures) > steps
    return replace(record, exposures=record.exposures[:steps + 1],
                   stamps=record.stamps[:steps + 1], failed=None if reached else record.failed)


def write_prefix_condition(source: Path, folder: Path, condition: Condition, base: Params,
                           scenario: str, seed: int, episodes: int) -> None:
    """Write ``condition``'s folder (metrics.json, params.yaml) from the run in ``source``, a
    sibling folder of the same scenario whose condition is ``condition`` with more steps.
    ValueError if it is not; OSError, ValueError, KeyError for a source without metrics.json."""
    source, folder = Path(source), Path(folder)
    info, records = load_metrics(source / METRICS_FILE)
    if info.steps <= condition.steps or (info.method, info.num_candidates, info.scenario) != (
            condition.method, condition.num_candidates, scenario):
        raise ValueError(f"{source} ran {info.method}, {info.steps} steps, "
                         f"{info.num_candidates} candidates in {info.scenario}: not a longer "
                         f"run of {condition.name} in {scenario}")
    folder.mkdir(parents=True, exist_ok=True)
    extra: dict[str, Any] = {**info.extra, PREFIX_KEY: source.name,
                             BAG_KEY: f"../{source.name}/{BAG_FOLDER}"}
    write_metrics(folder / METRICS_FILE, replace(info, steps=condition.steps, extra=extra),
                  [prefix_record(r, condition.steps) for r in records])
    params = condition_params(base, scenario, seed, episodes, condition)
    write_params(consistent(params, folder), folder / PARAMS_FILE)


def prefix_of(stored: dict[str, Any]) -> str | None:
    """The condition (folder name) a metrics.json's content is read off, None for a run of
    its own."""
    extra = stored.get("extra")
    name = extra.get(PREFIX_KEY) if isinstance(extra, dict) else None
    return name if isinstance(name, str) else None


def bag_folder(folder: Path, stored: dict[str, Any]) -> Path:
    """The bag a condition folder's records are in, as its metrics.json says (``BAG_KEY``,
    relative to the folder: its own, or, read off another condition, that one's); without
    that, its own ``BAG_FOLDER``."""
    extra = stored.get("extra")
    relative = extra.get(BAG_KEY) if isinstance(extra, dict) else None
    return Path(folder) / (relative if isinstance(relative, str) else BAG_FOLDER)


def split_plan(plan: Sequence[Run]) -> tuple[list[Run], dict[Run, Run]]:
    """The plan's runs that need a graph (plan order), and each other run's source: the run of
    its longer twin (``study.longer_twin``) in the same scenario, which is in the first list."""
    derived: dict[Run, Run] = {}
    for scenario, condition in plan:
        twin = longer_twin(condition, [c for s, c in plan if s == scenario])
        if twin is not None:
            derived[(scenario, condition)] = (scenario, twin)
    return [r for r in plan if r not in derived], derived
