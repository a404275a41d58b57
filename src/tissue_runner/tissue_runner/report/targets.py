"""The study's targets (issue 12), each met or missed with its figure, from the summaries."""
from __future__ import annotations

from ..study import BEST_METHOD, PAPER_METHOD, REFERENCE_METHOD, STEP_COUNTS, main_condition
from . import fmt
from .schema import BagStats, ScenarioSummary, TargetResult

RECOVERY_TARGETS = (("beyond_edge", 1, 0.95), ("beyond_edge", 2, 0.95), ("paper", 2, 0.985))
"""(scenario, steps, least share of the oracle's mean improvement) the best non-oracle
estimator must keep; the paper reports 98.1% at two steps."""
MISSED_GRASPS_AT_MOST = 0.01
"""Most missed grasps, as a share of BEST_METHOD's pulls (its main conditions), per scenario."""
MISSED_GRASP_SCENARIOS = ("paper", "beyond_edge")
BEATS_PAPER = ("beyond_edge", 0.01)
"""BEST_METHOD beats PAPER_METHOD there with a paired p below this, at every step count."""


def _recovery(scenario: str, s: ScenarioSummary | None, steps: int,
              least: float) -> TargetResult:
    target = (f"best non-oracle estimator keeps >= {fmt.pct(least)} of the oracle's mean "
              f"improvement, {steps} step")
    found = [] if s is None else [
        (c.recovery, name, c) for name, c in s.conditions.items()
        if c.method != REFERENCE_METHOD and c.steps == steps and c.recovery is not None]
    if not found:
        return TargetResult(scenario, target, None, least, None, "no such condition in this run")
    recovery, name, c = max(found, key=lambda f: (f[0], f[1]))
    oracle = s.conditions.get(main_condition(REFERENCE_METHOD, steps).name) if s else None
    detail = (f"`{name}` {fmt.pct(recovery)} ({fmt.f(c.mean_improvement)} vs the oracle's "
              f"{fmt.f(oracle.mean_improvement if oracle else None)}, n = {c.n}; best of "
              f"{len(found)} non-oracle conditions)")
    return TargetResult(scenario, target, recovery, least, recovery >= least, detail)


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
    return TargetResult(scenario, target, share, MISSED_GRASPS_AT_MOST,
                        share <= MISSED_GRASPS_AT_MOST, detail)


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
    return TargetResult(scenario, target, t.pvalue, alpha, met, detail)


def evaluate_targets(scenarios: dict[str, ScenarioSummary]) -> list[TargetResult]:
    out = [_recovery(name, scenarios.get(name), steps, least)
           for name, steps, least in RECOVERY_TARGETS]
    out += [_missed(name, scenarios.get(name)) for name in MISSED_GRASP_SCENARIOS]
    name, alpha = BEATS_PAPER
    out += [_beats(name, scenarios.get(name), steps, alpha) for steps in STEP_COUNTS]
    return out
