"""Every figure's one definition (scipy): means with confidence intervals, t-tests, the oracle
recovery and its interval, the loop's latency per stage, estimation error and calibration.

Latency comes from when each message reached the runner (``StepLog.received``: live, or a bag's
log times) and when it asked for each reset (``EpisodeRecord.reset_ns``). Per completed episode
with stamps ``s0 .. sK``: reset -> first observation ``obs[s0] - reset_ns``; observation ->
estimate ``estimate[s] - obs[s]`` (the estimator node); estimate -> pull ``pull[s] -
estimate[s]`` (the planner node); pull -> next observation ``obs[s(i+1)] - pull[s(i)]`` (the
simulator); episode end -> next reset (the runner's own work between episodes). Every stage
holds a DDS hop to the runner, and a message handled while the runner is busy is stamped late,
so these are upper bounds on each node's share.

Calibration: the share of true vertices inside the 95% ellipse of the covariance published with
the estimate, by the estimator package's own rule (``tissue_estimator.calibration``).
"""
from __future__ import annotations

import math
import warnings
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import stats

from tissue_contract.topics import MESH_ESTIMATE_TOPIC, OBSERVATION_TOPIC, PULL_COMMAND_TOPIC
from tissue_estimator.calibration import inside_ellipse
from tissue_record.bag.steplog import StepLog
from tissue_record.metrics import EpisodeRecord

from .load import LoadedCondition
from .schema import StageLatency, StepAccuracy


CONFIDENCE = 0.95
SIGNIFICANCE = 0.05
JUDGED_FROM_EPISODES = 50
"""Fewest episodes on which the report judges a target or names an estimator to use: below
it a target reads "not judged: n = 10" and the verdict is provisional. At 10 episodes (a
``--quick`` study) a recovery's 95% interval spans tens of points and a paired test detects
only differences of several times the effects the study compares; 50 is the issue's line."""
BOOTSTRAP_RESAMPLES = 2000
BOOTSTRAP_SEED = 0
"""The percentile bootstrap's resampling: fixed, so a run's report is the same every time."""

PAIRED, INDEPENDENT = "paired", "independent"
TEST_NAMES = {
    PAIRED: "paired t-test (scipy.stats.ttest_rel)",
    INDEPENDENT: "independent two-sample t-test, equal variances (scipy.stats.ttest_ind)",
}


def finite_or_none(x: Any) -> float | None:
    """A JSON-safe float: NaN and inf (undefined statistics) become None."""
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def mean_ci(values: np.ndarray) -> tuple[float | None, list[float] | None]:
    """Mean and its two-sided t-distribution confidence interval (None below two values)."""
    if values.size == 0:
        return None, None
    mean = float(values.mean())
    if values.size < 2:
        return mean, None
    sem = values.std(ddof=1) / math.sqrt(values.size)
    half = float(stats.t.ppf(0.5 + CONFIDENCE / 2, values.size - 1) * sem)
    return mean, [mean - half, mean + half]


def paired_arrays(a: dict[int, float], b: dict[int, float]) -> tuple[np.ndarray, np.ndarray]:
    """Values of the episode indices present in both, paired by index."""
    common = sorted(a.keys() & b.keys())
    return (np.array([a[k] for k in common], dtype=np.float64),
            np.array([b[k] for k in common], dtype=np.float64))


def t_test(kind: str, x: np.ndarray, y: np.ndarray) -> tuple[float | None, float | None]:
    """Statistic and p-value of a paired or independent t-test (None: undefined)."""
    if min(x.size, y.size) < 2:
        return None, None
    with warnings.catch_warnings():
        # Identical samples (zero variance) give NaN with a warning; reported as undefined.
        warnings.simplefilter("ignore", RuntimeWarning)
        result = stats.ttest_rel(x, y) if kind == PAIRED else stats.ttest_ind(x, y)
    return finite_or_none(result.statistic), finite_or_none(result.pvalue)


@dataclass(frozen=True)
class RatioInterval:
    """A percentile bootstrap interval of a ratio of means (``ratio_ci``)."""

    interval: list[float] | None
    """None: undefined (see ``undefined``), or too few pairs to resample."""
    undefined: int
    """Resamples whose ratio is undefined (a resample of the denominator's zeros only): with any,
    the percentile interval is undefined too, and shown as such (degenerate)."""


def ratio_ci(x: np.ndarray, y: np.ndarray) -> RatioInterval:
    """Percentile bootstrap CI (scipy.stats.bootstrap, method='percentile', paired) of
    mean(x) / mean(y), resampling the pairs; needs three pairs and a positive mean(y).

    A resample whose mean(y) is zero has no ratio (a short run with many episodes the oracle
    cannot improve): the interval is then reported undefined with the count of such resamples,
    instead of scipy's NaN and its DegenerateDataWarning (whose text names BCa, whatever the
    method)."""
    if x.size < 3 or not y.mean() > 0:
        return RatioInterval(None, 0)

    def statistic(a: np.ndarray, b: np.ndarray, axis: int = -1) -> np.ndarray:
        with np.errstate(divide="ignore", invalid="ignore"):
            return a.mean(axis=axis) / b.mean(axis=axis)

    with warnings.catch_warnings():
        # The NaN interval of undefined resamples warns; counted and reported below instead.
        warnings.simplefilter("ignore", stats.DegenerateDataWarning)
        result = stats.bootstrap((x, y), statistic, paired=True, vectorized=True,
                                 n_resamples=BOOTSTRAP_RESAMPLES, method="percentile",
                                 confidence_level=CONFIDENCE,
                                 random_state=np.random.default_rng(BOOTSTRAP_SEED))
    undefined = int((~np.isfinite(result.bootstrap_distribution)).sum())
    if undefined:
        return RatioInterval(None, undefined)
    low, high = (float(v) for v in result.confidence_interval)
    return RatioInterval([low, high], 0)


