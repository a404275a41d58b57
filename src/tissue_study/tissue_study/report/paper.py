"""The study's own judgement of its data, apart from the generic report: the paper's figures
as printed (only the paper scenario is compared with them), the study's targets, each met or
missed with its figure, and what the data show against the paper, with the paper's own
contradictions: sentences generated from the numbers.
"""
from __future__ import annotations

from dataclasses import replace
from typing import Any

from tissue_estimator.registry import is_builtin
from tissue_record.metrics import IMPROVABLE_BELOW, SUCCESS_THRESHOLD

from ..study import (BEST_METHOD, BUDGETS, METHOD_ORDER, PAPER_METHOD, PAPER_TESTED_AGAINST,
                     REFERENCE_METHOD, STEP_COUNTS, STUDY_CANDIDATES, STUDY_SAMPLES,
                     condition_named, fault_conditions, main_condition, reported_methods)
from . import fmt, stats
from .load import Loaded
from .schema import BagStats, ConditionSummary, ScenarioSummary, TargetResult, TestResult


PAPER: dict[str, Any] = {
    "source": "Yang, Thompson, Konidaris: Deformable State Estimation for Autonomous Surgical "
              "Tissue Retraction Under Partial Observability",
    "scenario": "paper",
    "episodes": 200,
    "num_candidates": STUDY_CANDIDATES,
    "conditions": {
        "learned_1step": {"mean_improvement": 0.1055, "success_rate": 0.500},
        "oracle_1step": {"mean_improvement": 0.0989, "success_rate": 0.470},
        "naive_1step": {"mean_improvement": 0.0951, "success_rate": 0.455},
        "oracle_2step": {"mean_improvement": 0.0958, "success_rate": 0.450},
        "learned_2step": {"mean_improvement": 0.0941, "success_rate": 0.450, "recovery": 0.981},
    },
    "multi_step_gain_claimed": {"oracle": 0.073, "learned": 0.155},
    "oracle_analysis": {"candidates": [200, 500, 1000, 2000], "change_200_to_2000": 0.027,
                        "success_rate": 0.445, "ttest_ind_pvalue_200_vs_2000": 0.835},
    "distribution": {"fully_exposed_share": 0.57, "improvable_episodes": 89,
                     "oracle_successes_on_improvable": 89},
}
"""Keyed by our condition names (study.Condition.name). A constant as printed, written into
summary.json as it is."""


RECOVERY_TARGETS = (("beyond_edge", 1, 0.95), ("beyond_edge", 2, 0.95), ("paper", 2, 0.985))
"""(scenario, steps, least share of the oracle's mean improvement) the best non-oracle
estimator must keep; the paper reports 98.1% at two steps."""
MISSED_GRASPS_AT_MOST = 0.01
"""Most missed grasps, as a share of BEST_METHOD's pulls (its main conditions), per scenario."""
MISSED_GRASP_SCENARIOS = ("paper", "beyond_edge")
BEATS_PAPER = ("beyond_edge", 0.01)
"""BEST_METHOD beats PAPER_METHOD there with a paired p below this, at every step count."""
FAULTS_KEEP_AT_LEAST = 0.90
"""Share of its own clean-sensor mean improvement BEST_METHOD keeps on the faulty sensor
(``study.fault_conditions``' first pair), per scenario."""
FAULT_SCENARIOS = ("paper", "beyond_edge")


def _judged(result: TargetResult, n: int) -> TargetResult:
    """The result with its episodes; not judged (met None) below stats.JUDGED_FROM_EPISODES."""
    if n >= stats.JUDGED_FROM_EPISODES:
        return replace(result, n=n)
    return replace(result, n=n, met=None, judged=False)


