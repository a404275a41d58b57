"""The leaderboard: every estimator of the run (built-in, plugin or outside node) and every
outside planner, at each step count, from the run's contents alone (no method list here).

A row is a condition in the paper's setting (its method and steps, the study's candidates, no
other setting; or that planned by an outside planner, ``Condition.planner``): its oracle
recovery with a paired bootstrap CI, RMSE, calibration where it publishes a covariance, the
estimator's time per estimate from the bag, missed grasps, and paired t-tests against the
oracle and against the best built-in estimator of that step count (the built-in non-oracle row
with the highest recovery).
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from tissue_estimator.registry import METHODS, is_builtin

from ..study import REFERENCE_METHOD, Condition, main_condition
from . import stats
from .effects import t_test_of
from .load import LoadedCondition
from .schema import OMITTED, BagStats, ConditionSummary, LeaderRow, StepAccuracy


ESTIMATE_STAGE = stats.STAGES[1]
TIMING_FIELDS = ("estimate_ms",)
"""A row's fields measured by the clock (receive times): the same folder gives the same, a
rerun of the same seeds does not."""


def untimed(summary: dict) -> dict:
    """summary.json (as loaded) less every clock-measured field: the run's name, its settings'
    times, the latency blocks and the leaderboard's ``TIMING_FIELDS``; what two runs of the same
    study (resumed, sharded, rerun) agree on."""
    out = {k: v for k, v in summary.items()
           if k not in ("run", "latency", "planning_latency", "settings")}
    out["scenarios"] = {name: {**s, "leaderboard": [
        {k: v for k, v in row.items() if k not in TIMING_FIELDS} for row in s["leaderboard"]]}
        for name, s in summary["scenarios"].items()}
    return out


def kind_of(condition: Condition) -> str:
    """Where the row's method comes from: ``built-in``, ``plugin`` (an installed entry
    point), ``outside node`` (a command of the run), or ``outside planner``."""
    if condition.planner is not None:
        return "outside planner"
    if condition.method not in METHODS:
        return "outside node"
    return "built-in" if is_builtin(condition.method) else "plugin"


def _is_row(condition: Condition | None) -> bool:
    if condition is None:
        return False
    # the paper's setting: the main condition (its candidates too), maybe an outside planner
    return replace(condition, planner=None) == main_condition(condition.method, condition.steps)


def _estimate_ms(cond: LoadedCondition) -> float | None:
    if cond.log is None:
        return None
    samples = stats.stage_samples(cond.completed, cond.log.received)[ESTIMATE_STAGE]
    return float(np.median(samples)) if samples else None


def leaderboard(conds: dict[str, LoadedCondition], per: dict[str, ConditionSummary],
                accuracy: dict[str, list[StepAccuracy]]) -> list[LeaderRow]:
    """The rows, by step count, best recovery first."""
    chosen = {name: c.condition for name, c in conds.items()
              if c.condition is not None and _is_row(c.condition)}
    recovery = {name: per[name].recovery for name in chosen}
    rows = []
    for steps in sorted({c.steps for c in chosen.values()}):
        oracle = conds.get(main_condition(REFERENCE_METHOD, steps).name)
        names = [n for n, c in chosen.items() if c.steps == steps]
        ranked = {n: r for n in names if (r := recovery[n]) is not None}
        builtin = [n for n in ranked if kind_of(chosen[n]) == "built-in"
                   and chosen[n].method != REFERENCE_METHOD]
        best = max(builtin, key=ranked.__getitem__, default=None)
        for name in sorted(names, key=lambda n: (-ranked.get(n, -np.inf), n)):
            cond, summary, condition = conds[name], per[name], chosen[name]
            bag = summary.bag if isinstance(summary.bag, BagStats) else None
            partners = [other for other in (oracle, conds.get(best) if best else None)
                        if other is not None and other.name != name]
            tests = [t_test_of(f"{name} vs {other.name}", stats.PAIRED, cond, other)
                     for other in partners]
            ci = (stats.recovery_interval(cond.improvement, oracle.improvement)
                  if oracle is not None and name != oracle.name
                  else stats.RatioInterval(None, 0))
            rows.append(LeaderRow(
                name, condition.method, condition.planner, kind_of(condition), steps, summary.n,
                summary.recovery, ci.interval,
                summary.rmse, stats.pooled_calibration(accuracy.get(name, [])), _estimate_ms(cond),
                bag.missed_grasps if bag else None, bag.pulls if bag else None, best, tests,
                ci.undefined or OMITTED))
    return rows
