"""report.md's sections for the study's later questions: the targets, oracle recovery of every
condition, accuracy and calibration per observation, missed grasps, and the paired comparisons
(best estimator, fusion, planner objective) with the difference each could detect."""
from __future__ import annotations

from ..study import STUDY_CANDIDATES, condition_named
from . import fmt, stats
from .effects import FAULTS, FUSION, POWER, POWER_EPISODES, SEARCH
from .schema import BagStats, RunSummary, ScenarioSummary, TargetResult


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
