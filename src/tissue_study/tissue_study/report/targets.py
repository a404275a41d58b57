"""The study's targets (issues 12 and 10), each met or missed with its figure, from the
summaries."""
from __future__ import annotations

from dataclasses import replace

from tissue_estimator.registry import is_builtin

from ..study import (BEST_METHOD, STUDY_CANDIDATES, PAPER_METHOD, REFERENCE_METHOD, STEP_COUNTS,
                     STUDY_SAMPLES, fault_conditions, main_condition)
from . import fmt, stats
from .load import Loaded
from .schema import BagStats, ScenarioSummary, TargetResult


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
