"""Consistency checks: relations that must hold on any correct data, each pass/fail with its
numbers."""
from __future__ import annotations

import math

from tissue_record.metrics import summarise
from tissue_record.params_file import ESTIMATOR_NODE, PLANNER_NODE, SIM_NODE, node_value

from ..configure import FUSE_PARAMETER, OBJECTIVE_PARAMETER, ROBUST_PARAMETER, condition_params
from ..study import REFERENCE_METHOD, SENSOR_FAULTS, main_condition
from . import fmt
from .load import LoadedCondition
from .schema import BagStats, Check, ConditionSummary, TestResult


SUCCESS_BOUND = "success rate <= improvable share"
NODE_SETTINGS = "params.yaml sets the condition's node settings"
"""The check that a condition's fuse_pulls / objective / robust / sensor faults are in its
params.yaml."""
_STORED_KEYS = ("mean_improvement", "success_rate", "episodes_completed", "episodes_failed")


def _check(kind: str, passed: bool | None, detail: str, condition: str | None = None) -> Check:
    name = f"{condition}: {kind}" if condition else kind
    return Check(name, kind, condition, passed, detail)


def _per_condition_bounds(conds: dict[str, LoadedCondition],
                          per: dict[str, ConditionSummary]) -> list[Check]:
    checks = []
    for name, s in per.items():
        if s.n == 0:
            continue
        share = s.initial.improvable_share
        assert s.success_rate is not None and share is not None  # n > 0
        checks.append(_check(SUCCESS_BOUND, s.success_rate <= share,
                             f"success {s.success_rate:.3f}, improvable {share:.3f} "
                             f"({s.initial.improvable}/{s.n})", name))
        exposures = [e for r in conds[name].records for e in r.exposures]
        checks.append(_check("exposures within [0, 1]", all(0.0 <= e <= 1.0 for e in exposures),
                             f"min {min(exposures):.4f}, max {max(exposures):.4f}", name))
    return checks


def _oracle_steps(per: dict[str, ConditionSummary], tests: list[TestResult]) -> list[Check]:
    """With a no-op among its choices, the oracle's second step cannot lose in prediction."""
    one_c, two_c = main_condition(REFERENCE_METHOD, 1), main_condition(REFERENCE_METHOD, 2)
    one, two = per.get(one_c.name), per.get(two_c.name)
    if not (one and two and one.n and two.n):
        return []
    assert one.mean_improvement is not None and two.mean_improvement is not None
    paired = next((t for t in tests if t.a == two_c.name and t.b == one_c.name
                   and t.kind == "paired"), None)
    p = f", paired p = {fmt.p(paired.pvalue)}" if paired else ""
    return [_check("oracle: 2-step mean improvement >= 1-step",
                   two.mean_improvement >= one.mean_improvement,
                   f"2 steps {two.mean_improvement:.4f}, 1 step {one.mean_improvement:.4f}{p}")]


def _same_start(conds: dict[str, LoadedCondition]) -> list[Check]:
    """Every condition replays the same seeded episodes: their first exposures must agree."""
    first: dict[int, dict[str, float]] = {}
    for name, cond in conds.items():
        for r in cond.records:
            if r.exposures:
                first.setdefault(r.index, {})[name] = r.exposures[0]
    differing = sorted(k for k, by in first.items() if len(set(by.values())) > 1)
    if len(conds) <= 1:
        return []
    return [_check("all conditions start from the same initial exposures", not differing,
                   f"{len(first)} episode indices compared"
                   + (f"; differ at {differing[:10]}" if differing else ""))]


def _same_number(a: float | None, b: float | None) -> bool:
    return a == b or (a is not None and b is not None and math.isclose(a, b, abs_tol=1e-12))


def _records_and_files(cond: LoadedCondition, summary: ConditionSummary) -> list[Check]:
    """metrics.json against its own records, the settings against the name, the bag."""
    name = cond.name
    again = summarise(cond.records)
    stored = {k: cond.stored.get(k) for k in _STORED_KEYS}
    same = all(_same_number(stored[k], again[k]) for k in _STORED_KEYS)
    checks = [_check("metrics.json summary matches its episode records", same,
                     "" if same else f"stored {stored}, from records "
                     f"{ {k: again[k] for k in _STORED_KEYS} }", name)]
    if cond.condition is not None:
        want = (cond.condition.method, cond.condition.steps, cond.condition.num_candidates)
        got = (cond.info.method, cond.info.steps, cond.info.num_candidates)
        ok = got == want
        checks.append(_check("recorded method/steps/candidates match the name", ok,
                             f"recorded {got}" + ("" if ok else f", expected {want}"), name))
    checks += _node_settings(cond)
    bag = summary.bag
    if isinstance(bag, BagStats):
        detail = bag.reproduction_error or f"max difference {bag.max_exposure_difference:.3g}"
        checks.append(_check("bag reproduces metrics.json exposures", bag.exposures_reproduced,
                             detail, name))
    elif bag is not None:
        checks.append(_check("bag reproduces metrics.json exposures", False, bag.error, name))
    return checks


def _node_settings(cond: LoadedCondition) -> list[Check]:
    """A condition that sets fuse, objective, robust or a faulty sensor: its params.yaml
    carries them in the nodes' blocks as the experiment puts them there."""
    c = cond.condition
    if c is None or (c.fuse is None and c.objective is None and c.sensor is None
                     and c.robust is None):
        return []
    want = condition_params({}, cond.info.scenario, cond.info.seed, cond.info.episodes, c)
    keys = [(ESTIMATOR_NODE, FUSE_PARAMETER), (PLANNER_NODE, OBJECTIVE_PARAMETER),
            (ESTIMATOR_NODE, ROBUST_PARAMETER)]
    keys += sorted({(SIM_NODE, name) for faults in SENSOR_FAULTS.values() for name in faults})
    expected = {k: node_value(want, node, k) for node, k in keys}
    got = {k: node_value(cond.params, node, k) for node, k in keys}
    return [_check(NODE_SETTINGS, got == expected,
                   f"params.yaml {got}" + ("" if got == expected else f", expected {expected}"),
                   cond.name)]


def consistency(conds: dict[str, LoadedCondition], per: dict[str, ConditionSummary],
                tests: list[TestResult]) -> list[Check]:
    checks = _per_condition_bounds(conds, per) + _oracle_steps(per, tests) + _same_start(conds)
    for name, cond in conds.items():
        checks += _records_and_files(cond, per[name])
    return checks
