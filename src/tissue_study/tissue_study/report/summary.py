"""Every number of the report, from loaded conditions (see load), as summary dataclasses, and
the consistency checks: relations that must hold on any correct data, each pass/fail with its
numbers.

Per-condition outcomes come from the episode records of metrics.json, never from the summary
fields stored beside them (those are only cross-checked); estimation error, pull outcomes and
the exposure re-check from the bag's step log.
"""
from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np

from tissue_estimator.registry import is_builtin
from tissue_record.bag.steplog import ABSENT
from tissue_record.layout import EXPERIMENT_FILE, read_json
from tissue_record.metrics import (FULLY_EXPOSED, IMPROVABLE_BELOW, SUCCESS_THRESHOLD,
                                   EpisodeRecord, summarise)
from tissue_record.params_file import ESTIMATOR_NODE, PLANNER_NODE, SIM_NODE, node_value

from ..configure import FUSE_PARAMETER, OBJECTIVE_PARAMETER, ROBUST_PARAMETER, condition_params
from ..study import (BEST_METHOD, REFERENCE_METHOD, SENSOR_FAULTS, STEP_COUNTS, STUDY_CANDIDATES,
                     ORACLE_BASELINE, budget_conditions, condition_names, conditions,
                     main_condition, same_budget_oracle)
from . import fmt, stats
from .effects import comparisons, frame_rows, study_tests, verdict
from .leaderboard import leaderboard
from .load import (Loaded, LoadedCondition, Mapper, exposures_from_log, load_scenario,
                   parallel_mapper, planned_on_only, scenarios_of)
from .paper import PAPER, evaluate_targets
from .schema import (OMITTED, BagStats, BudgetLatency, Check, ConditionSummary, Definitions,
                     Distribution, Histogram, InitialExposures, OracleAnalysis, OraclePoint,
                     RecordedSettings, RunSummary, ScenarioSummary, TestResult, UnreadableBag)


NEAR_FULLY_EXPOSED = 0.99
"""A second, looser reading of the paper's 'exposure_0 ~ 1.0'."""


def initial_exposures(records: list[EpisodeRecord]) -> InitialExposures:
    initial = np.array([r.exposures[0] for r in records], dtype=np.float64)
    n = int(initial.size)

    def share(mask: np.ndarray) -> float | None:
        return float(mask.mean()) if n else None

    return InitialExposures(n, int((initial >= FULLY_EXPOSED).sum()), share(initial >= FULLY_EXPOSED),
                            share(initial >= NEAR_FULLY_EXPOSED),
                            int((initial < IMPROVABLE_BELOW).sum()), share(initial < IMPROVABLE_BELOW))


def _bag_stats(cond: LoadedCondition, oracle: LoadedCondition | None) -> BagStats | UnreadableBag | None:
    """RMSE, pull outcomes and the exposure re-check of one condition's bag (None: no bag)."""
    if not cond.has_bag:
        return None
    if cond.log is None:
        return UnreadableBag(cond.bag_error or "unreadable bag")
    log = cond.log
    rmse, pairs, unpaired = stats.rmse(log)
    counts = {"moved": 0, "noop": 0, "missed": 0, ABSENT: 0}
    missed_episodes = []
    for r in cond.completed:
        # The pull answering an episode's last observation is never applied.
        outcomes = [log.pull_outcome(stamp, cond.grasp_tolerance) for stamp in r.stamps[:-1]]
        for o in outcomes:
            counts[o] += 1
        if "missed" in outcomes:
            missed_episodes.append(r.index)
    try:
        recomputed = exposures_from_log(cond.records, log)
        worst: float | None = max((abs(a - b) for r, again in zip(cond.records, recomputed)
                                   for a, b in zip(r.exposures, again)), default=0.0)
        reproduced = all(r.exposures == again for r, again in zip(cond.records, recomputed))
        reason = None
    except ValueError as err:
        worst, reproduced, reason = None, False, str(err)
    bag = BagStats(rmse, pairs, unpaired, counts["moved"] + counts["noop"] + counts["missed"],
                   counts["missed"], counts["noop"], counts[ABSENT], missed_episodes,
                   cond.grasp_tolerance, log.unusable, reproduced, worst, reason)
    if not missed_episodes:
        return bag
    # Mean improvement on the episodes with a missed grasp, and the oracle's on the same ones.
    means = []
    for source in (cond, oracle):
        values = [source.improvement[k] for k in missed_episodes
                  if source and k in source.improvement]
        means.append(float(np.mean(values)) if values else None)
    return replace(bag, missed_episodes_mean_improvement=means[0],
                   missed_episodes_oracle_mean_improvement=means[1])


