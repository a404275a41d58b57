"""Every number of the report, from loaded conditions (see load), as summary dataclasses.

Per-condition outcomes come from the episode records of metrics.json, never from the summary
fields stored beside them (those are only cross-checked); estimation error, pull outcomes and
the exposure re-check from the bag's step log.
"""
from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from tissue_estimator.registry import is_builtin
from tissue_record.bag.steplog import ABSENT
from tissue_record.layout import EXPERIMENT_FILE, read_json
from tissue_record.metrics import (FULLY_EXPOSED, IMPROVABLE_BELOW, SUCCESS_THRESHOLD,
                                   EpisodeRecord, summarise)

from ..study import (BEST_METHOD, BUDGETS, STUDY_CANDIDATES, METHOD_ORDER, ORACLE_BASELINE,
                     PAPER_METHOD, PAPER_TESTED_AGAINST, REFERENCE_METHOD, STEP_COUNTS, Condition,
                     budget_conditions, condition_names, conditions, main_condition,
                     same_budget_oracle)
from . import stats
from .accuracy import step_accuracy
from .checks import consistency
from .effects import comparisons, t_test_of
from .frames import frame_rows, planned_on_only
from .leaderboard import leaderboard
from .latency import (PLANNING_STAGE, BudgetLatency, merge_samples, stage_samples,
                      summarise_stage, summarise_stages)
from .load import (Loaded, LoadedCondition, Mapper, exposures_from_log, load_scenario, parallel_mapper,
                   scenarios_of)
from .paper import PAPER
from .schema import (OMITTED, BagStats, ConditionSummary, Definitions, Distribution, Histogram,
                     InitialExposures, OracleAnalysis, OraclePoint, RunSummary, ScenarioSummary,
                     RecordedSettings, TestResult, UnreadableBag)
from .targets import evaluate_targets
from .verdict import verdict


NEAR_FULLY_EXPOSED = 0.99
"""A second, looser reading of the paper's 'exposure_0 ~ 1.0'."""


def _tests(conds: Loaded) -> list[TestResult]:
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
    tests = _tests(conds)
    accuracy = {name: step_accuracy(cond) for name, cond in conds.items() if cond.log is not None}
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
    bagged = [(cond, stage_samples(cond.records, cond.log.received))
              for conds in loaded.values() for cond in conds.values()
              if cond.log is not None and cond.prefix_of is None]
    latency = summarise_stages(merge_samples(samples for _, samples in bagged))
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
        values.extend(samples[PLANNING_STAGE])
    return [BudgetLatency(BEST_METHOD, candidates, count, names,
                          summarise_stage(PLANNING_STAGE, values))
            for (candidates, count), (names, values) in sorted(by_budget.items())]
