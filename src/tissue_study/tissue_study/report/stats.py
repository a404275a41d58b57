"""The report's statistics (scipy): means with confidence intervals, t-tests, ratios, RMSE."""
from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import stats

from tissue_record.bag.steplog import StepLog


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
