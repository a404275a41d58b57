"""Frames per observation (the simulator as a camera, the estimator as a recursive filter):
recovery and RMSE against K for the study's best estimator, as a table and a plot.

A row per step count and K: the condition with K frames per observation (K = 1: the main
condition), its oracle recovery (the one-frame oracle's: the oracle needs no frames), the RMSE
and calibration of the estimates the plans were made on (the last frame of each observation)
and of the first frames, and a paired t-test of its improvement against the one-frame
condition's. These conditions are outside the paper's setting and its targets.
"""
from __future__ import annotations

from dataclasses import replace
import numpy as np

from tissue_record.layout import FRAMES_KEY

from ..study import (STUDY_CANDIDATES, FRAME_COUNTS, STUDY_SAMPLES, Condition, frame_conditions,
                     same_budget_oracle)
from . import fmt, stats
from .accuracy import pooled_calibration
from .effects import t_test_of
from .load import LoadedCondition
from .schema import ConditionSummary, FramesRow, ScenarioSummary, StepAccuracy


def frames_of(cond: LoadedCondition) -> int:
    """Frames per observation the condition ran with (metrics.json; 1 for a run without)."""
    try:
        return int(cond.info.extra.get(FRAMES_KEY, 1))
    except (TypeError, ValueError):
        return 1


def first_frame_rmse(cond: LoadedCondition) -> float | None:
    """RMSE of each observation's first frame's estimate (completed episodes), from the bag."""
    log = cond.log
    if log is None:
        return None
    errors = []
    for r in cond.completed:
        for stamp in r.stamps:
            frames = log.step_frames(stamp)
            first = frames[0] if frames else None
            if first is not None and first in log.estimates and stamp in log.true:
                errors.append(((log.estimates[first] - log.true[stamp]) ** 2).sum(-1))
    return float(np.sqrt(np.mean(errors))) if errors else None


def frame_rows(conds: dict[str, LoadedCondition], per: dict[str, ConditionSummary],
               accuracy: dict[str, list[StepAccuracy]]) -> list[FramesRow]:
    """The rows of the conditions present, by step count then K."""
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
                pooled_calibration(accuracy.get(c.name, [])), test,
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
    search = fmt.search(STUDY_CANDIDATES, STUDY_SAMPLES)
    return lines + fmt.table(["condition", "steps", "K", "n", f"recovery at {search}",
                              "RMSE (planned on)",
                              "RMSE (first frame)", "calibration", "vs one frame",
                              "one frame, same episodes"], rows)


def planned_on_only(cond: LoadedCondition) -> LoadedCondition:
    """With more than one frame per observation, the condition with its log restricted to the
    frames its plans were made on (and its final observations' last frames): the estimates a
    step's metrics use. One frame: the condition as it is."""
    if frames_of(cond) == 1 or cond.log is None:
        return cond
    stamps = {s for r in cond.records for s in r.stamps}
    pulled = {s for r in cond.records for s in r.stamps[:-1]}
    return replace(cond, log=cond.log.restricted(stamps, pulled))