def _recovery(name: str, conds: Loaded, paper_oracle: bool = False) -> float | None:
    """A condition's mean improvement over the oracle's at its step count and with its
    candidates (``study.same_budget_oracle``: for the main conditions the main oracle), or with
    ``paper_oracle`` the paper's STUDY_CANDIDATES-candidate oracle's; on the oracle's same
    episodes where the condition ran only the first ones (``study.condition_episodes``)."""
    condition = conds[name].condition
    if condition is None or (condition.method == REFERENCE_METHOD
                             and condition.num_candidates != STUDY_CANDIDATES):
        return None  # an oracle budget point: its own reference
    reference = (main_condition(REFERENCE_METHOD, condition.steps) if paper_oracle
                 else same_budget_oracle(condition))
    oracle = conds.get(reference.name)
    if oracle is None:
        return None
    return stats.recovery(conds[name].improvement, oracle.improvement).value


def _condition_summary(cond: LoadedCondition, conds: Loaded) -> ConditionSummary:
    done = cond.completed
    base = summarise(cond.records)  # the runner's own definitions of mean and success
    improvements = np.array([r.improvement for r in done], dtype=np.float64)
    _, ci = stats.mean_ci(improvements)
    oracle = conds.get(main_condition(REFERENCE_METHOD, cond.info.steps).name)
    bag = _bag_stats(cond, oracle)
    info = cond.info
    return ConditionSummary(
        info.method, info.steps, info.num_candidates, info.scenario, info.seed, info.episodes,
        len(cond.records), base["episodes_completed"], base["episodes_failed"],
        base["mean_improvement"], ci,
        float(improvements.std(ddof=1)) if improvements.size > 1 else None,
        base["success_rate"], int((improvements > SUCCESS_THRESHOLD).sum()),
        _recovery(cond.name, conds), _recovery(cond.name, conds, paper_oracle=True),
        initial_exposures(done),
        bag.rmse if isinstance(bag, BagStats) else None, bag)


def _oracle_analysis(conds: Loaded, per: dict[str, ConditionSummary]) -> OracleAnalysis:
    # Candidate counts from the study's conditions: the settings check flags a run that disagrees.
    budget = budget_conditions()
    points = [OraclePoint(c.name, c.num_candidates, per[c.name].n, per[c.name].mean_improvement,
                          per[c.name].ci95, per[c.name].success_rate)
              for c in budget if c.name in conds]
    first, last = per.get(budget[0].name), per.get(budget[-1].name)
    rates = {p.success_rate for p in points}
    return OracleAnalysis(points, stats.change(last.mean_improvement if last else None,
                                               first.mean_improvement if first else None),
                          len(rates) == 1 if len(points) > 1 else None)


def _distribution(conds: Loaded, per: dict[str, ConditionSummary]) -> Distribution | None:
    """Initial-exposure distribution and the oracle's success where success is possible."""
    order = [ORACLE_BASELINE.name] + [n for n in condition_names() if n != ORACLE_BASELINE.name]
    source = next((n for n in order if n in conds and conds[n].completed),
                  next((n for n in sorted(conds) if conds[n].completed), None))
    if source is None:
        return None
    done = conds[source].completed
    initial = np.array([r.exposures[0] for r in done], dtype=np.float64)
    # Fully exposed starts get their own bar: they would hide in the last bin otherwise.
    counts, edges = np.histogram(initial[initial < FULLY_EXPOSED], bins=20, range=(0.0, 1.0))
    improvable = [gain for r in done
                  if (gain := r.improvement) is not None and r.exposures[0] < IMPROVABLE_BELOW]
    successes = sum(gain > SUCCESS_THRESHOLD for gain in improvable)
    histogram = Histogram(edges.tolist(), counts.tolist(),
                          "initial exposures below 1.0; fully_exposed counts the rest")
    return Distribution(**vars(initial_exposures(done)), source=source,
                        source_method=per[source].method,
                        between_improvable_and_full=int(((initial >= IMPROVABLE_BELOW)
                                                         & (initial < FULLY_EXPOSED)).sum()),
                        successes_on_improvable=int(successes),
                        success_on_improvable=successes / len(improvable) if improvable else None,
                        histogram=histogram)