def _recovery(scenario: str, conds: Loaded, steps: int, least: float) -> list[TargetResult]:
    """The target, judged on the built-in estimators' main conditions (the defaults a user
    runs), and beside it the best variant of theirs (fusion off, another objective), in a row
    of its own that judges nothing."""
    target = (f"best non-oracle built-in estimator (main conditions, the paper's search "
              f"{fmt.search(STUDY_CANDIDATES, STUDY_SAMPLES)}) keeps >= {fmt.pct(least)} of the "
              f"oracle's mean improvement, {steps} step")
    oracle = conds.get(main_condition(REFERENCE_METHOD, steps).name)
    main: list[tuple[float, str, int]] = []
    variants: list[tuple[float, str, int]] = []
    for name, cond in conds.items():
        c = cond.condition
        if (oracle is None or c is None or c.method == REFERENCE_METHOD or c.steps != steps
                or c.num_candidates != STUDY_CANDIDATES or c.sensor is not None
                or not is_builtin(c.method) or c.planner is not None or c.frames is not None
                or c.samples is not None):
            continue  # the targets judge the built-in estimators, not plugins or outside nodes
        kept = stats.recovery(cond.improvement, oracle.improvement)
        recovery, n = kept.value, kept.episodes
        if recovery is not None:
            (main if c == main_condition(c.method, steps) else variants).append(
                (recovery, name, n))
    if not main:
        return [TargetResult(scenario, target, None, least, None, "no such condition in this run")]
    recovery, name, n = max(main)
    detail = (f"`{name}` {fmt.pct(recovery)} on the {n} episodes completed in both it and the "
              f"oracle's; best of {len(main)} main conditions")
    out = [_judged(TargetResult(scenario, target, recovery, least, recovery >= least, detail), n)]
    if variants:
        v_recovery, v_name, v_n = max(variants)
        plural = "s" if len(variants) > 1 else ""
        out.append(TargetResult(
            scenario, f"variant (not a default setting), {steps} step: best of "
            f"{len(variants)} variant{plural}, beside the target above", v_recovery, least, None,
            f"`{v_name}` {fmt.pct(v_recovery)} on the {v_n} episodes completed in both it and "
            "the oracle's", v_n, v_n >= stats.JUDGED_FROM_EPISODES, variant=True))
    return out


def _missed(scenario: str, s: ScenarioSummary | None) -> TargetResult:
    target = f"missed grasps <= {fmt.pct(MISSED_GRASPS_AT_MOST)} of {BEST_METHOD}'s pulls"
    bags: list[tuple[str, BagStats]] = []
    for steps in STEP_COUNTS:
        name = main_condition(BEST_METHOD, steps).name
        bag = s.conditions[name].bag if s is not None and name in s.conditions else None
        if isinstance(bag, BagStats):
            bags.append((name, bag))
    pulls = sum(bag.pulls for _, bag in bags)
    if not pulls:
        return TargetResult(scenario, target, None, MISSED_GRASPS_AT_MOST, None,
                            f"no bag of {BEST_METHOD} with pulls in this run")
    missed = sum(bag.missed_grasps for _, bag in bags)
    share = missed / pulls
    detail = f"{missed} of {pulls} pulls (" + ", ".join(
        f"`{name}` {bag.missed_grasps}/{bag.pulls}" for name, bag in bags) + ")"
    n = min(s.conditions[name].n for name, _ in bags) if s is not None else 0
    return _judged(TargetResult(scenario, target, share, MISSED_GRASPS_AT_MOST,
                                share <= MISSED_GRASPS_AT_MOST, detail), n)


def _beats(scenario: str, s: ScenarioSummary | None, steps: int, alpha: float) -> TargetResult:
    a, b = main_condition(BEST_METHOD, steps).name, main_condition(PAPER_METHOD, steps).name
    target = f"{BEST_METHOD} beats {PAPER_METHOD} (paper's MLP), paired p < {alpha}, {steps} step"
    c = None if s is None else next((c for c in s.comparisons
                                     if c.test.a == a and c.test.b == b), None)
    t = c.test if c is not None else None
    if t is None or t.pvalue is None or t.mean_difference is None:
        return TargetResult(scenario, target, None, alpha, None, "no test possible in this run")
    met = t.mean_difference > 0 and t.pvalue < alpha
    detail = (f"difference {t.mean_difference:+.4f}, p = {fmt.p(t.pvalue)}, n = {t.n}")
    return _judged(TargetResult(scenario, target, t.pvalue, alpha, met, detail), t.n)


