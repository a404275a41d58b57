"""Spreading a study over machines: which of the study's runs shard i of n runs. Plain logic;
nothing from the runner, no rclpy.

A *run* is one (scenario, condition) pair of the study's plan: one graph, one folder
``<scenario>/<condition>/``. ``tissue-experiment --shard i/n`` runs shard i's runs, and
``tissue-report --merge`` (``tissue_study.merge``) puts the n shard folders back together.

Shards are numbered from 1 (``1/3``, ``2/3``, ``3/3``), as batch schedulers number array tasks
(Slurm's ``--array=1-3``, GitLab's ``CI_NODE_INDEX``). Every shard computes the same split from
the same plan and episode count, so n machines given the same arguments and their own i
together run every run exactly once.
"""
from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from .study import Condition, condition_episodes


Run = tuple[str, Condition]
"""(scenario, condition): one graph of the study."""


# Expected cost of a run, for balancing the shards and ordering the workers' queue only
# (relative sizes matter, not seconds), on the 2-core machine in the main job (two workers,
# bags/full-22b's elapsed times): about 2.5 s for a condition's runner and its warm-up in a
# running session (a session's own start, about 4 s per scenario and worker, is shared and
# left out); about 0.031 s per step with the planner's compiled scoring, hardly more at 2,000
# candidates (oracle, one step: 9.1 s at 500, 9.6 s at 2,000 for 200 episodes); each frame
# beyond an observation's first about 0.012 s per step (K = 4: 8 s, K = 16: 25-35 s for 50
# two-step episodes).
RUN_START_S = 2.5
STEP_S = 0.031
CANDIDATE_S = 0.0025 / 1500
FRAME_S = 0.012
"""Each frame beyond the first of an observation (the estimator, the runner, the bag)."""


def run_key(scenario: str, condition: Condition) -> str:
    """A run's key in experiment.json (``elapsed_s``, ``exit_codes``) and its folder, relative
    to the run folder: ``<scenario>/<condition>``."""
    return f"{scenario}/{condition.name}"


def run_folder(run_dir: Path, run: Run) -> Path:
    """The folder of ``run`` in the study's folder ``run_dir``: ``run_dir / run_key(*run)``."""
    return Path(run_dir) / run[0] / run[1].name


@dataclass(frozen=True)
class Shard:
    """Shard ``index`` of ``count`` (1 <= index <= count)."""

    index: int
    count: int

    def __post_init__(self) -> None:
        if self.count < 1:
            raise ValueError(f"the number of shards must be at least 1, not {self.count}")
        if not 1 <= self.index <= self.count:
            raise ValueError(f"shard {self.index} of {self.count}: shards are numbered "
                             f"1 to {self.count}")

    def __str__(self) -> str:
        return f"{self.index}/{self.count}"


def parse_shard(text: str) -> Shard:
    """``"i/n"`` as a Shard; ValueError (saying what is wanted) for anything else."""
    match = re.fullmatch(r"\s*(\d+)\s*/\s*(\d+)\s*", text)
    if match is None:
        raise ValueError(f"{text!r} is not i/n (e.g. 1/4: the first of four shards)")
    return Shard(int(match[1]), int(match[2]))


def expected_cost(condition: Condition, episodes: int) -> float:
    """A run's expected cost in seconds of the 2-core machine under load (for balancing)."""
    step = STEP_S + CANDIDATE_S * condition.num_candidates + FRAME_S * ((condition.frames or 1) - 1)
    return RUN_START_S + condition_episodes(condition, episodes) * condition.steps * step


def assign(plan: Sequence[Run], count: int, episodes: int) -> list[list[int]]:
    """The plan's indices that each of ``count`` shards runs, each list in plan order.

    Longest expected cost first, each run to the shard with the least expected cost so far
    (ties: the lower shard): disjoint, covering, deterministic in (plan, count, episodes); no
    shard's expected cost exceeds the mean over shards by more than the costliest run's.
    """
    if count < 1:
        raise ValueError(f"the number of shards must be at least 1, not {count}")
    costs = [expected_cost(c, episodes) for _, c in plan]
    loads = [0.0] * count
    shards: list[list[int]] = [[] for _ in range(count)]
    for i in sorted(range(len(plan)), key=lambda i: (-costs[i], i)):
        target = min(range(count), key=lambda s: (loads[s], s))
        shards[target].append(i)
        loads[target] += costs[i]
    return [sorted(s) for s in shards]


def shard_plan(plan: Sequence[Run], shard: Shard, episodes: int) -> list[Run]:
    """The runs of ``plan`` that ``shard`` runs, in plan order. ValueError if the plan has
    fewer runs than shards (a shard would run nothing)."""
    if shard.count > len(plan):
        raise ValueError(f"{shard.count} shards for {len(plan)} run(s): at most {len(plan)} "
                         f"shard(s), or a shard would run nothing")
    return [plan[i] for i in assign(plan, shard.count, episodes)[shard.index - 1]]


def shard_record(shard: Shard, runs: Sequence[Run]) -> dict[str, object]:
    """experiment.json's ``SHARD_KEY`` entry for a shard running ``runs``."""
    return {"index": shard.index, "count": shard.count, "runs": [run_key(*r) for r in runs]}
