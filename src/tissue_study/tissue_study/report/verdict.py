"""The verdict: per scenario and step count, which estimator to use and how sure that is.

Among the built-in estimators' main conditions (the defaults a user runs, the paper's search),
the one with the highest oracle recovery (the leaderboard's best built-in, with its bootstrap
interval), against the runner-up: the leaderboard's paired t-test of the two and the smallest
difference that test could detect with its episodes; and what the planner's default search
(``study.search_conditions``) adds to the estimator the study runs it with. Every figure is
computed here once (summary.json's ``verdict``); ``verdict_section`` only words it, on
report.md's first screen.
"""
from __future__ import annotations

import numpy as np

from ..study import (STUDY_CANDIDATES, REFERENCE_METHOD, STUDY_SAMPLES, main_condition,
                     search_conditions)
from . import fmt, stats
from .effects import POWER, SEARCH, detectable_standardised
from .load import Loaded
from .schema import (Comparison, ConditionSummary, LeaderRow, RunSummary, SearchGain,
                     TestResult, VerdictRow)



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


def _points(x: float | None) -> str:
    return "n/a" if x is None else f"{100 * x:.1f} points"


def _tied(v: VerdictRow) -> bool:
    """No evidence that the choice beats the runner-up: either will do."""
    return v.runner_up_method is not None and (v.sd_difference == 0
                                               or v.distinguishable is False)


def _use(v: VerdictRow) -> str:
    return f"`{v.method}`" + (f" or `{v.runner_up_method}`" if _tied(v) else "")


def _words(scenario: str, v: VerdictRow) -> str:
    at = f"`{scenario}`, {v.steps} step{'s' if v.steps > 1 else ''}"
    if v.method is None:
        return f"{at}: no verdict, this run lacks the oracle or every built-in estimator."
    paper = fmt.search(v.candidates, v.samples)
    recovery = fmt.pct(v.recovery) + fmt.pct_ci(v.recovery_ci, v.recovery_ci_undefined)
    lead = (f"use {_use(v)}" if v.judged else
            f"provisional (n = {v.n} < {stats.JUDGED_FROM_EPISODES} episodes), {_use(v)}")
    text = (f"{at}: {lead}. `{v.method}` keeps {recovery} of the oracle's improvement at the "
            f"paper's search ({paper}), n = {v.n}")
    if v.runner_up_method is not None and v.sd_difference == 0:
        text += f"; `{v.runner_up_method}` the same on every episode"
    elif v.runner_up_method is not None and v.test is not None:
        seen = "above" if v.distinguishable else "not distinguishable from"
        text += (f"; {seen} `{v.runner_up_method}` ({fmt.pct(v.runner_up_recovery)}; paired "
                 f"p {fmt.p(v.test.pvalue)}; at this n the test detects a difference of "
                 f"{_points(v.detectable_recovery)} of recovery with power {POWER:.0%})")
    g = v.search
    if g is not None:
        text += (f". The planner's default search ({fmt.search(g.candidates, g.samples)}) takes "
                 f"`{g.method}` from {fmt.pct(g.paper_search_recovery)} to "
                 f"{fmt.pct(g.recovery)}{fmt.pct_ci(g.recovery_ci, g.recovery_ci_undefined)} "
                 f"of the same oracle ({v.candidates} candidates; paired p "
                 f"{fmt.p(g.test.pvalue if g.test else None)}); {fmt.pct(g.same_budget_recovery)} "
                 f"of an oracle with its {g.candidates:,} candidates")
    return text + "."


def verdict_section(summary: RunSummary) -> list[str]:
    """The verdict in words and a small table, for report.md's first screen."""
    lines = ["## Verdict", "",
             "Per scenario and step count: the built-in estimator with the highest oracle "
             "recovery among the main conditions (the defaults a user runs), its paired "
             f"percentile bootstrap {fmt.pct(stats.CONFIDENCE, 0)} interval, the runner-up "
             "with the paired t-test of the two, and what the planner's default search adds. "
             "Details: Targets, and each scenario's Leaderboard and Comparisons below.", ""]
    rows = []
    for scenario, s in summary.scenarios.items():
        for v in s.verdict:
            lines.append(f"- {_words(scenario, v)}")
            if v.method is None:
                continue
            g = v.search
            rows.append([f"`{scenario}`", str(v.steps), str(v.n),
                         _use(v) + ("" if v.judged else " (provisional)"),
                         fmt.pct(v.recovery) + fmt.pct_ci(v.recovery_ci, v.recovery_ci_undefined),
                         f"`{v.runner_up_method}` {fmt.pct(v.runner_up_recovery)}"
                         if v.runner_up_method else "n/a",
                         fmt.p(v.test.pvalue) if v.test else "n/a",
                         "n/a (identical)" if v.sd_difference == 0
                         else _points(v.detectable_recovery),
                         f"`{g.method}` {fmt.pct(g.recovery)}" if g else "n/a"])
    if not rows:
        return lines + ["", "No scenario with the oracle and a built-in estimator.", ""]
    paper = fmt.search(STUDY_CANDIDATES, STUDY_SAMPLES)
    search = next((v.search for s in summary.scenarios.values() for v in s.verdict if v.search),
                  None)
    default = fmt.search(search.candidates, search.samples) if search else "default search"
    return lines + [""] + fmt.table(
        ["scenario", "steps", "n", "use", f"recovery at {paper} [95% CI]", "runner-up", "p",
         "detectable", f"at {default}"], rows)