def _keeps_under_faults(scenario: str, conds: Loaded) -> TargetResult:
    clean, faulty = fault_conditions()[0]
    target = (f"{BEST_METHOD} on the {faulty.sensor} sensor keeps >= "
              f"{fmt.pct(FAULTS_KEEP_AT_LEAST)} of its clean mean improvement, {faulty.steps} step")
    a, b = conds.get(faulty.name), conds.get(clean.name)
    if a is None or b is None:
        return TargetResult(scenario, target, None, FAULTS_KEEP_AT_LEAST, None,
                            "no such conditions in this run")
    paired = stats.recovery(a.improvement, b.improvement)
    kept, n = paired.value, paired.episodes
    if kept is None:
        return TargetResult(scenario, target, None, FAULTS_KEEP_AT_LEAST, None,
                            "no episode completed in both")
    detail = f"`{faulty.name}` over `{clean.name}` on the {n} episodes completed in both"
    return _judged(TargetResult(scenario, target, kept, FAULTS_KEEP_AT_LEAST,
                                kept >= FAULTS_KEEP_AT_LEAST, detail), n)


def evaluate_targets(scenarios: dict[str, ScenarioSummary],
                     loaded: dict[str, Loaded]) -> list[TargetResult]:
    """Every target, in the order of the constants above, from the scenarios' summaries and
    loaded conditions (recovery is paired by episode, so failed episodes do not bias it)."""
    out = [row for name, steps, least in RECOVERY_TARGETS
           for row in _recovery(name, loaded.get(name, {}), steps, least)]
    out += [_missed(name, scenarios.get(name)) for name in MISSED_GRASP_SCENARIOS]
    name, alpha = BEATS_PAPER
    out += [_beats(name, scenarios.get(name), steps, alpha) for steps in STEP_COUNTS]
    out += [_keeps_under_faults(name, loaded.get(name, {})) for name in FAULT_SCENARIOS]
    return out


def _ordered(s: ScenarioSummary, steps: int, key: str, reverse: bool) -> list[tuple[str, float]]:
    """(method, value) of the main conditions with that step count, sorted by the value."""
    pairs = []
    for m in reported_methods(c.method for c in s.conditions.values()):
        c = s.conditions.get(main_condition(m, steps).name)
        value = getattr(c, key) if c else None
        if value is not None:
            pairs.append((m, value))
    return sorted(pairs, key=lambda p: p[1], reverse=reverse)


def _significance(t: TestResult | None) -> str:
    if t is None or t.pvalue is None:
        return "no test possible"
    assert t.mean_difference is not None
    verdict = "significant" if t.pvalue < stats.SIGNIFICANCE else "not significant"
    return (f"difference {t.mean_difference:+.4f}, paired p = {fmt.p(t.pvalue)}, "
            f"n = {t.n}: {verdict} at {stats.SIGNIFICANCE:.0%}")


def _is_reference(name: str, c: ConditionSummary) -> bool:
    condition = condition_named(name)
    return (condition.method if condition else c.method) == REFERENCE_METHOD


def _ranking(s: ScenarioSummary, steps: int) -> list[str]:
    out = []
    ranking = _ordered(s, steps, "mean_improvement", reverse=True)
    if ranking:
        out.append(f"{steps} step: mean improvement " + " > ".join(
            f"{m} {v:.4f}" for m, v in ranking) + ".")
    for other in [m for m in METHOD_ORDER if m in PAPER_TESTED_AGAINST]:
        t = s.find_test(main_condition(PAPER_METHOD, steps).name, main_condition(other, steps).name)
        if t:
            out.append(f"{PAPER_METHOD} vs {other}, {steps} step: {_significance(t)}.")
    rmse = _ordered(s, steps, "rmse", reverse=False)
    if len(rmse) > 1 and len(ranking) > 1:
        by_rmse = [m for m, _ in rmse]
        by_gain = [m for m, _ in ranking if m in by_rmse]
        same = by_rmse == by_gain
        out.append(f"{steps} step: estimators by RMSE (best first) {', '.join(by_rmse)}; by "
                   f"improvement {', '.join(by_gain)}: "
                   + ("the same order." if same else "a different order, so estimation "
                      "error alone does not decide the outcome."))
    return out


def _missed_grasps(name: str, c: ConditionSummary, bag: BagStats) -> str:
    text = (f"`{name}`: {bag.missed_grasps} of {bag.pulls} pulls "
            f"({fmt.pct(bag.missed_grasps / bag.pulls)}) were missed grasps, in "
            f"{len(bag.missed_grasp_episodes)} episode(s)")
    own, ref = bag.missed_episodes_mean_improvement, bag.missed_episodes_oracle_mean_improvement
    if isinstance(own, float):
        text += f"; on those episodes it improved by {own:.4f} on average"
        if isinstance(ref, float) and not _is_reference(name, c):
            text += f" against the oracle's {ref:.4f}"
    return text + "."


