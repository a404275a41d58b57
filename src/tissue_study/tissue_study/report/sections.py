"""report.md's sections beyond the scenario's results: the verdict, the targets, the
leaderboard, oracle recovery of every condition, accuracy and calibration per observation,
missed grasps, the paired comparisons with the difference each could detect, and the frames per
observation. Each words figures computed already (summary.json); none computes one."""
from __future__ import annotations

from ..study import (FRAME_COUNTS, REFERENCE_METHOD, STUDY_CANDIDATES, STUDY_SAMPLES,
                     condition_named, main_condition)
from . import fmt, stats
from .effects import FAULTS, FUSION, POWER, POWER_EPISODES, SEARCH
from .schema import BagStats, LeaderRow, RunSummary, ScenarioSummary, TargetResult, VerdictRow


PAPER_SEARCH = fmt.search(STUDY_CANDIDATES, STUDY_SAMPLES)
"""The search of the main conditions (the paper's), in words."""


_MARK = {True: "met", False: "**missed**", None: "n/a"}


def _figure(t: TargetResult) -> str:
    return fmt.p(t.figure) if "p <" in t.target else fmt.pct(t.figure)


def _result(t: TargetResult) -> str:
    if t.variant:
        return "variant: not judged"
    if not t.judged:
        return f"not judged: n = {t.n}"
    return _MARK[t.met]


def targets_section(summary: RunSummary) -> list[str]:
    rows = [[f"`{t.scenario}`", t.target, _figure(t), _result(t), t.detail]
            for t in summary.targets]
    return (["## Targets", "",
             "Each target of the study with its figure; 'n/a': the run lacks what it needs; "
             f"'not judged: n = ...': fewer than {stats.JUDGED_FROM_EPISODES} episodes, too few "
             "to judge it. The best non-oracle estimator is the one with the highest recovery "
             "among the built-in estimators' main conditions (the defaults a user runs) at that "
             "step count (a maximum over several conditions, so it leans optimistic); the best "
             "of their variants (fusion off, another planner objective) follows in a row of its "
             "own, named as such, which judges nothing.", ""]
            + fmt.table(["scenario", "target", "figure", "result", "numbers"], rows))


def recovery_section(s: ScenarioSummary) -> list[str]:
    rows = []
    for name, c in s.conditions.items():
        cond = condition_named(name)
        rows.append([f"`{name}`", c.method, str(c.steps),
                     (cond.fuse or "default") if cond else "n/a",
                     (cond.objective or "default") if cond else "n/a", str(c.num_candidates),
                     str(cond.search_samples) if cond else "n/a",
                     str(c.n), f"{fmt.f(c.mean_improvement)}{fmt.ci(c.ci95)}",
                     fmt.pct(c.recovery_paper_oracle), fmt.pct(c.recovery)])
    return (["### Oracle recovery, every condition", "",
             f"Recovery = mean improvement / the oracle's at the same step count: the paper's "
             f"{STUDY_CANDIDATES}-candidate oracle's, and the oracle's with the condition's own "
             "candidates (the oracle gains from more candidates too; 'n/a' for the oracle's "
             "larger budgets: see the oracle analysis). fuse / objective: what the condition "
             "sets in the estimator's `fuse_pulls` and the planner's `objective` ('default': the "
             "node's own default). Samples: the planner's `num_samples` and `top_k`.", ""]
            + fmt.table(["condition", "estimator", "steps", "fuse", "objective", "candidates",
                         "samples", "n", "mean improvement [95% CI]",
                         f"recovery ({STUDY_CANDIDATES}-candidate oracle)",
                         "recovery (same-budget oracle)"], rows))


def accuracy_per_step_section(s: ScenarioSummary) -> list[str]:
    rows = [[f"`{name}`", str(a.observation), str(a.estimates), fmt.f(a.rmse),
             str(a.with_covariance), fmt.pct(a.calibration)]
            for name, steps in s.accuracy.items() for a in steps]
    lines = ["### Accuracy and calibration per step", "",
             "From the bags, completed episodes: observation 0 is before the first pull, k after "
             "the k-th (the estimate the k+1-th pull is planned on; the last one's pull is never "
             "applied). RMSE as above. Calibration: share of the 900 true vertices inside the "
             "95% ellipse of the covariance published with the estimate (0.95 = calibrated; "
             "'n/a': no covariance fields; the oracle's zero covariance with zero error counts "
             "as inside).", ""]
    if not rows:
        return lines + ["No readable bag.", ""]
    return lines + fmt.table(["condition", "observation", "estimates", "RMSE",
                              "with covariance", "calibration"], rows)


