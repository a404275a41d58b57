"""The comparisons the study asks for, computed once: t-tests between loaded conditions, the
study's tests, the paired comparisons (the best estimator against the paper's MLP, ``gaussian``
and the oracle; fusion, the planner objective, sensor faults and the planning budget on against
off) with the smallest difference each could detect, the frames-per-observation rows, and the
verdict (per step count, which built-in estimator to use and how sure that is).
"""
from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
from scipy import optimize
from scipy import stats as sps

from ..study import (BEST_METHOD, BEST_TESTED_AGAINST, BUDGETS, DEFAULT_OBJECTIVE, METHOD_ORDER,
                     ORACLE_BASELINE, PAPER_METHOD, PAPER_TESTED_AGAINST, REFERENCE_METHOD,
                     STEP_COUNTS, STUDY_CANDIDATES, STUDY_SAMPLES, Condition, budget_conditions,
                     fault_conditions, frame_conditions, fusion_conditions, main_condition,
                     objective_conditions, same_budget_oracle, search_conditions)
from . import stats
from .load import Loaded, LoadedCondition, frames_of
from .paper import PAPER
from .schema import (Comparison, ConditionSummary, DetectableEffect, FramesRow, LeaderRow,
                     SearchGain, StepAccuracy, TestResult, VerdictRow)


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


def study_tests(conds: Loaded) -> list[TestResult]:
    """The study's tests, for the conditions present."""
    plan: list[tuple[str, str, Condition, Condition, float | None]] = []
    for steps in STEP_COUNTS:
        for other in PAPER_TESTED_AGAINST:
            plan.append((f"{PAPER_METHOD} vs {other}, {steps} step", stats.PAIRED,
                         main_condition(PAPER_METHOD, steps), main_condition(other, steps), None))
    for method in METHOD_ORDER:
        plan.append((f"{method}: 2 steps vs 1 step", stats.PAIRED, main_condition(method, 2),
                     main_condition(method, 1), None))
    top = budget_conditions()[-1]
    paper_p = PAPER["oracle_analysis"]["ttest_ind_pvalue_200_vs_2000"]
    label = f"oracle {max(BUDGETS)} vs {STUDY_CANDIDATES} candidates"
    plan.append((label, stats.INDEPENDENT, top, ORACLE_BASELINE, paper_p))
    # The budget conditions run the same episodes, so the paired test is the sharper one.
    plan.append((f"{label} (paired)", stats.PAIRED, top, ORACLE_BASELINE, None))
    return [t_test_of(label, kind, conds[a.name], conds[b.name], p)
            for label, kind, a, b, p in plan if a.name in conds and b.name in conds]


def first_frame_rmse(cond: LoadedCondition) -> float | None:
    """RMSE of each observation's first frame's estimate (completed episodes), from the bag:
    ``stats.observation_rmse`` averaged over the observations, as every RMSE of the report."""
    log = cond.log
    if log is None:
        return None
    pairs = [(frames[0], stamp) for r in cond.completed for stamp in r.stamps
             if (frames := log.step_frames(stamp)) and frames[0] in log.estimates
             and stamp in log.true]
    per_observation = stats.observation_rmse([log.estimates[f] for f, _ in pairs],
                                             [log.true[s] for _, s in pairs])
    return float(np.mean(per_observation)) if per_observation else None


def frame_rows(conds: dict[str, LoadedCondition], per: dict[str, ConditionSummary],
               accuracy: dict[str, list[StepAccuracy]]) -> list[FramesRow]:
    """Frames per observation (the estimator filters K frames of each state): a row per step
    count and K of the conditions present, with its oracle recovery (the one-frame oracle's), the
    RMSE and calibration of the estimates planned on (each observation's last frame) and of the
    first frames, and a paired t-test against the one-frame condition."""
    pairs = frame_conditions()
    rows = []
    for base in dict.fromkeys(a for a, _ in pairs):
        chain: list[Condition] = [base] + [b for a, b in pairs if a == base]
        if not any(c.name in conds for c in chain[1:]):
            continue
        for c in chain:
            cond = conds.get(c.name)
            if cond is None:
                continue
            one = conds.get(base.name)
            test = (t_test_of(f"{c.name} vs {base.name}", stats.PAIRED, cond, one)
                    if one is not None and c != base else None)
            rows.append(FramesRow(
                c.name, c.steps, frames_of(cond), per[c.name].n, per[c.name].recovery,
                per[c.name].rmse, first_frame_rmse(cond),
                stats.pooled_calibration(accuracy.get(c.name, [])), test,
                None if one is None or c == base else _same_episodes(one, cond, conds, c)))
    return rows