def observations(s: ScenarioSummary) -> list[str]:
    """What the data show, in sentences generated from the numbers."""
    conds = s.conditions
    out = []
    for steps in STEP_COUNTS:
        out += _ranking(s, steps)
    for method in reported_methods(c.method for c in conds.values()):
        one_c, two_c = main_condition(method, 1), main_condition(method, 2)
        one, two = conds.get(one_c.name), conds.get(two_c.name)
        if one and two:
            t = s.find_test(two_c.name, one_c.name)
            change = stats.change(two.mean_improvement, one.mean_improvement)
            out.append(f"{method}: mean improvement {fmt.f(one.mean_improvement)} with one step, "
                       f"{fmt.f(two.mean_improvement)} with two ({fmt.pct(change, sign=True)}); "
                       f"on the episodes completed in both: {_significance(t)}.")
    bags = {name: c.bag for name, c in conds.items() if isinstance(c.bag, BagStats)}
    out += [_missed_grasps(name, conds[name], bag) for name, bag in bags.items()
            if bag.missed_grasps]
    noops = [f"{name} {bag.noop_pulls} of {bag.pulls}" for name, bag in bags.items()
             if bag.noop_pulls]
    if noops:
        out.append("No-op pulls (the planner found nothing better than leaving the sheet): "
                   + ", ".join(noops) + ".")
    return out


def paper_comparison(s: ScenarioSummary) -> list[str]:
    """Where our paper-scenario figures differ from the paper's, and what the data say why."""
    out = []
    for name, fig in PAPER["conditions"].items():
        c = s.conditions.get(name)
        if c is None or c.mean_improvement is None:
            continue
        ci = c.ci95
        where = "inside" if ci and ci[0] <= fig["mean_improvement"] <= ci[1] else "outside"
        out.append(f"`{name}`: ours {c.mean_improvement:.4f}{fmt.ci(ci)} vs the paper's "
                   f"{fig['mean_improvement']:.4f} ({where} our 95% CI, "
                   f"{fmt.pct(stats.change(c.mean_improvement, fig['mean_improvement']), sign=True)}"
                   f"); success {fmt.pct(c.success_rate)} vs {fmt.pct(fig['success_rate'])}.")
    single = [c for c in map(condition_named, PAPER["conditions"]) if c and c.steps == 1]
    paper_rank = [c.method for c in sorted(
        single, key=lambda c: -PAPER["conditions"][c.name]["mean_improvement"])]
    ours = [m for m, _ in _ordered(s, 1, "mean_improvement", reverse=True) if m in paper_rank]
    if len(ours) == len(paper_rank):
        out.append(f"1-step order: the paper has {' > '.join(paper_rank)}; ours {' > '.join(ours)}"
                   + (" (the same)." if ours == paper_rank else " (different)."))
    d = s.distribution
    pd = PAPER["distribution"]
    if d is not None:
        out.append(f"Distribution: {fmt.pct(d.fully_exposed_share)} of our episodes start fully "
                   f"exposed (paper ~{fmt.pct(pd['fully_exposed_share'], 0)}), {d.improvable} of "
                   f"{d.n} are improvable (paper {pd['improvable_episodes']} of "
                   f"{PAPER['episodes']}); {d.source_method} succeeds on "
                   f"{d.successes_on_improvable}/{d.improvable} of them (paper "
                   f"{pd['oracle_successes_on_improvable']}/{pd['improvable_episodes']}).")
    oa = s.oracle_analysis
    ind = next((t for t in s.tests if t.kind == stats.INDEPENDENT), None)
    po = PAPER["oracle_analysis"]
    if oa.change_200_to_2000 is not None:
        out.append(f"Oracle budget: {fmt.pct(oa.change_200_to_2000, sign=True)} from "
                   f"{STUDY_CANDIDATES} to {max(BUDGETS)} candidates (paper "
                   f"{fmt.pct(po['change_200_to_2000'], sign=True)})"
                   + (f", independent t-test p = {fmt.p(ind.pvalue)} (paper "
                      f"{po['ttest_ind_pvalue_200_vs_2000']})." if ind else "."))
    return out + [_why_levels_differ(s)]


