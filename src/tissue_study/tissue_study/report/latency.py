"""The loop's latency per stage, from when each message reached the runner. No ROS.

The receive times are the runner's clock as each message arrived (``StepLog.received``: live,
or a bag's log times), and ``EpisodeRecord.reset_ns`` is when it asked for each reset. Per
completed episode with stamps ``s0 .. sK``:

- reset -> first observation: ``obs[s0] - reset_ns`` (reset service, simulator reset, publish);
- observation -> estimate: ``estimate[s] - obs[s]`` (the estimator node);
- estimate -> pull: ``pull[s] - estimate[s]`` (the planner node);
- pull -> next observation: ``obs[s(i+1)] - pull[s(i)]`` (the simulator applying the pull);
- episode end -> next reset: the next episode's ``reset_ns`` minus the last arrival of this
  one (the runner's own work between episodes: checkpoint, metrics.json, its waiting).

Every stage also holds a DDS hop to the runner, and a message handled while the runner is busy
is stamped late, so these are upper bounds on each node's share.
"""
from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import numpy as np

from tissue_contract.topics import MESH_ESTIMATE_TOPIC, OBSERVATION_TOPIC, PULL_COMMAND_TOPIC
from tissue_record.metrics import EpisodeRecord


STAGES = ("reset -> first observation", "observation -> estimate", "estimate -> pull",
          "pull -> next observation", "episode end -> next reset")
"""Stage names, in loop order."""

Received = Mapping[str, Mapping[int, int]]
"""Contract topic -> header stamp -> receive time (ns), as ``StepLog.received``."""


@dataclass(frozen=True)
class StageLatency:
    """One stage's latency over a run (milliseconds); None where it has no samples."""

    stage: str
    n: int
    p50_ms: float | None
    p90_ms: float | None
    p99_ms: float | None


def stage_samples(records: Iterable[EpisodeRecord], received: Received) -> dict[str, list[float]]:
    """Each stage's latencies (ms) over the completed episodes, in episode order. A message
    that never arrived (or arrived without a receive time) leaves its stage out."""
    obs = received.get(OBSERVATION_TOPIC, {})
    est = received.get(MESH_ESTIMATE_TOPIC, {})
    pull = received.get(PULL_COMMAND_TOPIC, {})
    samples: dict[str, list[float]] = {stage: [] for stage in STAGES}

    def add(stage: str, later: int | None, earlier: int | None) -> None:
        if later is not None and earlier is not None:
            samples[stage].append((later - earlier) / 1e6)

    previous_end: int | None = None
    for record in records:
        if record.failed is not None or not record.stamps:
            previous_end = None
            continue
        stamps = record.stamps
        add(STAGES[4], record.reset_ns, previous_end)
        add(STAGES[0], obs.get(stamps[0]), record.reset_ns)
        for stamp in stamps:
            add(STAGES[1], est.get(stamp), obs.get(stamp))
            add(STAGES[2], pull.get(stamp), est.get(stamp))
        for stamp, following in zip(stamps, stamps[1:]):
            add(STAGES[3], obs.get(following), pull.get(stamp))
        arrivals = [t.get(s) for t in (obs, est, pull) for s in stamps]
        previous_end = max((a for a in arrivals if a is not None), default=None)
    return samples


PLANNING_STAGE = STAGES[2]
"""The planner node's stage, which ``BudgetLatency`` splits by the planning budget."""


@dataclass(frozen=True)
class BudgetLatency:
    """The planner node's estimate -> pull at one planning budget (candidates x samples, top_k
    = samples) on one estimator's estimates, pooled over its conditions with that budget."""

    method: str
    candidates: int
    samples: int
    conditions: list[str]
    latency: StageLatency


def summarise_stage(stage: str, samples: Iterable[float]) -> StageLatency:
    """p50 / p90 / p99 of one stage's samples (ms)."""
    values = np.asarray(list(samples), dtype=np.float64)
    if values.size == 0:
        return StageLatency(stage, 0, None, None, None)
    p50, p90, p99 = (float(v) for v in np.percentile(values, [50, 90, 99]))
    return StageLatency(stage, int(values.size), p50, p90, p99)


def summarise_stages(samples: Mapping[str, list[float]]) -> list[StageLatency]:
    """p50 / p90 / p99 of every stage in ``STAGES`` order."""
    return [summarise_stage(stage, samples.get(stage, [])) for stage in STAGES]


def merge_samples(parts: Iterable[Mapping[str, list[float]]]) -> dict[str, list[float]]:
    """Several runs' samples pooled stage by stage."""
    pooled: dict[str, list[float]] = {stage: [] for stage in STAGES}
    for part in parts:
        for stage in STAGES:
            pooled[stage].extend(part.get(stage, []))
    return pooled