def summarise_scenario(loaded: Loaded, unreadable: dict[str, str],
                       expected: list[str]) -> ScenarioSummary:
    # A step's estimate is the one its plan was made on (the last of its frames).
    conds = {name: planned_on_only(cond) for name, cond in loaded.items()}
    per = {name: _condition_summary(cond, conds) for name, cond in conds.items()}
    tests = study_tests(conds)
    accuracy = {name: stats.step_accuracy(cond) for name, cond in conds.items() if cond.log is not None}
    compared, board = comparisons(conds), leaderboard(conds, per, accuracy)
    return ScenarioSummary(per, [n for n in expected if n not in conds], unreadable, tests,
                           _oracle_analysis(conds, per), _distribution(conds, per),
                           consistency(conds, per, tests), accuracy, compared, board,
                           frame_rows(loaded, per, accuracy),
                           verdict=verdict(conds, per, board, compared, STEP_COUNTS))


def definitions() -> Definitions:
    return Definitions(SUCCESS_THRESHOLD, IMPROVABLE_BELOW, FULLY_EXPOSED, NEAR_FULLY_EXPOSED,
                       stats.CONFIDENCE)


def summarise_folder(run_dir: Path, workers: int | None = None,
                     mapper: Mapper | None = None) -> tuple[RunSummary, dict[str, Loaded]]:
    """The run's summary and its loaded conditions by scenario (for the plots); the folders
    are read by ``mapper`` if given, else by ``workers`` processes (default
    ``load.load_workers()``)."""
    experiment = read_json(run_dir / EXPERIMENT_FILE)
    named = experiment.get("conditions")
    planned = named if isinstance(named, dict) else {}
    settings = RecordedSettings(**{k: experiment.get(k, f.default)
                           for k, f in RecordedSettings.__dataclass_fields__.items()})
    if not settings.errors:  # a resumed study keeps an empty record of errors: none
        settings = replace(settings, errors=OMITTED)
    scenarios, loaded = {}, {}
    names = scenarios_of(run_dir, experiment)
    if mapper is not None:
        read = {s: load_scenario(run_dir / s, mapper) for s in names}
    else:
        with parallel_mapper(workers) as pool:
            read = {s: load_scenario(run_dir / s, pool) for s in names}
    for scenario in names:
        conds, unreadable = read[scenario]
        loaded[scenario] = conds
        # A run that lists no plan is measured against the study of the built-ins (a plugin
        # installed on this machine since is no missing condition of it).
        expected = planned.get(scenario) or [c.name for c in conditions()
                                             if is_builtin(c.method)]
        scenarios[scenario] = summarise_scenario(conds, unreadable, expected)
    # every bag's stage latencies, each bag's messages once
    bagged = [(cond, stats.stage_samples(cond.records, cond.log.received))
              for conds in loaded.values() for cond in conds.values()
              if cond.log is not None and cond.prefix_of is None]
    latency = stats.summarise_stages(stats.merge_samples(samples for _, samples in bagged))
    return (RunSummary(run_dir.name, settings, definitions(), PAPER, scenarios,
                       evaluate_targets(scenarios, loaded), latency=latency,
                       planning_latency=_planning_latency(bagged)), loaded)


def _planning_latency(bagged: list[tuple[LoadedCondition, dict[str, list[float]]]]
                      ) -> list[BudgetLatency]:
    """The planner node's estimate -> pull per planning budget, like for like: BEST_METHOD's
    conditions that differ from its main ones in the budget only (its estimates carry the
    posterior modes the samples are drawn from; the built-in planner, the default objective)."""
    by_budget: dict[tuple[int, int], tuple[list[str], list[float]]] = {}
    for cond, samples in bagged:
        c = cond.condition
        if c is None or c.method != BEST_METHOD or (
                replace(c, num_candidates=STUDY_CANDIDATES, samples=None)
                != main_condition(BEST_METHOD, c.steps)):
            continue
        names, values = by_budget.setdefault((c.num_candidates, c.search_samples), ([], []))
        if cond.name not in names:
            names.append(cond.name)
        values.extend(samples[stats.PLANNING_STAGE])
    return [BudgetLatency(BEST_METHOD, candidates, count, names,
                          stats.summarise_stage(stats.PLANNING_STAGE, values))
            for (candidates, count), (names, values) in sorted(by_budget.items())]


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