def missed_section(s: ScenarioSummary) -> list[str]:
    rows = [[f"`{name}`", str(c.bag.pulls), str(c.bag.missed_grasps),
             fmt.pct(c.bag.missed_grasps / c.bag.pulls if c.bag.pulls else None),
             str(c.bag.noop_pulls), str(len(c.bag.missed_grasp_episodes))]
            for name, c in s.conditions.items() if isinstance(c.bag, BagStats)]
    lines = ["### Missed grasps", "",
             "Applied pulls (completed episodes) whose grasp point lies farther than the grasp "
             "tolerance from every true vertex, by the simulator's rule, from the bags.", ""]
    if not rows:
        return lines + ["No readable bag.", ""]
    return lines + fmt.table(["condition", "pulls", "missed", "share", "no-op", "episodes"],
                             rows)


def _rmse_at(s: ScenarioSummary, name: str, observation: int) -> float | None:
    return next((a.rmse for a in s.accuracy.get(name, []) if a.observation == observation), None)


def comparisons_section(s: ScenarioSummary) -> list[str]:
    lines = ["### Comparisons: best estimator, fusion, planner objective, sensor faults", "",
             f"Paired t-tests (scipy.stats.ttest_rel) on the episodes completed in both, a − b. "
             f"Detectable: the smallest true mean difference a two-sided paired t-test at "
             f"alpha {stats.SIGNIFICANCE} detects with power {POWER} with that many episodes, "
             f"from the observed SD of the paired differences (noncentral t, scipy): a "
             f"difference below it that is 'not significant' is not evidence of no effect.", ""]
    if not s.comparisons:
        return lines + ["No comparison possible: their conditions are not in this run.", ""]
    rows = []
    for c in s.comparisons:
        t = c.test
        rows.append([c.group, t.name, f"`{t.a}` − `{t.b}`", str(t.n), fmt.f(t.mean_difference),
                     fmt.f(t.statistic, 3), fmt.p(t.pvalue), fmt.f(c.sd_difference)]
                    + [fmt.f(d.difference) for d in c.detectable])
    lines += fmt.table(["group", "comparison", "a − b", "n", "mean difference", "t", "p",
                        "SD of differences"]
                       + [f"detectable at {n}" for n in POWER_EPISODES], rows)
    for c in s.comparisons:
        if c.group == FUSION:
            after = [(_rmse_at(s, name, 1), name) for name in (c.test.a, c.test.b)]
            lines.append(f"- {c.test.name}: RMSE after the first pull (the observation fusion "
                         f"acts on) {fmt.f(after[0][0])} fused vs {fmt.f(after[1][0])} unfused.")
        a, b = (s.conditions.get(name) for name in (c.test.a, c.test.b))
        if a is None or b is None:
            continue
        if c.group == FAULTS:
            lines.append(f"- {c.test.name}: mean improvement {fmt.f(a.mean_improvement)} vs "
                         f"{fmt.f(b.mean_improvement)}, of the oracle's {fmt.pct(a.recovery)} vs "
                         f"{fmt.pct(b.recovery)}; RMSE {fmt.f(a.rmse)} vs {fmt.f(b.rmse)}.")
        if c.group == SEARCH:
            lines.append(f"- {c.test.name}: of the {STUDY_CANDIDATES}-candidate oracle's "
                         f"{fmt.pct(a.recovery_paper_oracle)} vs "
                         f"{fmt.pct(b.recovery_paper_oracle)}; of the oracle's with "
                         f"{a.num_candidates} candidates {fmt.pct(a.recovery)}.")
    return lines + [""]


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
    paper = PAPER_SEARCH
    search = next((v.search for s in summary.scenarios.values() for v in s.verdict if v.search),
                  None)
    default = fmt.search(search.candidates, search.samples) if search else "default search"
    return lines + [""] + fmt.table(
        ["scenario", "steps", "n", "use", f"recovery at {paper} [95% CI]", "runner-up", "p",
         "detectable", f"at {default}"], rows)


