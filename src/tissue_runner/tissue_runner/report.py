"""``tissue-report``: the main experiment's report, from a run folder. No rclpy.

Input: ``RUN/experiment.json`` (optional) and, per scenario and condition,
``RUN/<scenario>/<condition>/{metrics.json, bag/, params.yaml}``. Output: ``RUN/summary.json``
(every number of the report), ``RUN/report.md`` and ``RUN/plots/*.png``.

Where the numbers come from, so anyone can recompute them:
- every per-condition outcome (improvement, CI, success, recovery, episode counts, tests,
  oracle analysis, distribution) from the *episode records* of metrics.json, never from the
  summary fields stored beside them (those are only cross-checked);
- estimation error (RMSE), pull statistics (missed grasps) and the exposure re-check from the
  bag: true meshes, estimates and pulls are matched by header stamp, the target is the bag's
  ``/tissue/target``, decoded with the same codecs and exposure function the runner uses.

``python -m tissue_runner.report RUN_DIR``
"""
from __future__ import annotations

import argparse
import json
import math
import warnings
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection, PolyCollection
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from rosbags.highlevel import AnyReader, AnyReaderError
from scipy import stats

from tissue_sim.codecs import MessageError, decode_mesh, decode_pull, decode_target, stamp_to_ns
from tissue_sim.exposure import Target, exposure
from tissue_sim.grid import TRIANGLES
from tissue_sim.physics import nearest_vertex
from tissue_sim.topics import MESH_ESTIMATE_TOPIC, MESH_TRUE_TOPIC, PULL_COMMAND_TOPIC, TARGET_TOPIC
from tissue_sim.world import GRASP_TOLERANCE

from .experiment import BUDGETS, DEFAULT_CANDIDATES, METHODS, SCENARIO_ORDER, conditions
from .metrics import (FULLY_EXPOSED, IMPROVABLE_BELOW, SUCCESS_THRESHOLD, EpisodeRecord, RunInfo,
                      load_metrics, summarise)
from .recorder import TYPESTORE

# tissue_sim.interfaces holds these names but imports rclpy, which the report must not need.
_BAG_TOPICS = (MESH_TRUE_TOPIC, MESH_ESTIMATE_TOPIC, PULL_COMMAND_TOPIC, TARGET_TOPIC)

NEAR_FULLY_EXPOSED = 0.99
"""A second, looser reading of the paper's 'exposure_0 ~ 1.0'."""
CONFIDENCE = 0.95
SIGNIFICANCE = 0.05
STEP_COUNTS = (1, 2)
_PREFERRED_ORDER = ("oracle", "learned", "pca_map", "naive")
ESTIMATOR_ORDER = tuple(sorted(METHODS, key=lambda m: (_PREFERRED_ORDER + (m,)).index(m)))
"""Table order: the reference first, then the paper's estimator, ours, the baseline."""
ORACLE_BUDGET = "oracle_1step"
"""The oracle analysis' 200-candidate point is the main single-step oracle condition."""
DPI = 110