def _same_episodes(one: LoadedCondition, cond: LoadedCondition,
                   conds: dict[str, LoadedCondition], condition: Condition) -> float | None:
    """The one-frame condition's recovery on the episodes ``cond`` ran (it may run only the
    study's first ones), against the same oracle episodes."""
    oracle = conds.get(same_budget_oracle(condition).name)
    if oracle is None:
        return None
    ran = {k: v for k, v in one.improvement.items() if k in cond.improvement}
    return stats.recovery(ran, oracle.improvement).value


def _candidates(board: list[LeaderRow], steps: int) -> list[LeaderRow]:
    """The built-in non-oracle rows at that step count, best recovery first (the board's order)."""
    return [r for r in board if r.steps == steps and r.kind == "built-in"
            and r.method != REFERENCE_METHOD and r.recovery is not None]


def _search_gain(conds: Loaded, per: dict[str, ConditionSummary],
                 comparisons: list[Comparison], steps: int) -> SearchGain | None:
    pair = next(((paper, larger) for paper, larger in search_conditions()
                 if paper.steps == steps), None)
    oracle = conds.get(main_condition(REFERENCE_METHOD, steps).name)
    if pair is None or pair[1].name not in conds or oracle is None:
        return None
    paper, larger = pair
    ci = stats.recovery_interval(conds[larger.name].improvement, oracle.improvement)
    test = next((c.test for c in comparisons if c.group == SEARCH
                 and c.test.a == larger.name and c.test.b == paper.name), None)
    main = per.get(paper.name)
    return SearchGain(larger.name, larger.method, larger.num_candidates, larger.search_samples,
                      per[larger.name].recovery_paper_oracle, ci.interval, ci.undefined,
                      per[larger.name].recovery, main.recovery if main else None, test)


def _row(conds: Loaded, per: dict[str, ConditionSummary], board: list[LeaderRow],
         comparisons: list[Comparison], steps: int) -> VerdictRow:
    ranked = _candidates(board, steps)
    # the leaderboard's best built-in (the one its tests compare against), then the next best
    best = next((r for r in ranked if r.condition == r.best_builtin), None)
    second = next((r for r in ranked if r is not best), None)
    oracle = conds.get(main_condition(REFERENCE_METHOD, steps).name)
    search = _search_gain(conds, per, comparisons, steps)
    if best is None or oracle is None:
        return VerdictRow(steps, STUDY_CANDIDATES, STUDY_SAMPLES, 0, False, None, None, None,
                          None, 0, None, None, None, None, None, None, None, None, search)
    # the leaderboard's interval (its count of undefined resamples omitted where there are none)
    undefined = best.recovery_ci_undefined if isinstance(best.recovery_ci_undefined, int) else 0
    test: TestResult | None = None
    sd = detectable = detectable_share = None
    if second is not None:
        # The leaderboard tests each row against the best: second minus best, turned around.
        t = next((t for t in second.tests if t.b == best.condition), None)
        if t is not None:
            test = TestResult(f"{best.condition} vs {second.condition}", t.test, t.kind,
                              best.condition, second.condition, t.n, t.n_b, t.n_a,
                              None if t.mean_difference is None else -t.mean_difference,
                              None if t.statistic is None else -t.statistic, t.pvalue)
        x, y = stats.paired_arrays(conds[best.condition].improvement,
                                   conds[second.condition].improvement)
        if x.size > 1:
            sd = float(np.std(x - y, ddof=1))
            d = detectable_standardised(int(x.size))
            detectable = d * sd if d is not None else None
            detectable_share = stats.ratio(detectable, per[oracle.name].mean_improvement)
    n = int(stats.paired_arrays(conds[best.condition].improvement, oracle.improvement)[0].size)
    return VerdictRow(
        steps, STUDY_CANDIDATES, STUDY_SAMPLES, n, n >= stats.JUDGED_FROM_EPISODES,
        best.condition, best.method, best.recovery, best.recovery_ci, undefined,
        second.condition if second else None, second.method if second else None,
        second.recovery if second else None, test, sd, detectable, detectable_share,
        None if test is None or test.pvalue is None else test.pvalue < stats.SIGNIFICANCE,
        search)


def verdict(conds: Loaded, per: dict[str, ConditionSummary], board: list[LeaderRow],
            comparisons: list[Comparison], step_counts: tuple[int, ...]) -> list[VerdictRow]:
    """One row per step count (the scenario's leaderboard and comparisons, computed already)."""
    return [_row(conds, per, board, comparisons, steps) for steps in step_counts]