def ratio(a: float | None, b: float | None) -> float | None:
    return a / b if a is not None and b is not None and b > 0 else None


@dataclass(frozen=True)
class Recovery:
    """The oracle recovery: a condition's mean improvement over the oracle's, on the episodes
    completed in both (paired by index, so a failed episode changes neither side)."""

    value: float | None
    """None: no common episode, or no oracle improvement to divide by."""
    episodes: int
    """The episodes completed in both."""


def recovery(improvement: dict[int, float], oracle: dict[int, float]) -> Recovery:
    """The one definition of recovery every table shows (``Recovery``); its interval is
    ``recovery_interval``. Improvements by episode index (``LoadedCondition.improvement``)."""
    x, y = paired_arrays(improvement, oracle)
    if not x.size:
        return Recovery(None, 0)
    return Recovery(ratio(float(x.mean()), float(y.mean())), int(x.size))


def recovery_interval(improvement: dict[int, float], oracle: dict[int, float]) -> RatioInterval:
    """``recovery``'s percentile bootstrap interval, resampling the same paired episodes."""
    return ratio_ci(*paired_arrays(improvement, oracle))


def change(new: float | None, old: float | None) -> float | None:
    """Relative change new/old - 1 (None when old is not positive)."""
    r = ratio(new, old)
    return r - 1.0 if r is not None else None


def observation_rmse(estimates: list[np.ndarray], true: list[np.ndarray]) -> list[float]:
    """Per-vertex RMSE of each estimate against its true mesh (float64), all at once: the same
    numbers as one at a time (each row's mean is the same pairwise sum of its 900 values)."""
    if not estimates:
        return []
    error = np.stack(estimates).astype(np.float64) - np.stack(true).astype(np.float64)
    squared = (error ** 2).sum(axis=-1).reshape(len(estimates), -1)
    return [math.sqrt(float(v)) for v in squared.mean(axis=1)]


def rmse(log: StepLog) -> tuple[float | None, int, int]:
    """Mean over observations of the per-vertex RMSE, pairs used, estimates without a true mesh."""
    paired = [s for s in sorted(log.estimates) if s in log.true]  # sorted: a deterministic sum
    unpaired = len(log.estimates) - len(paired)
    per_observation = observation_rmse([log.estimates[s] for s in paired],
                                       [log.true[s] for s in paired])
    mean = float(np.mean(per_observation)) if per_observation else None
    return mean, len(per_observation), unpaired


STAGES = ("reset -> first observation", "observation -> estimate", "estimate -> pull",
          "pull -> next observation", "episode end -> next reset")
"""Stage names, in loop order."""

Received = Mapping[str, Mapping[int, int]]
"""Contract topic -> header stamp -> receive time (ns), as ``StepLog.received``."""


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


def step_accuracy(cond: LoadedCondition) -> list[StepAccuracy]:
    """One entry per observation index of the completed episodes (0 before the first pull);
    [] without a readable bag. Observation k of an episode is ``record.stamps[k]``."""
    log = cond.log
    if log is None:
        return []
    pairs = [(k, stamp) for record in cond.completed for k, stamp in enumerate(record.stamps)
             if stamp in log.estimates and stamp in log.true]
    per_pair = observation_rmse([log.estimates[s] for _, s in pairs], [log.true[s] for _, s in pairs])
    errors: dict[int, list[float]] = {}
    for (k, _), value in zip(pairs, per_pair):
        errors.setdefault(k, []).append(value)
    with_cov = [(k, s) for k, s in pairs if s in log.covariances]
    inside: dict[int, list[int]] = {}
    vertices: dict[int, int] = {}
    if with_cov:
        error = (np.stack([log.estimates[s] for _, s in with_cov]).astype(np.float64)
                 - np.stack([log.true[s] for _, s in with_cov]).astype(np.float64))
        hits = inside_ellipse(error, np.stack([log.covariances[s] for _, s in with_cov]))
        per_observation = hits.reshape(len(with_cov), -1).sum(axis=1)
        for (k, _), count in zip(with_cov, per_observation):
            inside.setdefault(k, []).append(int(count))
            vertices[k] = vertices.get(k, 0) + int(error.shape[1] * error.shape[2])
    out = []
    for k in sorted(errors):
        counts = inside.get(k, [])
        calibration = sum(counts) / vertices[k] if counts else None
        out.append(StepAccuracy(k, len(errors[k]), float(np.mean(errors[k])), len(counts),
                                calibration))
    return out


def pooled_calibration(steps: list[StepAccuracy]) -> float | None:
    """Share inside the 95% ellipse over every observation of ``steps`` with a covariance
    (weighted by the estimates that carry one); None without any."""
    weighted = [(a.calibration, a.with_covariance) for a in steps
                if a.calibration is not None and a.with_covariance]
    total = sum(n for _, n in weighted)
    return sum(c * n for c, n in weighted) / total if total else None