PAPER: dict[str, Any] = {
    "source": "Yang, Thompson, Konidaris: Deformable State Estimation for Autonomous Surgical "
              "Tissue Retraction Under Partial Observability",
    "scenario": "paper",
    "episodes": 200,
    "num_candidates": DEFAULT_CANDIDATES,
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
"""The paper's figures, as printed (only the paper scenario is compared with them)."""


# --------------------------------------------------------------------------------------------
# Loading
# --------------------------------------------------------------------------------------------
@dataclass
class _Condition:
    """One condition's metrics: its records and, for completed episodes, improvement by index."""

    name: str
    folder: Path
    info: RunInfo
    records: list[EpisodeRecord]
    stored: dict[str, Any]
    improvement: dict[int, float] = field(init=False)

    def __post_init__(self) -> None:
        self.improvement = {r.index: r.improvement for r in self.records
                            if r.improvement is not None}

    @property
    def completed(self) -> list[EpisodeRecord]:
        return [r for r in self.records if r.improvement is not None]


def _load_condition(folder: Path) -> _Condition:
    info, records = load_metrics(folder / "metrics.json")
    stored = json.loads((folder / "metrics.json").read_text())
    return _Condition(folder.name, folder, info, records, stored)


def _read_json(path: Path) -> dict[str, Any]:
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return {}
    return data if isinstance(data, dict) else {}


def _expected_conditions() -> list[str]:
    return [c.name for c in conditions()]


def _scenarios_of(run_dir: Path, experiment: dict[str, Any]) -> list[str]:
    """Scenarios named by experiment.json or found on disk, in the study's order."""
    found = {p.name for p in run_dir.iterdir() if p.is_dir() and any(p.glob("*/metrics.json"))}
    named = [s for s in experiment.get("scenarios", []) if isinstance(s, str)]
    everything = set(found) | set(named)
    return ([s for s in SCENARIO_ORDER if s in everything]
            + sorted(everything - set(SCENARIO_ORDER)))


# --------------------------------------------------------------------------------------------
# Statistics
# --------------------------------------------------------------------------------------------
def _finite(x: Any) -> float | None:
    """A JSON-safe float: NaN and inf (undefined statistics) become None."""
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def _mean_ci(values: np.ndarray) -> tuple[float | None, list[float] | None]:
    """Mean and its two-sided t-distribution confidence interval (None below two values)."""
    if values.size == 0:
        return None, None
    mean = float(values.mean())
    if values.size < 2:
        return mean, None
    sem = values.std(ddof=1) / math.sqrt(values.size)
    half = float(stats.t.ppf(0.5 + CONFIDENCE / 2, values.size - 1) * sem)
    return mean, [mean - half, mean + half]


def _paired_arrays(a: _Condition, b: _Condition) -> tuple[np.ndarray, np.ndarray]:
    """Improvements of the episodes completed in both conditions, paired by episode index."""
    common = sorted(a.improvement.keys() & b.improvement.keys())
    return (np.array([a.improvement[k] for k in common], dtype=np.float64),
            np.array([b.improvement[k] for k in common], dtype=np.float64))


def _run_test(kind: str, x: np.ndarray, y: np.ndarray) -> tuple[float | None, float | None]:
    if min(x.size, y.size) < 2:
        return None, None
    with warnings.catch_warnings():
        # Identical samples (zero variance) give NaN with a warning; reported as undefined.
        warnings.simplefilter("ignore", RuntimeWarning)
        result = stats.ttest_rel(x, y) if kind == "paired" else stats.ttest_ind(x, y)
    return _finite(result.statistic), _finite(result.pvalue)


_TEST_NAMES = {
    "paired": "paired t-test (scipy.stats.ttest_rel)",
    "independent": "independent two-sample t-test, equal variances (scipy.stats.ttest_ind)",
}


def _test(label: str, kind: str, a: _Condition, b: _Condition,
          paper_pvalue: float | None = None) -> dict[str, Any]:
    """One t-test of condition a against b; mean_difference is a minus b."""
    if kind == "paired":
        x, y = _paired_arrays(a, b)
        diff = float((x - y).mean()) if x.size else None
        n = int(x.size)
    else:
        x = np.array(list(a.improvement.values()), dtype=np.float64)
        y = np.array(list(b.improvement.values()), dtype=np.float64)
        diff = float(x.mean() - y.mean()) if x.size and y.size else None
        n = int(x.size + y.size)
    statistic, pvalue = _run_test(kind, x, y)
    out = {"name": label, "test": _TEST_NAMES[kind], "kind": kind, "a": a.name, "b": b.name,
           "n": n, "n_a": int(x.size), "n_b": int(y.size), "mean_difference": diff,
           "statistic": statistic, "pvalue": pvalue}
    if paper_pvalue is not None:
        out["paper_pvalue"] = paper_pvalue
    return out


def _tests(conds: dict[str, _Condition]) -> list[dict[str, Any]]:
    """The study's tests, for the conditions present."""
    plan: list[tuple[str, str, str, str, float | None]] = []
    for steps in STEP_COUNTS:
        for other in ("oracle", "naive", "pca_map"):
            plan.append((f"learned vs {other}, {steps} step", "paired",
                         f"learned_{steps}step", f"{other}_{steps}step", None))
    for method in ESTIMATOR_ORDER:
        plan.append((f"{method}: 2 steps vs 1 step", "paired", f"{method}_2step",
                     f"{method}_1step", None))
    top = f"{ORACLE_BUDGET}_{max(BUDGETS)}cand"
    plan.append((f"oracle {max(BUDGETS)} vs {DEFAULT_CANDIDATES} candidates", "independent", top,
                 ORACLE_BUDGET, PAPER["oracle_analysis"]["ttest_ind_pvalue_200_vs_2000"]))
    # The budget conditions run the same episodes, so the paired test is the sharper one.
    plan.append((f"oracle {max(BUDGETS)} vs {DEFAULT_CANDIDATES} candidates (paired)", "paired",
                 top, ORACLE_BUDGET, None))
    return [_test(label, kind, conds[a], conds[b], paper_p)
            for label, kind, a, b, paper_p in plan if a in conds and b in conds]


# --------------------------------------------------------------------------------------------
# Bags
# --------------------------------------------------------------------------------------------
@dataclass
class _BagContent:
    """What a condition's bag holds, keyed by header stamp (ns)."""

    target: Target | None = None
    true: dict[int, np.ndarray] = field(default_factory=dict)
    estimates: dict[int, np.ndarray] = field(default_factory=dict)
    pulls: dict[int, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)
    unusable: int = 0
    """Messages the codecs refuse (the runner skips them as well)."""


def _read_bag(bag: Path) -> _BagContent:
    """Decode the bag's meshes, pulls and target with the runner's codecs.

    rosbags deserialises into its own dataclasses; the codecs only read fields by name, so they
    decode those as they decode rclpy messages. A repeated stamp keeps the latest message and
    the latest target wins, as in the runner.
    """
    content = _BagContent()
    with AnyReader([bag], default_typestore=TYPESTORE) as reader:
        conns = [c for c in reader.connections if c.topic in _BAG_TOPICS]
        for conn, _, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            try:
                if conn.topic == TARGET_TOPIC:
                    content.target = decode_target(msg)
                elif conn.topic == MESH_TRUE_TOPIC:
                    content.true[stamp_to_ns(msg.header.stamp)] = decode_mesh(msg)
                elif conn.topic == MESH_ESTIMATE_TOPIC:
                    content.estimates[stamp_to_ns(msg.header.stamp)] = decode_mesh(msg)
                else:
                    content.pulls[stamp_to_ns(msg.header.stamp)] = decode_pull(msg)
            except MessageError:
                content.unusable += 1
    return content


def _exposures_from_bag(records: list[EpisodeRecord], content: _BagContent) -> list[list[float]]:
    if content.target is None:
        raise ValueError(f"the bag has no {TARGET_TOPIC}")
    out = []
    for r in records:
        missing = [s for s in r.stamps if s not in content.true]
        if missing:
            raise ValueError(f"episode {r.index}: no {MESH_TRUE_TOPIC} with stamp {missing[0]}")
        out.append([exposure(content.true[s], content.target) for s in r.stamps])
    return out


def recompute_metrics_from_bag(condition_dir: Path) -> list[list[float]]:
    """Each episode's exposures (metrics.json order) recomputed from the bag's true meshes.

    The true mesh of each recorded stamp is decoded from ``bag/`` (float32, as the runner
    decodes it) and scored with ``tissue_sim.exposure.exposure`` against the target decoded
    from the bag's ``/tissue/target``: the result must equal metrics.json exactly. ValueError
    if the bag lacks the target or a recorded stamp.
    """
    condition_dir = Path(condition_dir)
    _, records = load_metrics(condition_dir / "metrics.json")
    return _exposures_from_bag(records, _read_bag(condition_dir / "bag"))


def _grasp_tolerance(condition_dir: Path) -> float:
    """The simulator's grasp_tolerance from the condition's params.yaml, else its default."""
    try:
        params = yaml.safe_load((condition_dir / "params.yaml").read_text()) or {}
        value = params["tissue_sim"]["ros__parameters"]["grasp_tolerance"]
        return float(value)
    except (OSError, yaml.YAMLError, KeyError, TypeError, ValueError):
        return GRASP_TOLERANCE


def _rmse(content: _BagContent) -> tuple[float | None, int, int]:
    """Mean over observations of the per-vertex RMSE, pairs used, estimates without a true mesh."""
    per_observation = []
    unpaired = 0
    for stamp in sorted(content.estimates):  # sorted: a deterministic summation order
        true = content.true.get(stamp)
        if true is None:
            unpaired += 1
            continue
        error = content.estimates[stamp].astype(np.float64) - true.astype(np.float64)
        per_observation.append(math.sqrt(float((error ** 2).sum(axis=-1).mean())))
    mean = float(np.mean(per_observation)) if per_observation else None
    return mean, len(per_observation), unpaired


def _pull_outcomes(record: EpisodeRecord, content: _BagContent, tolerance: float) -> list[str]:
    """'missed', 'noop', 'moved' or 'absent' for each applied pull of an episode.

    The simulator grasps the TRUE vertex nearest the planner's grasp point (planned on the
    estimate); farther than the tolerance from every true vertex, nothing moves and the step
    is spent. The pull answering an episode's last observation is never applied.
    """
    outcomes = []
    for stamp in record.stamps[:-1]:
        pull, mesh = content.pulls.get(stamp), content.true.get(stamp)
        if pull is None or mesh is None:
            outcomes.append("absent")
        elif nearest_vertex(mesh, pull[0])[1] > tolerance:
            outcomes.append("missed")
        elif np.array_equal(pull[0], pull[1]):
            outcomes.append("noop")
        else:
            outcomes.append("moved")
    return outcomes


def _bag_stats(cond: _Condition) -> dict[str, Any] | None:
    """RMSE, pull outcomes and the exposure re-check of one condition's bag (None: no bag)."""
    bag = cond.folder / "bag"
    if not bag.is_dir():
        return None
    try:
        content = _read_bag(bag)
    except (OSError, AnyReaderError) as err:
        return {"error": f"unreadable bag: {err}"}
    rmse, pairs, unpaired = _rmse(content)
    tolerance = _grasp_tolerance(cond.folder)
    counts = {"moved": 0, "noop": 0, "missed": 0, "absent": 0}
    missed_episodes = []
    for r in cond.completed:
        outcomes = _pull_outcomes(r, content, tolerance)
        for o in outcomes:
            counts[o] += 1
        if "missed" in outcomes:
            missed_episodes.append(r.index)
    try:
        recomputed = _exposures_from_bag(cond.records, content)
        worst = max((abs(a - b) for r, again in zip(cond.records, recomputed)
                     for a, b in zip(r.exposures, again)), default=0.0)
        reproduced = all(r.exposures == again for r, again in zip(cond.records, recomputed))
        reason = None
    except ValueError as err:
        worst, reproduced, reason = None, False, str(err)
    return {"rmse": rmse, "rmse_pairs": pairs, "estimates_unpaired": unpaired,
            "pulls": counts["moved"] + counts["noop"] + counts["missed"],
            "missed_grasps": counts["missed"], "noop_pulls": counts["noop"],
            "pulls_not_in_bag": counts["absent"], "missed_grasp_episodes": missed_episodes,
            "grasp_tolerance": tolerance, "unusable_messages": content.unusable,
            "exposures_reproduced": reproduced, "max_exposure_difference": worst,
            "reproduction_error": reason}


# --------------------------------------------------------------------------------------------
# Summary
# --------------------------------------------------------------------------------------------
def _initial_distribution(records: list[EpisodeRecord]) -> dict[str, Any]:
    initial = np.array([r.exposures[0] for r in records], dtype=np.float64)
    n = int(initial.size)
    share = (lambda mask: float(mask.mean()) if n else None)
    return {"n": n,
            "fully_exposed": int((initial >= FULLY_EXPOSED).sum()),
            "fully_exposed_share": share(initial >= FULLY_EXPOSED),
            "near_fully_exposed_share": share(initial >= NEAR_FULLY_EXPOSED),
            "improvable": int((initial < IMPROVABLE_BELOW).sum()),
            "improvable_share": share(initial < IMPROVABLE_BELOW)}


def _condition_summary(cond: _Condition) -> dict[str, Any]:
    done = cond.completed
    base = summarise(cond.records)  # the runner's own definitions of mean and success
    improvements = np.array([r.improvement for r in done], dtype=np.float64)
    _, ci = _mean_ci(improvements)
    bag = _bag_stats(cond)
    return {"method": cond.info.method, "steps": cond.info.steps,
            "num_candidates": cond.info.num_candidates, "scenario": cond.info.scenario,
            "seed": cond.info.seed, "episodes_requested": cond.info.episodes,
            "episodes_recorded": len(cond.records),
            "n": base["episodes_completed"], "failed": base["episodes_failed"],
            "mean_improvement": base["mean_improvement"], "ci95": ci,
            "std": float(improvements.std(ddof=1)) if improvements.size > 1 else None,
            "success_rate": base["success_rate"],
            "successes": int((improvements > SUCCESS_THRESHOLD).sum()),
            "recovery": None,  # filled in once the oracle of the same step count is known
            "initial": _initial_distribution(done),
            "rmse": bag.get("rmse") if bag else None,
            "bag": bag}


def _ratio(a: float | None, b: float | None) -> float | None:
    return a / b if a is not None and b is not None and b > 0 else None


def _change(new: float | None, old: float | None) -> float | None:
    """Relative change new/old - 1 (None when old is not positive)."""
    ratio = _ratio(new, old)
    return ratio - 1.0 if ratio is not None else None


def _oracle_analysis(conds: dict[str, _Condition], summary: dict[str, dict]) -> dict[str, Any]:
    # Candidate counts by condition name: the settings check flags a run that disagrees.
    budget = {ORACLE_BUDGET: DEFAULT_CANDIDATES, **{f"{ORACLE_BUDGET}_{n}cand": n for n in BUDGETS}}
    names = list(budget)
    points = [{"condition": name, "num_candidates": budget[name],
               "n": summary[name]["n"], "mean_improvement": summary[name]["mean_improvement"],
               "ci95": summary[name]["ci95"], "success_rate": summary[name]["success_rate"]}
              for name in names if name in conds]
    first = summary.get(names[0], {})
    last = summary.get(names[-1], {})
    rates = {p["success_rate"] for p in points}
    return {"points": points,
            "change_200_to_2000": _change(last.get("mean_improvement"),
                                          first.get("mean_improvement")),
            "success_constant": len(rates) == 1 if len(points) > 1 else None}


def _distribution(conds: dict[str, _Condition], summary: dict[str, dict]) -> dict[str, Any] | None:
    """Initial-exposure distribution and the oracle's success where success is possible."""
    order = [ORACLE_BUDGET] + [n for n in _expected_conditions() if n != ORACLE_BUDGET]
    source = next((n for n in order if n in conds and conds[n].completed),
                  next((n for n in sorted(conds) if conds[n].completed), None))
    if source is None:
        return None
    done = conds[source].completed
    initial = np.array([r.exposures[0] for r in done], dtype=np.float64)
    # Fully exposed starts get their own bar: they would hide in the last bin otherwise.
    counts, edges = np.histogram(initial[initial < FULLY_EXPOSED], bins=20, range=(0.0, 1.0))
    improvable = [r for r in done if r.exposures[0] < IMPROVABLE_BELOW]
    successes = sum(r.improvement > SUCCESS_THRESHOLD for r in improvable)
    return {**_initial_distribution(done), "source": source,
            "source_method": summary[source]["method"],
            "between_improvable_and_full": int(((initial >= IMPROVABLE_BELOW)
                                                 & (initial < FULLY_EXPOSED)).sum()),
            "successes_on_improvable": int(successes),
            "success_on_improvable": successes / len(improvable) if improvable else None,
            "histogram": {"edges": edges.tolist(), "counts": counts.tolist(),
                          "note": "initial exposures below 1.0; fully_exposed counts the rest"}}


SUCCESS_BOUND = "success rate <= improvable share"


def _check(kind: str, passed: bool | None, detail: str,
           condition: str | None = None) -> dict[str, Any]:
    name = f"{condition}: {kind}" if condition else kind
    return {"check": name, "kind": kind, "condition": condition, "passed": passed, "detail": detail}


def _consistency(conds: dict[str, _Condition], summary: dict[str, dict],
                 tests: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Relations that must hold on any correct data, each as pass/fail with its numbers."""
    checks = []
    for name, s in summary.items():
        if s["n"] == 0:
            continue
        share = s["initial"]["improvable_share"]
        checks.append(_check(SUCCESS_BOUND, s["success_rate"] <= share,
                             f"success {s['success_rate']:.3f}, improvable {share:.3f} "
                             f"({s['initial']['improvable']}/{s['n']})", name))
        exposures = [e for r in conds[name].records for e in r.exposures]
        checks.append(_check("exposures within [0, 1]", all(0.0 <= e <= 1.0 for e in exposures),
                             f"min {min(exposures):.4f}, max {max(exposures):.4f}", name))
    one, two = summary.get("oracle_1step"), summary.get("oracle_2step")
    if one and two and one["n"] and two["n"]:
        paired = _find_test({"tests": tests}, "oracle_2step", "oracle_1step")
        p = f", paired p = {_p(paired['pvalue'])}" if paired else ""
        checks.append(_check("oracle: 2-step mean improvement >= 1-step",
                             two["mean_improvement"] >= one["mean_improvement"],
                             f"2 steps {two['mean_improvement']:.4f}, 1 step "
                             f"{one['mean_improvement']:.4f}{p}"))
    # Every condition replays the same seeded episodes: their first exposures must agree.
    first: dict[int, dict[str, float]] = {}
    for name, cond in conds.items():
        for r in cond.records:
            if r.exposures:
                first.setdefault(r.index, {})[name] = r.exposures[0]
    differing = sorted(k for k, by in first.items() if len(set(by.values())) > 1)
    if len(conds) > 1:
        checks.append(_check("all conditions start from the same initial exposures", not differing,
                             f"{len(first)} episode indices compared" +
                             (f"; differ at {differing[:10]}" if differing else "")))
    expected = {c.name: c for c in conditions()}
    for name, cond in conds.items():
        again = summarise(cond.records)
        keys = ("mean_improvement", "success_rate", "episodes_completed", "episodes_failed")
        stored = {k: cond.stored.get(k) for k in keys}
        same = all(stored[k] == again[k] or (stored[k] is not None and again[k] is not None
                                             and math.isclose(stored[k], again[k], abs_tol=1e-12))
                   for k in keys)
        checks.append(_check("metrics.json summary matches its episode records", same,
                             "" if same else f"stored {stored}, from records "
                             f"{ {k: again[k] for k in keys} }", name))
        if name in expected:
            want = expected[name]
            got = (cond.info.method, cond.info.steps, cond.info.num_candidates)
            ok = got == (want.method, want.steps, want.num_candidates)
            checks.append(_check("recorded method/steps/candidates match the name", ok,
                                 f"recorded {got}" + ("" if ok else f", expected "
                                 f"{(want.method, want.steps, want.num_candidates)}"), name))
        bag = summary[name]["bag"]
        if bag is not None:
            ok = bag.get("exposures_reproduced", False)
            detail = (bag.get("error") or bag.get("reproduction_error")
                      or f"max difference {bag['max_exposure_difference']:.3g}")
            checks.append(_check("bag reproduces metrics.json exposures", ok, detail, name))
    return checks


def _load_scenario(folder: Path) -> tuple[dict[str, _Condition], dict[str, str]]:
    """A scenario's conditions (study order, then any others) and the unreadable ones."""
    loaded, unreadable = {}, {}
    for path in sorted(folder.glob("*/metrics.json")) if folder.is_dir() else []:
        try:
            loaded[path.parent.name] = _load_condition(path.parent)
        except (OSError, ValueError, KeyError, TypeError) as err:
            unreadable[path.parent.name] = f"{type(err).__name__}: {err}"
    order = [n for n in _expected_conditions() if n in loaded] + sorted(
        set(loaded) - set(_expected_conditions()))
    return {n: loaded[n] for n in order}, unreadable


def _add_recovery(per: dict[str, dict[str, Any]]) -> None:
    """Recovery of each main (200-candidate) condition against the oracle of its step count."""
    main = {c.name: c for c in conditions() if c.num_candidates == DEFAULT_CANDIDATES}
    for name, s in per.items():
        oracle = per.get(f"oracle_{main[name].steps}step") if name in main else None
        if oracle is not None:
            s["recovery"] = _ratio(s["mean_improvement"], oracle["mean_improvement"])


def _add_missed_grasp_outcomes(conds: dict[str, _Condition],
                               per: dict[str, dict[str, Any]]) -> None:
    """Mean improvement on the episodes with a missed grasp, and the oracle's on the same ones."""
    for name, s in per.items():
        bag = s["bag"]
        if not bag or not bag.get("missed_grasp_episodes"):
            continue
        episodes = bag["missed_grasp_episodes"]
        oracle = conds.get(f"oracle_{s['steps']}step")
        for key, cond in (("missed_episodes_mean_improvement", conds[name]),
                          ("missed_episodes_oracle_mean_improvement", oracle)):
            values = [cond.improvement[k] for k in episodes if cond and k in cond.improvement]
            bag[key] = float(np.mean(values)) if values else None


def _summarise(run_dir: Path) -> tuple[dict[str, Any], dict[str, dict[str, _Condition]]]:
    run_dir = Path(run_dir)
    experiment = _read_json(run_dir / "experiment.json")
    planned = experiment.get("conditions") if isinstance(experiment.get("conditions"), dict) else {}
    out: dict[str, Any] = {"run": run_dir.name, "settings": _settings(experiment),
                           "definitions": {"success_threshold": SUCCESS_THRESHOLD,
                                           "improvable_below": IMPROVABLE_BELOW,
                                           "fully_exposed": FULLY_EXPOSED,
                                           "near_fully_exposed": NEAR_FULLY_EXPOSED,
                                           "confidence": CONFIDENCE},
                           "paper": PAPER, "scenarios": {}}
    loaded = {}
    for scenario in _scenarios_of(run_dir, experiment):
        conds, unreadable = _load_scenario(run_dir / scenario)
        loaded[scenario] = conds
        per = {name: _condition_summary(cond) for name, cond in conds.items()}
        _add_recovery(per)
        _add_missed_grasp_outcomes(conds, per)
        tests = _tests(conds)
        expected = planned.get(scenario) or _expected_conditions()
        out["scenarios"][scenario] = {
            "conditions": per,
            "missing_conditions": [n for n in expected if n not in conds],
            "unreadable_conditions": unreadable,
            "tests": tests,
            "oracle_analysis": _oracle_analysis(conds, per),
            "distribution": _distribution(conds, per),
            "consistency": _consistency(conds, per, tests),
        }
    return out, loaded


def summarise_run(run_dir: Path) -> dict[str, Any]:
    """Every number of the report, from the per-condition metrics.json files and bags.

    Deterministic: the same run folder gives the same summary (no clock, no absolute paths).
    """
    return _summarise(run_dir)[0]


def _settings(experiment: dict[str, Any]) -> dict[str, Any]:
    keys = ("seed", "episodes", "scenarios", "started", "machine", "total_elapsed_s", "jobs",
            "elapsed_s", "exit_codes")
    return {k: experiment.get(k) for k in keys}


# --------------------------------------------------------------------------------------------
# Text
# --------------------------------------------------------------------------------------------
def _f(x: float | None, digits: int = 4) -> str:
    return "n/a" if x is None else f"{x:.{digits}f}"


def _pct(x: float | None, digits: int = 1, sign: bool = False) -> str:
    return "n/a" if x is None else f"{100 * x:{'+' if sign else ''}.{digits}f}%"


def _p(x: float | None) -> str:
    return "n/a" if x is None else f"{x:.3g}"


def _ci(ci: list[float] | None) -> str:
    return "" if ci is None else f" [{ci[0]:.4f}, {ci[1]:.4f}]"


def _table(header: list[str], rows: Iterable[list[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return lines + [""]


def _paper_recovery(name: str) -> tuple[float | None, bool]:
    """The paper's recovery for a condition: printed, else derived from its means."""
    fig = PAPER["conditions"].get(name, {})
    if "recovery" in fig:
        return fig["recovery"], False
    oracle = PAPER["conditions"].get(f"oracle_{name.split('_')[-1]}", {})
    derived = _ratio(fig.get("mean_improvement"), oracle.get("mean_improvement"))
    return derived, derived is not None


def _results_section(scenario: str, s: dict[str, Any]) -> list[str]:
    paper = scenario == PAPER["scenario"]
    header = ["estimator", "steps", "mean improvement [95% CI]", "success", "oracle recovery",
              "completed / failed"]
    if paper:
        header += ["paper: mean", "paper: success", "paper: recovery"]
    rows = []
    for steps in STEP_COUNTS:
        for method in ESTIMATOR_ORDER:
            name = f"{method}_{steps}step"
            c = s["conditions"].get(name)
            row = [method, str(steps)]
            if c:
                row += [f"{_f(c['mean_improvement'])}{_ci(c['ci95'])}", _pct(c["success_rate"]),
                        _pct(c["recovery"]), f"{c['n']} / {c['failed']}"]
            else:
                row += ["not run", "", "", ""]
            if paper:
                fig = PAPER["conditions"].get(name)
                rec, derived = _paper_recovery(name)
                rec_text = ("" if method == "oracle"
                            else _pct(rec) + (" (derived)" if derived else ""))
                row += ([_f(fig["mean_improvement"]), _pct(fig["success_rate"]), rec_text]
                        if fig else ["not reported", "", ""])
            rows.append(row)
    lines = ["### Results", "",
             f"Improvement = final minus initial exposure; success = improvement > "
             f"{SUCCESS_THRESHOLD}; oracle recovery = mean improvement / the oracle's at the same "
             f"step count; CI from the t-distribution over completed episodes.", ""]
    if paper:
        lines += ["The paper's figures are as printed; 'derived' recoveries are computed from its "
                  "means. `pca_map` is ours, not in the paper.", ""]
    return lines + _table(header, rows)


def _tests_section(s: dict[str, Any]) -> list[str]:
    rows = [[t["name"], t["test"], f"{t['a']} − {t['b']}", str(t["n"]) if t["kind"] == "paired"
             else f"{t['n_a']} + {t['n_b']}", _f(t["mean_difference"]), _f(t["statistic"], 3),
             _p(t["pvalue"]), _p(t.get("paper_pvalue"))] for t in s["tests"]]
    return (["### Statistics", "",
             "Paired tests use the episodes completed in both conditions, matched by episode "
             "index. 'n/a': undefined (fewer than two values, or identical samples).", ""]
            + _table(["comparison", "test", "difference", "n", "mean difference", "t", "p",
                      "paper p"], rows))


def _oracle_section(scenario: str, s: dict[str, Any]) -> list[str]:
    oa = s["oracle_analysis"]
    if not oa["points"]:
        return ["### Oracle analysis", "", "No oracle single-step conditions in this run.", ""]
    rows = [[str(p["num_candidates"]), p["condition"], str(p["n"]),
             f"{_f(p['mean_improvement'])}{_ci(p['ci95'])}", _pct(p["success_rate"])]
            for p in oa["points"]]
    lines = ["### Oracle analysis", ""] + _table(
        ["candidates", "condition", "n", "mean improvement [95% CI]", "success"], rows)
    constant = {True: "constant", False: "not constant", None: "n/a"}[oa["success_constant"]]
    text = (f"Mean improvement changes by {_pct(oa['change_200_to_2000'], sign=True)} from "
            f"{DEFAULT_CANDIDATES} to {max(BUDGETS)} candidates; the success rate is {constant} "
            f"across the budgets present.")
    if scenario == PAPER["scenario"]:
        po = PAPER["oracle_analysis"]
        text += (f" Paper: {_pct(po['change_200_to_2000'], sign=True)}, success constant at "
                 f"{_pct(po['success_rate'])}, independent t-test p = "
                 f"{po['ttest_ind_pvalue_200_vs_2000']}.")
    return lines + [text, ""]


def _distribution_section(scenario: str, s: dict[str, Any]) -> list[str]:
    d = s["distribution"]
    lines = ["### Episode distribution", ""]
    if d is None:
        return lines + ["No completed episodes.", ""]
    paper = scenario == PAPER["scenario"]
    pd = PAPER["distribution"]
    rows = [
        ["episodes (completed)", str(d["n"]), str(PAPER["episodes"])],
        ["fully exposed at start (= 1.0)",
         f"{d['fully_exposed']} ({_pct(d['fully_exposed_share'])})",
         f"~{_pct(pd['fully_exposed_share'], 0)}"],
        [f"nearly fully exposed (>= {NEAR_FULLY_EXPOSED})", _pct(d["near_fully_exposed_share"]),
         ""],
        [f"in [{IMPROVABLE_BELOW}, 1.0): neither full nor improvable",
         str(d["between_improvable_and_full"]), ""],
        [f"improvable (< {IMPROVABLE_BELOW})", f"{d['improvable']} ({_pct(d['improvable_share'])})",
         f"{pd['improvable_episodes']} ({_pct(pd['improvable_episodes'] / PAPER['episodes'])})"],
        [f"{d['source_method']} success on improvable",
         f"{d['successes_on_improvable']}/{d['improvable']} ({_pct(d['success_on_improvable'])})",
         f"{pd['oracle_successes_on_improvable']}/{pd['improvable_episodes']}"],
    ]
    header = ["figure", f"ours (from `{d['source']}`)"] + (["paper"] if paper else [])
    return lines + _table(header, [r if paper else r[:2] for r in rows])


def _accuracy_section(s: dict[str, Any]) -> list[str]:
    rows = []
    for method in ESTIMATOR_ORDER:
        row = [method]
        for steps in STEP_COUNTS:
            c = s["conditions"].get(f"{method}_{steps}step")
            bag = (c or {}).get("bag") or {}
            missed = (f"{bag['missed_grasps']}/{bag['pulls']}" if "pulls" in bag else "n/a")
            row += [_f(c["rmse"]) if c else "n/a",
                    _f(c["mean_improvement"]) if c else "n/a", missed]
        rows.append(row)
    header = ["estimator"] + [f"{h} ({k} step)" for k in STEP_COUNTS
                              for h in ("RMSE", "mean improvement", "missed grasps")]
    return (["### Estimation accuracy and planning outcome", "",
             "RMSE per observation = sqrt of the mean over the 900 vertices of the squared "
             "Euclidean error, averaged over every estimate in the bag paired with the true mesh "
             "of the same stamp. Missed grasps: applied pulls whose grasp point (planned on the "
             "estimate) lies farther than the grasp tolerance from every true vertex, so the "
             "sheet did not move.", ""] + _table(header, rows))


def _consistency_section(s: dict[str, Any]) -> list[str]:
    """One row per kind of check; the per-condition results are in summary.json."""
    mark = {True: "pass", False: "**FAIL**", None: "n/a"}
    groups: dict[str, list[dict[str, Any]]] = {}
    for c in s["consistency"]:
        groups.setdefault(c["kind"], []).append(c)
    rows = []
    for kind, group in groups.items():
        failed = [c for c in group if c["passed"] is False]
        passed = False if failed else (True if all(c["passed"] for c in group) else None)
        if group[0]["condition"] is None:
            detail = group[0]["detail"]
            kind_text = kind
        else:
            kind_text = f"{kind} (every condition)"
            detail = ("; ".join(f"{c['condition']}: {c['detail']}" for c in failed) if failed
                      else f"all {len(group)} conditions")
        rows.append([kind_text, mark[passed], detail])
    lines = ["### Consistency checks on our data", ""]
    if not rows:
        return lines + ["Nothing to check.", ""]
    lines += _table(["check", "result", "numbers"], rows)
    bound = [c for c in s["consistency"] if c["kind"] == SUCCESS_BOUND]
    if bound:
        per = s["conditions"]
        lines += ["Success rate <= improvable share, per condition: " + "; ".join(
            f"{c['condition']} {_pct(per[c['condition']]['success_rate'])} <= "
            f"{_pct(per[c['condition']]['initial']['improvable_share'])}" for c in bound) + ".", ""]
    return lines


def _ordered(s: dict[str, Any], steps: int, key: str, reverse: bool) -> list[tuple[str, float]]:
    pairs = [(m, s["conditions"][f"{m}_{steps}step"][key]) for m in ESTIMATOR_ORDER
             if f"{m}_{steps}step" in s["conditions"]
             and s["conditions"][f"{m}_{steps}step"][key] is not None]
    return sorted(pairs, key=lambda p: p[1], reverse=reverse)


def _find_test(s: dict[str, Any], a: str, b: str, kind: str = "paired") -> dict[str, Any] | None:
    return next((t for t in s["tests"] if t["a"] == a and t["b"] == b and t["kind"] == kind), None)


def _significance(t: dict[str, Any] | None) -> str:
    if t is None or t["pvalue"] is None:
        return "no test possible"
    verdict = "significant" if t["pvalue"] < SIGNIFICANCE else "not significant"
    return (f"difference {t['mean_difference']:+.4f}, paired p = {_p(t['pvalue'])}, "
            f"n = {t['n']}: {verdict} at {SIGNIFICANCE:.0%}")


def _observations(s: dict[str, Any], conds: dict[str, dict]) -> list[str]:
    """What the data show, in sentences generated from the numbers."""
    out = []
    for steps in STEP_COUNTS:
        ranking = _ordered(s, steps, "mean_improvement", reverse=True)
        if ranking:
            out.append(f"{steps} step: mean improvement " + " > ".join(
                f"{m} {v:.4f}" for m, v in ranking) + ".")
        for other in ("oracle", "pca_map", "naive"):
            t = _find_test(s, f"learned_{steps}step", f"{other}_{steps}step")
            if t:
                out.append(f"learned vs {other}, {steps} step: {_significance(t)}.")
        rmse = _ordered(s, steps, "rmse", reverse=False)
        if len(rmse) > 1 and len(ranking) > 1:
            by_rmse = [m for m, _ in rmse]
            by_gain = [m for m, _ in ranking if m in by_rmse]
            same = by_rmse == by_gain
            out.append(f"{steps} step: estimators by RMSE (best first) {', '.join(by_rmse)}; by "
                       f"improvement {', '.join(by_gain)}: "
                       + ("the same order." if same else "a different order, so estimation "
                          "error alone does not decide the outcome."))
    for method in ESTIMATOR_ORDER:
        one, two = conds.get(f"{method}_1step"), conds.get(f"{method}_2step")
        if one and two:
            t = _find_test(s, f"{method}_2step", f"{method}_1step")
            change = _change(two["mean_improvement"], one["mean_improvement"])
            out.append(f"{method}: mean improvement {_f(one['mean_improvement'])} with one step, "
                       f"{_f(two['mean_improvement'])} with two ({_pct(change, sign=True)}); on "
                       f"the episodes completed in both: {_significance(t)}.")
    for name, c in conds.items():
        bag = c.get("bag") or {}
        if bag.get("missed_grasps"):
            text = (f"`{name}`: {bag['missed_grasps']} of {bag['pulls']} pulls "
                    f"({_pct(bag['missed_grasps'] / bag['pulls'])}) were missed grasps, in "
                    f"{len(bag['missed_grasp_episodes'])} episode(s)")
            own = bag.get("missed_episodes_mean_improvement")
            ref = bag.get("missed_episodes_oracle_mean_improvement")
            if own is not None:
                text += f"; on those episodes it improved by {own:.4f} on average"
                if ref is not None and not name.startswith("oracle_"):
                    text += f" against the oracle's {ref:.4f}"
            out.append(text + ".")
    noops = [f"{name} {c['bag']['noop_pulls']} of {c['bag']['pulls']}" for name, c in conds.items()
             if (c.get("bag") or {}).get("noop_pulls")]
    if noops:
        out.append("No-op pulls (the planner found nothing better than leaving the sheet): "
                   + ", ".join(noops) + ".")
    return out


def _paper_comparison(s: dict[str, Any]) -> list[str]:
    """Where our paper-scenario figures differ from the paper's, and what the data say why."""
    out = []
    for name, fig in PAPER["conditions"].items():
        c = s["conditions"].get(name)
        if c is None or c["mean_improvement"] is None:
            continue
        ci = c["ci95"]
        where = ("inside" if ci and ci[0] <= fig["mean_improvement"] <= ci[1] else "outside")
        out.append(f"`{name}`: ours {c['mean_improvement']:.4f}{_ci(ci)} vs the paper's "
                   f"{fig['mean_improvement']:.4f} ({where} our 95% CI, "
                   f"{_pct(_change(c['mean_improvement'], fig['mean_improvement']), sign=True)}); "
                   f"success {_pct(c['success_rate'])} vs {_pct(fig['success_rate'])}.")
    paper_rank = sorted((n.split("_")[0] for n in PAPER["conditions"] if n.endswith("_1step")),
                        key=lambda m: -PAPER["conditions"][f"{m}_1step"]["mean_improvement"])
    ours = [m for m, _ in _ordered(s, 1, "mean_improvement", reverse=True) if m in paper_rank]
    if len(ours) == len(paper_rank):
        out.append(f"1-step order: the paper has {' > '.join(paper_rank)}; ours {' > '.join(ours)}"
                   + (" (the same)." if ours == paper_rank else " (different)."))
    d = s["distribution"]
    pd = PAPER["distribution"]
    if d is not None:
        out.append(f"Distribution: {_pct(d['fully_exposed_share'])} of our episodes start fully "
                   f"exposed (paper ~{_pct(pd['fully_exposed_share'], 0)}), {d['improvable']} of "
                   f"{d['n']} are improvable (paper {pd['improvable_episodes']} of "
                   f"{PAPER['episodes']}); {d['source_method']} succeeds on "
                   f"{d['successes_on_improvable']}/{d['improvable']} of them (paper "
                   f"{pd['oracle_successes_on_improvable']}/{pd['improvable_episodes']}).")
    oa = s["oracle_analysis"]
    ind = next((t for t in s["tests"] if t["kind"] == "independent"), None)
    if oa["change_200_to_2000"] is not None:
        out.append(f"Oracle budget: {_pct(oa['change_200_to_2000'], sign=True)} from "
                   f"{DEFAULT_CANDIDATES} to {max(BUDGETS)} candidates (paper "
                   f"{_pct(PAPER['oracle_analysis']['change_200_to_2000'], sign=True)})"
                   + (f", independent t-test p = {_p(ind['pvalue'])} (paper "
                      f"{PAPER['oracle_analysis']['ttest_ind_pvalue_200_vs_2000']})."
                      if ind else "."))
    why = ["Why the levels can differ: the paper does not specify its simulator, so our scenario "
           "is a calibration of our own (target placement, initial pulls, pull patch and maximum "
           "displacement set the share of improvable episodes and the size of improvements); "
           "nothing here was tuned to match the paper's results."]
    missed = {n: c["bag"]["missed_grasps"] for n, c in s["conditions"].items()
              if c.get("bag") and c["bag"].get("pulls")}
    if missed:
        total = sum(missed.values())
        why.append("Our simulator executes pulls in the world frame: it grasps the TRUE vertex "
                   "nearest the grasp point the planner computed on its ESTIMATED mesh, and a "
                   "grasp point off the true sheet is a missed grasp that spends the step. "
                   + (f"Missed grasps in this scenario: "
                      + ", ".join(f"{n} {k} of {s['conditions'][n]['bag']['pulls']} pulls"
                                  for n, k in missed.items() if k) + "."
                      if total else "No pull of this scenario missed, so that is not a cause "
                                    "here."))
    return out + [" ".join(why)]


def paper_inconsistencies() -> list[str]:
    """The paper's internal contradictions, computed from its own printed figures."""
    pc, pd = PAPER["conditions"], PAPER["distribution"]
    n = PAPER["episodes"]
    improvable_share = pd["improvable_episodes"] / n
    above = [f"{name.replace('_', ' ')} {_pct(fig['success_rate'])}" for name, fig in pc.items()
             if fig["success_rate"] > improvable_share]
    fully = round(pd["fully_exposed_share"] * n)
    out = [
        f"Its success rates ({', '.join(above)}) exceed its share of improvable episodes "
        f"({pd['improvable_episodes']} of {n} = {_pct(improvable_share)}). Success needs an "
        f"improvement above {SUCCESS_THRESHOLD}, impossible from an initial exposure of "
        f"{IMPROVABLE_BELOW} or more, so no success rate can exceed that share. Its oracle "
        f"analysis also reports {_pct(PAPER['oracle_analysis']['success_rate'])} for the "
        f"{DEFAULT_CANDIDATES}-candidate single-step oracle, where its results table has "
        f"{_pct(pc['oracle_1step']['success_rate'])} for what reads as the same setting.",
        f"~{_pct(pd['fully_exposed_share'], 0)} fully exposed episodes ({fully} of {n}) plus "
        f"{pd['improvable_episodes']} improvable ones make {fully + pd['improvable_episodes']}, "
        f"more than its {n} episodes.",
        f"Its oracle two-step mean ({pc['oracle_2step']['mean_improvement']}) is below its "
        f"one-step mean ({pc['oracle_1step']['mean_improvement']}). With a no-op among the "
        f"choices, the oracle planner's predicted exposure never decreases: the second step, "
        f"planned on the true state, can only add in prediction, so under an exact model two "
        f"steps cannot lose in expectation. A lower two-step mean needs a gap between the "
        f"planning model and the simulated tissue, or chance differences between the runs "
        f"(other candidate samples); the paper discusses neither and calls the result "
        f"'significant gains'.",
    ]
    claims = PAPER["multi_step_gain_claimed"]
    two = {m: pc[f"{m}_2step"]["mean_improvement"] for m in claims}
    one = {m: pc[f"{m}_1step"]["mean_improvement"] for m in claims}
    out.append("Its multi-step 'improvements of " + " and ".join(_pct(claims[m]) for m in claims)
               + "' do not follow from its numbers: " + "; ".join(
                   f"{two[m]} vs {one[m]} is {_pct(_change(two[m], one[m]), sign=True)} for the {m}"
                   for m in claims) + ".")
    recovery = _ratio(pc["learned_2step"]["mean_improvement"],
                      pc["oracle_2step"]["mean_improvement"])
    out.append(f"(Its two-step recovery, {_pct(pc['learned_2step']['recovery'])}, matches its "
               f"means up to rounding: {pc['learned_2step']['mean_improvement']} / "
               f"{pc['oracle_2step']['mean_improvement']} = {_pct(recovery)}.)")
    return out


def _settings_section(summary: dict[str, Any]) -> list[str]:
    st = summary["settings"]
    total = st.get("total_elapsed_s")
    elapsed = f"{total:.0f} s ({total / 3600:.2f} h)" if isinstance(total, (int, float)) else "n/a"
    rows = [["seed", str(st.get("seed") if st.get("seed") is not None else "n/a")],
            ["episodes per condition", str(st.get("episodes") or "n/a")],
            ["scenarios", ", ".join(summary["scenarios"]) or "none"],
            ["started", str(st.get("started") or "n/a")],
            ["total elapsed", elapsed],
            ["conditions run concurrently", str(st.get("jobs") or "n/a")],
            ["machine", str(st.get("machine") or "n/a")]]
    failed = {k: v for k, v in (st.get("exit_codes") or {}).items() if v != 0}
    if failed:
        rows.append(["non-zero exit codes", ", ".join(f"{k}: {v}" for k, v in failed.items())])
    return ["## Run settings", ""] + _table(["setting", "value"], rows)


def _scenario_text(scenario: str, s: dict[str, Any], plots: dict[str, str]) -> list[str]:
    lines = [f"## Scenario `{scenario}`", ""]
    if s["missing_conditions"]:
        lines += [f"Not in this run: {', '.join(s['missing_conditions'])}.", ""]
    if s["unreadable_conditions"]:
        lines += ["Unreadable metrics: " + "; ".join(f"{k} ({v})" for k, v in
                                                     s["unreadable_conditions"].items()) + ".", ""]
    if not s["conditions"]:
        return lines + ["No condition of this scenario has metrics.", ""]
    lines += _results_section(scenario, s) + _tests_section(s) + _oracle_section(scenario, s)
    lines += _distribution_section(scenario, s) + _accuracy_section(s) + _consistency_section(s)
    lines += ["### What the data show", ""]
    lines += [f"- {t}" for t in _observations(s, s["conditions"])] + [""]
    if scenario == PAPER["scenario"]:
        lines += ["### Against the paper", ""] + [f"- {t}" for t in _paper_comparison(s)] + [""]
        lines += ["The paper's own figures are inconsistent:", ""]
        lines += [f"{i}. {t}" for i, t in enumerate(paper_inconsistencies(), 1)] + [""]
    if plots:
        lines += ["### Plots", ""] + [f"![{title}]({path})" + "\n" for title, path in plots.items()]
    return lines


# --------------------------------------------------------------------------------------------
# Plots
# --------------------------------------------------------------------------------------------
def _figure(width: float, height: float) -> Figure:
    """A figure on its own Agg canvas: no pyplot state, no display, nothing left to close."""
    fig = Figure(figsize=(width, height), layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _save(fig: Figure, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=DPI)


def _plot_scatter(scenario: str, conds: dict[str, _Condition], path: Path) -> bool:
    """Per-episode improvement of each estimator against the oracle's, single step."""
    oracle = conds.get("oracle_1step")
    others = [m for m in ESTIMATOR_ORDER[1:] if f"{m}_1step" in conds]
    if oracle is None or not others:
        return False
    fig = _figure(3.8 * len(others), 3.9)
    axes = fig.subplots(1, len(others), squeeze=False)
    for ax, method in zip(axes[0], others):
        y, x = _paired_arrays(conds[f"{method}_1step"], oracle)
        lo = min([0.0, *x, *y]) - 0.02
        hi = max([0.0, *x, *y]) + 0.02
        ax.plot([lo, hi], [lo, hi], color="0.5", lw=0.8, ls="--", label="y = x")
        ax.axhline(SUCCESS_THRESHOLD, color="tab:green", lw=0.6, ls=":")
        ax.axvline(SUCCESS_THRESHOLD, color="tab:green", lw=0.6, ls=":")
        ax.scatter(x, y, s=10, alpha=0.6)
        ax.set(xlim=(lo, hi), ylim=(lo, hi), xlabel="oracle improvement",
               ylabel=f"{method} improvement", title=f"{method} vs oracle (n = {x.size})")
        ax.set_aspect("equal")
    fig.suptitle(f"{scenario}: per-episode improvement, 1 step")
    _save(fig, path)
    return True


def _plot_histogram(scenario: str, dist: dict[str, Any] | None, path: Path) -> bool:
    if dist is None:
        return False
    h = dist["histogram"]
    fig = _figure(5.5, 3.5)
    ax = fig.subplots()
    edges = np.array(h["edges"])
    width = float(np.diff(edges)[0])
    ax.bar(edges[:-1], h["counts"], width=width, align="edge", edgecolor="white", label="< 1.0")
    ax.bar([1.0 + width / 2], [dist["fully_exposed"]], width=width, align="edge",
           color="tab:gray", edgecolor="white", label="= 1.0 (fully exposed)")
    ax.axvline(IMPROVABLE_BELOW, color="tab:red", ls="--", lw=1,
               label=f"improvable below {IMPROVABLE_BELOW}")
    ax.set(xlabel="initial exposure", ylabel="episodes",
           title=f"{scenario}: initial exposure ({dist['source']}, n = {dist['n']})")
    ax.legend(loc="upper left")
    _save(fig, path)
    return True


def _plot_budget(scenario: str, analysis: dict[str, Any], path: Path) -> bool:
    points = [p for p in analysis["points"] if p["mean_improvement"] is not None]
    if len(points) < 2:
        return False
    x = np.array([p["num_candidates"] for p in points], dtype=float)
    y = np.array([p["mean_improvement"] for p in points])
    err = np.array([[m - p["ci95"][0], p["ci95"][1] - m] if p["ci95"] else [0.0, 0.0]
                    for p, m in zip(points, y)]).T
    fig = _figure(5.0, 3.5)
    ax = fig.subplots()
    ax.errorbar(x, y, yerr=err, marker="o", capsize=4)
    ax.set_xscale("log")
    ax.set_xticks(x, [str(int(v)) for v in x])
    ax.minorticks_off()
    ax.set(xlabel="candidate pulls (log scale)", ylabel="mean improvement (95% CI)",
           title=f"{scenario}: oracle, 1 step, by planning budget")
    _save(fig, path)
    return True


def _grid_segments(mesh: np.ndarray) -> list[np.ndarray]:
    return [mesh[i] for i in range(mesh.shape[0])] + [mesh[:, j] for j in range(mesh.shape[1])]


def _draw_sheet(ax: Axes, true: np.ndarray, estimate: np.ndarray | None, target: Target) -> None:
    flat = true.reshape(-1, 2)
    ax.add_collection(PolyCollection(flat[TRIANGLES], facecolor="0.8", edgecolor="none", alpha=0.7))
    ax.add_collection(LineCollection(_grid_segments(true), colors="0.35", linewidths=0.35))
    if estimate is not None:
        ax.add_collection(LineCollection(_grid_segments(estimate), colors="tab:orange",
                                         linewidths=0.35, alpha=0.6))
    c = np.vstack([target.corners(), target.corners()[:1]])
    ax.plot(c[:, 0], c[:, 1], color="tab:green", lw=1.5)


def _pick_episodes(cond: _Condition, content: _BagContent, count: int = 3) -> list[EpisodeRecord]:
    """Best, median and worst improvable episode (by improvement) whose meshes are all in the
    bag; too few improvable ones are topped up with the other episodes, by index."""
    usable = [r for r in cond.completed if all(s in content.true for s in r.stamps)]
    pool = sorted((r for r in usable if r.exposures[0] < IMPROVABLE_BELOW),
                  key=lambda r: (r.improvement, r.index))
    picks = [pool[-1], pool[len(pool) // 2], pool[0]] if pool else []
    chosen: list[EpisodeRecord] = []
    for r in picks + usable:
        if len(chosen) < count and r not in chosen:
            chosen.append(r)
    return chosen


def _plot_episodes(scenario: str, conds: dict[str, _Condition], path: Path) -> str | None:
    """True sheet, estimate, target and pull per step of a few episodes; returns the condition."""
    preferred = ["learned_2step"] + [n for n in _expected_conditions() if n != "learned_2step"]
    order = [n for n in preferred if n in conds] + sorted(set(conds) - set(preferred))
    for name in order:
        if (conds[name].folder / "bag").is_dir() and conds[name].completed:
            break
    else:
        return None
    cond = conds[name]
    try:
        content = _read_bag(cond.folder / "bag")
    except (OSError, AnyReaderError):
        return None
    episodes = _pick_episodes(cond, content)
    if content.target is None or not episodes:
        return None
    tolerance = _grasp_tolerance(cond.folder)
    cols = max(len(r.stamps) for r in episodes)
    fig = _figure(3.2 * cols, 3.4 * len(episodes))
    axes = fig.subplots(len(episodes), cols, squeeze=False)
    for row, r in zip(axes, episodes):
        outcomes = _pull_outcomes(r, content, tolerance)
        for k, ax in enumerate(row):
            if k >= len(r.stamps):
                ax.axis("off")
                continue
            stamp = r.stamps[k]
            _draw_sheet(ax, content.true[stamp], content.estimates.get(stamp), content.target)
            if k < len(r.stamps) - 1 and stamp in content.pulls:
                grasp, release = content.pulls[stamp]
                ax.annotate("", xy=release, xytext=grasp,
                            arrowprops={"arrowstyle": "->", "color": "tab:red", "lw": 1.5})
                marker = "x" if outcomes[k] == "missed" else "o"
                ax.plot(*grasp, marker=marker, color="tab:red", ms=4)
            phase = f"before pull {k + 1}" if k < len(r.stamps) - 1 else f"after pull {k}"
            note = " (missed grasp)" if k < len(outcomes) and outcomes[k] == "missed" else ""
            kind = "improvable" if r.exposures[0] < IMPROVABLE_BELOW else "not improvable"
            ax.set_title(f"episode {r.index} ({kind}), {phase}{note}\n"
                         f"exposure {r.exposures[k]:.3f}", fontsize=8)
            ax.set(xlim=(-0.15, 1.15), ylim=(-0.05, 1.25))
            ax.set_aspect("equal")
            ax.tick_params(labelsize=6)
    handles = [Line2D([], [], color="0.45", lw=1, label="true sheet"),
               Line2D([], [], color="tab:orange", lw=1, label="estimate"),
               Line2D([], [], color="tab:green", lw=1.5, label="target"),
               Line2D([], [], color="tab:red", lw=1.5, label="pull (grasp -> release)")]
    fig.legend(handles=handles, loc="outside lower center", ncol=4, fontsize=8)
    fig.suptitle(f"{scenario}: {name}; improvable episodes with the best, median and worst "
                 f"improvement first")
    _save(fig, path)
    return name


def _plots(run_dir: Path, scenario: str, s: dict[str, Any],
           conds: dict[str, _Condition]) -> dict[str, str]:
    """Draw the scenario's plots; returns title -> path relative to run_dir for the ones drawn."""
    out = {}
    rel = f"plots/{scenario}_"
    if _plot_scatter(scenario, conds, run_dir / f"{rel}scatter_1step.png"):
        out["improvement per episode against the oracle, 1 step"] = f"{rel}scatter_1step.png"
    if _plot_histogram(scenario, s["distribution"], run_dir / f"{rel}initial_exposure.png"):
        out["initial exposure"] = f"{rel}initial_exposure.png"
    if _plot_budget(scenario, s["oracle_analysis"], run_dir / f"{rel}oracle_budget.png"):
        out["oracle planning budget"] = f"{rel}oracle_budget.png"
    drawn = _plot_episodes(scenario, conds, run_dir / f"{rel}episodes.png")
    if drawn:
        out[f"episodes of {drawn}"] = f"{rel}episodes.png"
    return out


# --------------------------------------------------------------------------------------------
# Entry points
# --------------------------------------------------------------------------------------------
def build_report(run_dir: Path) -> dict[str, Any]:
    """Write run_dir/summary.json, run_dir/report.md and run_dir/plots/*.png; return the summary."""
    run_dir = Path(run_dir)
    summary, loaded = _summarise(run_dir)
    summary["paper_inconsistencies"] = paper_inconsistencies()
    lines = [f"# Main experiment: `{summary['run']}`", "",
             f"Success = improvement > {SUCCESS_THRESHOLD}; improvable = initial exposure < "
             f"{IMPROVABLE_BELOW}. Numbers come from the conditions' metrics.json episode records; "
             "RMSE and missed grasps from their bags. All numbers are in summary.json.", ""]
    lines += _settings_section(summary)
    for scenario, s in summary["scenarios"].items():
        s["plots"] = _plots(run_dir, scenario, s, loaded[scenario])
        lines += _scenario_text(scenario, s, s["plots"])
    (run_dir / "report.md").write_text("\n".join(lines))
    (run_dir / "summary.json").write_text(json.dumps(summary, indent=1, allow_nan=False))
    return summary


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run_dir", type=Path,
                        help="run folder holding <scenario>/<condition>/metrics.json")
    args = parser.parse_args(argv)
    if not args.run_dir.is_dir():
        parser.error(f"{args.run_dir} is not a folder")
    summary = build_report(args.run_dir)
    failed = [c["check"] for s in summary["scenarios"].values() for c in s["consistency"]
              if c["passed"] is False]
    print(f"wrote {args.run_dir / 'report.md'}, summary.json and plots/ "
          f"({len(summary['scenarios'])} scenario(s), {len(failed)} failed check(s))")


if __name__ == "__main__":
    main()