def leaderboard_section(s: ScenarioSummary) -> list[str]:
    lines = ["### Leaderboard", "",
             "Every estimator of this run (built-in, plugin, outside node) and every outside "
             f"planner, in the paper's setting (its search, {PAPER_SEARCH}: candidates x "
             "posterior samples), best oracle recovery first. "
             "Recovery: mean improvement / the oracle's on the episodes completed in both, "
             f"with a paired percentile bootstrap {fmt.pct(stats.CONFIDENCE)} CI "
             f"({stats.BOOTSTRAP_RESAMPLES} resamples; 'degenerate': some resamples had no oracle "
             "improvement, so no interval). RMSE over every estimate of the bag; "
             "calibration: share of true vertices inside the published 95% ellipse ('n/a': "
             "no covariance); estimate: the observation -> estimate stage's median, from the "
             "bag's receive times (includes a DDS hop). Paired t-tests (a − b, p) against the "
             "oracle and the best built-in estimator at that step count. The study's targets "
             "judge the built-in estimators only.", ""]
    if not s.leaderboard:
        return lines + ["No condition in the paper's setting in this run.", ""]
    rows = []
    for r in s.leaderboard:
        def test(against: str | None, r: LeaderRow = r) -> str:
            t = next((t for t in r.tests if t.b == against), None)
            return "" if t is None else f"{fmt.f(t.mean_difference)} (p {fmt.p(t.pvalue)})"

        oracle = main_condition(REFERENCE_METHOD, r.steps).name
        rows.append([f"`{r.method}`" + (f" + planner `{r.planner}`" if r.planner else ""),
                     r.kind, str(r.steps), str(r.n),
                     fmt.pct(r.recovery) + fmt.pct_ci(r.recovery_ci, r.recovery_ci_undefined),
                     fmt.f(r.rmse), fmt.pct(r.calibration),
                     "n/a" if r.estimate_ms is None else f"{r.estimate_ms:.1f} ms",
                     "n/a" if r.pulls is None else f"{r.missed_grasps} / {r.pulls}",
                     test(oracle), test(r.best_builtin) and f"{test(r.best_builtin)} vs "
                                                          f"`{r.best_builtin}`"])
    return lines + fmt.table(["estimator", "kind", "steps", "n",
                              f"recovery at {PAPER_SEARCH} [95% CI]", "RMSE",
                              "calibration", "estimate", "missed grasps", "vs oracle",
                              "vs best built-in"], rows)


def frames_section(s: ScenarioSummary) -> list[str]:
    if not s.frames:
        return []
    lines = ["### Frames per observation", "",
             "The best estimator with K frames of each state (the simulator's "
             "`frames_per_step`; the estimator filters them recursively, the planner plans once "
             "per observation, on the last frame). Recovery against the one-frame oracle; RMSE "
             "and calibration of the estimates the plans were made on (the last frame), and "
             "the RMSE of the first frames; paired t-test of the improvement against one frame "
             "(a − b), and one frame's recovery on the same episodes (the K conditions run the "
             f"study's first `study.FRAME_EPISODES`). K = {', '.join(map(str, FRAME_COUNTS))} "
             "are outside the paper's setting and its targets.", ""]
    rows = [[f"`{r.condition}`", str(r.steps), str(r.frames), str(r.n), fmt.pct(r.recovery),
             fmt.f(r.rmse), fmt.f(r.first_frame_rmse), fmt.pct(r.calibration),
             "" if r.test is None else f"{fmt.f(r.test.mean_difference)} "
                                       f"(p {fmt.p(r.test.pvalue)})",
             fmt.pct(r.one_frame_recovery) if r.one_frame_recovery is not None else ""]
            for r in s.frames]
    return lines + fmt.table(["condition", "steps", "K", "n", f"recovery at {PAPER_SEARCH}",
                              "RMSE (planned on)",
                              "RMSE (first frame)", "calibration", "vs one frame",
                              "one frame, same episodes"], rows)
