"""The report's statistics (scipy): means with confidence intervals, t-tests, ratios, RMSE."""
from __future__ import annotations

import math
import warnings
from typing import Any

import numpy as np
from scipy import stats

from ..steplog import StepLog

CONFIDENCE = 0.95
SIGNIFICANCE = 0.05

PAIRED, INDEPENDENT = "paired", "independent"
TEST_NAMES = {
    PAIRED: "paired t-test (scipy.stats.ttest_rel)",
    INDEPENDENT: "independent two-sample t-test, equal variances (scipy.stats.ttest_ind)",
}


def finite(x: Any) -> float | None:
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
    return finite(result.statistic), finite(result.pvalue)


def ratio(a: float | None, b: float | None) -> float | None:
    return a / b if a is not None and b is not None and b > 0 else None


def change(new: float | None, old: float | None) -> float | None:
    """Relative change new/old - 1 (None when old is not positive)."""
    r = ratio(new, old)
    return r - 1.0 if r is not None else None


def rmse(log: StepLog) -> tuple[float | None, int, int]:
    """Mean over observations of the per-vertex RMSE, pairs used, estimates without a true mesh."""
    per_observation = []
    unpaired = 0
    for stamp in sorted(log.estimates):  # sorted: a deterministic summation order
        true = log.true.get(stamp)
        if true is None:
            unpaired += 1
            continue
        error = log.estimates[stamp].astype(np.float64) - true.astype(np.float64)
        per_observation.append(math.sqrt(float((error ** 2).sum(axis=-1).mean())))
    mean = float(np.mean(per_observation)) if per_observation else None
    return mean, len(per_observation), unpaired