def _why_levels_differ(s: ScenarioSummary) -> str:
    why = ["Why the levels can differ: the paper does not specify its simulator, so our scenario "
           "is a calibration of our own (target placement, initial pulls, pull patch and maximum "
           "displacement set the share of improvable episodes and the size of improvements); "
           "nothing here was tuned to match the paper's results."]
    bags = {n: c.bag for n, c in s.conditions.items() if isinstance(c.bag, BagStats) and c.bag.pulls}
    if bags:
        total = sum(bag.missed_grasps for bag in bags.values())
        why.append("Our simulator executes pulls in the world frame: it grasps the TRUE vertex "
                   "nearest the grasp point the planner computed on its ESTIMATED mesh, and a "
                   "grasp point off the true sheet is a missed grasp that spends the step. "
                   + ("Missed grasps in this scenario: "
                      + ", ".join(f"{n} {bag.missed_grasps} of {bag.pulls} pulls"
                                  for n, bag in bags.items() if bag.missed_grasps) + "."
                      if total else "No pull of this scenario missed, so that is not a cause "
                                    "here."))
    return " ".join(why)


def paper_inconsistencies() -> list[str]:
    """The paper's internal contradictions, computed from its own printed figures."""
    pc, pd = PAPER["conditions"], PAPER["distribution"]
    n = PAPER["episodes"]
    improvable_share = pd["improvable_episodes"] / n
    above = [f"{name.replace('_', ' ')} {fmt.pct(fig['success_rate'])}" for name, fig in pc.items()
             if fig["success_rate"] > improvable_share]
    fully = round(pd["fully_exposed_share"] * n)
    oracle_1, oracle_2 = (pc[main_condition(REFERENCE_METHOD, k).name] for k in (1, 2))
    learned_2 = pc[main_condition(PAPER_METHOD, 2).name]
    out = [
        f"Its success rates ({', '.join(above)}) exceed its share of improvable episodes "
        f"({pd['improvable_episodes']} of {n} = {fmt.pct(improvable_share)}). Success needs an "
        f"improvement above {SUCCESS_THRESHOLD}, impossible from an initial exposure of "
        f"{IMPROVABLE_BELOW} or more, so no success rate can exceed that share. Its oracle "
        f"analysis also reports {fmt.pct(PAPER['oracle_analysis']['success_rate'])} for the "
        f"{STUDY_CANDIDATES}-candidate single-step oracle, where its results table has "
        f"{fmt.pct(oracle_1['success_rate'])} for what reads as the same setting.",
        f"~{fmt.pct(pd['fully_exposed_share'], 0)} fully exposed episodes ({fully} of {n}) plus "
        f"{pd['improvable_episodes']} improvable ones make {fully + pd['improvable_episodes']}, "
        f"more than its {n} episodes.",
        f"Its oracle two-step mean ({oracle_2['mean_improvement']}) is below its "
        f"one-step mean ({oracle_1['mean_improvement']}). With a no-op among the "
        f"choices, the oracle planner's predicted exposure never decreases: the second step, "
        f"planned on the true state, can only add in prediction, so under an exact model two "
        f"steps cannot lose in expectation. A lower two-step mean needs a gap between the "
        f"planning model and the simulated tissue, or chance differences between the runs "
        f"(other candidate samples); the paper discusses neither and calls the result "
        f"'significant gains'.",
    ]
    claims = PAPER["multi_step_gain_claimed"]
    two = {m: pc[main_condition(m, 2).name]["mean_improvement"] for m in claims}
    one = {m: pc[main_condition(m, 1).name]["mean_improvement"] for m in claims}
    out.append("Its multi-step 'improvements of " + " and ".join(fmt.pct(claims[m]) for m in claims)
               + "' do not follow from its numbers: " + "; ".join(
                   f"{two[m]} vs {one[m]} is {fmt.pct(stats.change(two[m], one[m]), sign=True)} "
                   f"for the {m}" for m in claims) + ".")
    recovery = stats.ratio(learned_2["mean_improvement"], oracle_2["mean_improvement"])
    out.append(f"(Its two-step recovery, {fmt.pct(learned_2['recovery'])}, matches its "
               f"means up to rounding: {learned_2['mean_improvement']} / "
               f"{oracle_2['mean_improvement']} = {fmt.pct(recovery)}.)")
    return out
