"""t-tests between loaded conditions, and the comparisons the study asks for: the best
estimator against the paper's MLP, ``gaussian`` and the oracle; fusion on against off; the
planner objective on against off; a clean sensor against a faulty one, and the robust screen
on against off; the planner's default search against the paper's; each with the smallest
difference it could detect."""
from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
from scipy import optimize
from scipy import stats as sps

from ..study import (BEST_METHOD, BEST_TESTED_AGAINST, DEFAULT_OBJECTIVE, STEP_COUNTS,
                     Condition, fault_conditions, fusion_conditions, main_condition,
                     objective_conditions, search_conditions)
from . import stats
from .load import Loaded, LoadedCondition
from .schema import Comparison, DetectableEffect, TestResult


POWER = 0.8
POWER_EPISODES = (200, 1000)
"""Episode counts at which the detectable difference is stated (the main job's, --episodes 1000)."""
BEST, FUSION, OBJECTIVE, FAULTS, SEARCH = ("best estimator", "fusion", "planner objective",
                                           "sensor faults", "planning budget")


def t_test_of(label: str, kind: str, a: LoadedCondition, b: LoadedCondition,
              paper_pvalue: float | None = None) -> TestResult:
    """A paired (by episode index) or independent t-test of a's improvements against b's."""
    if kind == stats.PAIRED:
        x, y = stats.paired_arrays(a.improvement, b.improvement)
        diff = float((x - y).mean()) if x.size else None
        n = int(x.size)
    else:
        x = np.array(list(a.improvement.values()), dtype=np.float64)
        y = np.array(list(b.improvement.values()), dtype=np.float64)
        diff = float(x.mean() - y.mean()) if x.size and y.size else None
        n = int(x.size + y.size)
    statistic, pvalue = stats.t_test(kind, x, y)
    result = TestResult(label, stats.TEST_NAMES[kind], kind, a.name, b.name, n, int(x.size),
                        int(y.size), diff, statistic, pvalue)
    if paper_pvalue is not None:
        return replace(result, paper_pvalue=paper_pvalue)
    return result


def detectable_standardised(n: int, alpha: float = stats.SIGNIFICANCE,
                            power: float = POWER) -> float | None:
    """The standardised effect d (mean difference / SD of the differences) a two-sided paired
    t-test with n pairs detects with the given power: the noncentral t with n - 1 degrees of
    freedom and noncentrality d sqrt(n) exceeds the critical value with that probability."""
    if n < 2:
        return None
    df = n - 1
    crit = float(sps.t.ppf(1 - alpha / 2, df))

    def shortfall(nc: float) -> float:
        # The wrong-sign tail is negligible but NaN in scipy far from the centre: 0 there.
        lower = float(np.nan_to_num(sps.nct.cdf(-crit, df, nc)))
        return float(sps.nct.sf(crit, df, nc)) + lower - power

    # Solved for the noncentrality, which stays small (power 0.8 needs nc < 40 at any df).
    return float(optimize.brentq(shortfall, 1e-9, 40.0, xtol=1e-12)) / math.sqrt(n)


def detectable(sd: float | None) -> list[DetectableEffect]:
    out = []
    for n in POWER_EPISODES:
        d = detectable_standardised(n)
        out.append(DetectableEffect(n, d * sd if d is not None and sd is not None else None))
    return out


def _comparison(group: str, label: str, a: LoadedCondition, b: LoadedCondition) -> Comparison:
    x, y = stats.paired_arrays(a.improvement, b.improvement)
    sd = float(np.std(x - y, ddof=1)) if x.size > 1 else None
    return Comparison(group, t_test_of(label, stats.PAIRED, a, b), sd, detectable(sd))


def comparison_plan() -> list[tuple[str, str, Condition, Condition]]:
    """(group, label, a, b) of every comparison, a minus b."""
    plan = [(BEST, f"{BEST_METHOD} vs {other}, {steps} step", main_condition(BEST_METHOD, steps),
             main_condition(other, steps))
            for steps in STEP_COUNTS for other in BEST_TESTED_AGAINST]
    plan += [(FUSION, f"{on.method} {on.steps} step: fused vs unfused", on, off)
             for on, off in fusion_conditions()]
    plan += [(OBJECTIVE, f"{on.method} {on.steps} step: objective "
              f"{on.objective or DEFAULT_OBJECTIVE} vs {off.objective}", on, off)
             for on, off in objective_conditions()]
    plan += [(FAULTS, f"{a.method} {a.steps} step: {_sensor_label(a)} vs {_sensor_label(b)}",
              a, b) for a, b in fault_conditions()]
    plan += [(SEARCH, f"{larger.method} {larger.steps} step: {larger.num_candidates} candidates x "
              f"{larger.search_samples} samples (the planner's default) vs "
              f"{paper.num_candidates} x {paper.search_samples} (the paper's)", larger, paper)
             for paper, larger in search_conditions()]
    return plan


def _sensor_label(c: Condition) -> str:
    if c.sensor is None:
        return "clean"
    return f"{c.sensor}" + ("" if c.robust is None else f", robust {c.robust}")


def comparisons(conds: Loaded) -> list[Comparison]:
    """The comparisons whose two conditions are both present."""
    return [_comparison(group, label, conds[a.name], conds[b.name])
            for group, label, a, b in comparison_plan() if a.name in conds and b.name in conds]
