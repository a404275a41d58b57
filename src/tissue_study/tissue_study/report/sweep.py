"""The sensing sweep's report (``tissue-sweep``, ``tissue_study.sweep``): per scenario, sensor
setting and estimator, oracle recovery at one step with a paired bootstrap CI, paired tests
against the setting's best estimator and against 95% and 80% of the oracle, and RMSE; a plot of
recovery and RMSE against density and noise per estimator. No rclpy.

Input: ``RUN/<scenario>/<condition>/{metrics.json, bag/, params.yaml}`` and
``RUN/sweep_settings.json``; output ``RUN/sweep.json`` (every number), ``RUN/report.md`` (the
section) and ``RUN/plots/sweep_<scenario>.png``. Each condition's sensor is read from the
simulator's block of its params.yaml, so the numbers never depend on a folder's name.
"""
from __future__ import annotations

import json
import warnings
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy import stats as scipy_stats

from tissue_record.layout import EXPERIMENT_FILE, METRICS_FILE, REPORT_FILE
from tissue_record.params_file import SIM_NODE, node_value

from ..study import REFERENCE_METHOD, study_order
from ..sweep import BROKEN, CAMERA, NEAR_ORACLE, PAPER_SETTING, UNIFORM, Setting
from . import fmt, stats
from .load import LoadedCondition, load_condition, parallel_mapper
from .plots import new_figure, save_figure

SETTINGS_FILE = "sweep_settings.json"
"""What ``tissue-sweep`` was asked to run (settings, episodes, seed), written before it starts."""
SWEEP_FILE = "sweep.json"
FOCUS = ("residual_mlp", "gaussian", "learned")
"""The estimators the findings name first: the project's two best and the paper's MLP."""


@dataclass(frozen=True)
class CellSummary:
    """One estimator under one sensor setting in one scenario (one step)."""

    method: str
    sensor: str
    observed: int
    noise: float
    n: int
    mean_improvement: float | None
    ci95: list[float] | None
    recovery: float | None
    """Mean improvement / the oracle's on the same episodes."""
    recovery_ci: list[float] | None
    """Paired percentile bootstrap (``stats.ratio_ci``, as the Leaderboard's); None where undefined."""
    rmse: float | None
    """Mean per-vertex RMSE over the episodes' observations (both, before and after the pull)."""
    best: bool
    """The setting's highest recovery among the non-oracle estimators."""
    p_vs_best: float | None
    """Paired t-test of the improvements against the best estimator's (two-sided)."""
    p_within: float | None
    """One-sided paired t-test that improvement - 0.95 x the oracle's is > 0: recovery above 95%."""
    p_below: float | None
    """One-sided paired t-test that improvement - 0.80 x the oracle's is < 0: recovery below 80%."""
    mean_visible: float | None = None
    """Mean points per observation the estimator got (the camera sees fewer than asked)."""
    blind: int = 0
    """Observations with no point at all (blind frames)."""

    @property
    def setting(self) -> Setting:
        return Setting(self.sensor, self.observed, self.noise)


@dataclass(frozen=True)
class Reduced:
    """What the report needs of one condition's folder (small: sent back from a worker)."""

    name: str
    method: str
    setting: Setting
    improvement: dict[int, float]
    rmse: float | None
    points: list[int]
    error: str | None = None


def _reduce(folder: Path) -> Reduced:
    try:
        cond = load_condition(folder)
    except (OSError, ValueError, KeyError, TypeError) as err:
        return Reduced(folder.name, "?", PAPER_SETTING, {}, None, [], f"{type(err).__name__}: {err}")
    return Reduced(cond.name, cond.info.method, sensor_setting(cond), cond.improvement,
                   stats.rmse(cond.log)[0] if cond.log is not None else None,
                   _points(cond), cond.bag_error)


def _points(cond: LoadedCondition) -> list[int]:
    """Points per observation of the completed episodes, from the bag."""
    if cond.log is None:
        return []
    return [int(cond.log.observations[s].indices.size) for r in cond.completed for s in r.stamps
            if s in cond.log.observations]


def sensor_setting(cond: LoadedCondition) -> Setting:
    """The sensor a condition ran with, from its simulator parameters."""
    params = cond.params
    return Setting(CAMERA if node_value(params, SIM_NODE, "camera", False) else UNIFORM,
                   int(node_value(params, SIM_NODE, "num_observed", PAPER_SETTING.observed)),
                   float(node_value(params, SIM_NODE, "noise_std", PAPER_SETTING.noise)))


def _one_sided(diff: np.ndarray, alternative: str) -> float | None:
    if diff.size < 2:
        return None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return stats.finite_or_none(scipy_stats.ttest_1samp(diff, 0.0, alternative=alternative).pvalue)


def summarise_sweep_scenario(reduced: list[Reduced]) -> dict[str, Any]:
    """One scenario's reference, check and cells (study order within each setting)."""
    ok = [r for r in reduced if r.error is None or r.improvement]
    oracles = [r for r in ok if r.method == REFERENCE_METHOD]
    reference = next((r for r in oracles if r.setting == PAPER_SETTING), None)
    out: dict[str, Any] = {"unreadable": {r.name: r.error for r in reduced if r not in ok}}
    if reference is None:
        return {**out, "reference": None, "cells": []}
    ref_mean, ref_ci = stats.mean_ci(np.array(list(reference.improvement.values())))
    checks = []
    for other in oracles:
        if other is reference:
            continue
        x, y = stats.paired_arrays(other.improvement, reference.improvement)
        checks.append({"setting": asdict(other.setting), "episodes": int(x.size),
                       "identical": bool(x.size and np.array_equal(x, y))})
    out["reference"] = {"condition": reference.name, "n": len(reference.improvement),
                        "mean_improvement": ref_mean, "ci95": ref_ci, "checks": checks}
    estimators = [r for r in ok if r.method != REFERENCE_METHOD]
    settings = sorted({r.setting for r in estimators})
    cells = []
    for setting in settings:
        here = {r.method: r for r in estimators if r.setting == setting}
        recovery = {}
        for method, r in here.items():
            recovery[method] = stats.recovery(r.improvement, reference.improvement).value
        ranked = [m for m in here if recovery[m] is not None]
        best = max(ranked, key=lambda m: (recovery[m], m), default=None)
        for method in study_order(list(here)):
            cells.append(_cell(here[method], reference, setting, recovery[method], best,
                               here.get(best) if best else None))
    out["cells"] = [asdict(c) for c in cells]
    return out


def _cell(r: Reduced, reference: Reduced, setting: Setting, recovery: float | None,
          best: str | None, best_run: Reduced | None) -> CellSummary:
    x, y = stats.paired_arrays(r.improvement, reference.improvement)
    mean, ci = stats.mean_ci(np.array(list(r.improvement.values())))
    p_best = None
    if best_run is not None and best_run is not r:
        a, b = stats.paired_arrays(r.improvement, best_run.improvement)
        p_best = stats.t_test(stats.PAIRED, a, b)[1]
    points = np.array(r.points)
    return CellSummary(
        method=r.method, sensor=setting.sensor, observed=setting.observed, noise=setting.noise,
        n=len(r.improvement), mean_improvement=mean, ci95=ci, recovery=recovery,
        recovery_ci=stats.recovery_interval(r.improvement, reference.improvement).interval,
        rmse=r.rmse, best=r.method == best, p_vs_best=p_best,
        p_within=_one_sided(x - NEAR_ORACLE * y, "greater"),
        p_below=_one_sided(x - BROKEN * y, "less"),
        mean_visible=float(points.mean()) if points.size else None,
        blind=int((points == 0).sum()))


def summarise_sweep(run_dir: Path, workers: int | None = None) -> dict[str, Any]:
    """Every number of the sweep's report (deterministic for a run folder)."""
    run_dir = Path(run_dir)
    asked = json.loads((run_dir / SETTINGS_FILE).read_text()) if (
        run_dir / SETTINGS_FILE).exists() else {}
    experiment = json.loads((run_dir / EXPERIMENT_FILE).read_text()) if (
        run_dir / EXPERIMENT_FILE).exists() else {}
    scenarios = [s for s in asked.get("scenarios", []) if (run_dir / s).is_dir()] or sorted(
        p.name for p in run_dir.iterdir() if p.is_dir() and any(p.glob(f"*/{METRICS_FILE}")))
    folders = {s: [p.parent for p in sorted((run_dir / s).glob(f"*/{METRICS_FILE}"))]
               for s in scenarios}
    flat = [f for s in scenarios for f in folders[s]]
    with parallel_mapper(workers) as mapper:
        reduced = list(mapper(_reduce, flat))
    by_folder = dict(zip(flat, reduced))
    return {"episodes": asked.get("episodes"), "seed": asked.get("seed"),
            "grid": asked.get("grid", False),
            "elapsed_s": experiment.get("total_elapsed_s"),
            "machine": experiment.get("machine"), "cpu_probe_ms": experiment.get("cpu_probe_ms"),
            "scenarios": {s: summarise_sweep_scenario([by_folder[f] for f in folders[s]])
                          for s in scenarios}}


# --- text ------------------------------------------------------------------------------------
def short(setting: Setting) -> str:
    """``uniform 10/0.02``: sensor, points, noise."""
    return f"{setting.sensor} {setting.observed}/{setting.noise:g}"


def _cells(summary: dict[str, Any], scenario: str) -> list[CellSummary]:
    return [CellSummary(**c) for c in summary["scenarios"][scenario]["cells"]]


def findings(summary: dict[str, Any]) -> list[str]:
    """Per estimator and scenario: where it stays within 5% of the oracle, where it breaks."""
    lines = []
    for scenario in summary["scenarios"]:
        cells = _cells(summary, scenario)
        methods = study_order(sorted({c.method for c in cells}))
        first = [m for m in FOCUS if m in methods] + [m for m in methods if m not in FOCUS]
        for method in first:
            mine = [c for c in cells if c.method == method]
            near = [short(c.setting) for c in mine if c.recovery is not None
                    and c.recovery >= NEAR_ORACLE]
            sure = [short(c.setting) for c in mine if c.p_within is not None
                    and c.p_within < stats.SIGNIFICANCE]
            broken = [short(c.setting) for c in mine if c.recovery is not None
                      and c.recovery < BROKEN]
            sure_broken = [short(c.setting) for c in mine if c.p_below is not None
                           and c.p_below < stats.SIGNIFICANCE]
            lines.append(f"- `{scenario}`, `{method}`: recovery >= 95% at "
                         f"{_list(near)} (significantly, one-sided paired p < 0.05: "
                         f"{_list(sure)}); below 80% at {_list(broken)} (significantly: "
                         f"{_list(sure_broken)}).")
    return lines


def _list(items: list[str]) -> str:
    return ", ".join(items) if items else "none"


def choice_lines(summary: dict[str, Any]) -> list[str]:
    """Per setting: the best estimator and those the paired test cannot tell from it."""
    rows = []
    for scenario in summary["scenarios"]:
        cells = _cells(summary, scenario)
        for setting in sorted({c.setting for c in cells}):
            here = [c for c in cells if c.setting == setting]
            best = next((c for c in here if c.best), None)
            if best is None:
                continue
            tied = [c.method for c in here if not c.best and c.p_vs_best is not None
                    and c.p_vs_best >= stats.SIGNIFICANCE]
            rows.append([f"`{scenario}`", short(setting), f"`{best.method}` "
                         f"{fmt.pct(best.recovery)}", ", ".join(f"`{m}`" for m in tied) or "none"])
    return fmt.table(["scenario", "sensor (points/sigma)", "best (recovery)",
                      "not distinguishable from it (paired p >= 0.05)"], rows)


def sweep_section(summary: dict[str, Any], plots: dict[str, str] | None = None) -> list[str]:
    """report.md's "Sensing sweep" section."""
    elapsed = summary.get("elapsed_s")
    lines = ["## Sensing sweep", "",
             "The paper's future work: how planning outcome degrades with sparser, noisier and "
             "camera-limited sensing. Every estimator at one step, 200 candidates x 16 samples "
             f"(the paper's search), {summary.get('episodes')} episodes per condition (seed "
             f"{summary.get('seed')}); sensors: `uniform` draws the points from all 900 vertices "
             "(the paper's), `camera` only from those a camera above sees (field of view, not "
             "under the instrument, not under a fold; docs/sheet-world.md). Recovery = mean "
             "improvement / the oracle's on the same episodes, with a paired bootstrap 95% CI; "
             "p(best): paired t-test against the setting's best estimator (bold); p(>95%) and "
             "p(<80%): one-sided paired t-tests of improvement - 0.95 (0.80) x the oracle's. "
             "RMSE: per vertex, mean over the episodes' observations. Points: mean points per "
             "observation received (the camera sees fewer than asked where few are visible)."
             + (f" The sweep took {elapsed:.0f} s." if elapsed else ""), ""]
    for scenario, block in summary["scenarios"].items():
        ref = block["reference"]
        lines += [f"### `{scenario}`", ""]
        if ref is None:
            lines += ["No oracle run in the paper's setting: no recovery.", ""]
            continue
        checks = "; ".join(f"{short(Setting(**c['setting']))}: "
                           f"{'identical' if c['identical'] else '**differs**'} on "
                           f"{c['episodes']} episodes" for c in ref["checks"]) or "none run"
        lines += [f"Oracle (`{ref['condition']}`, n = {ref['n']}): mean improvement "
                  f"{fmt.f(ref['mean_improvement'])}{fmt.ci(ref['ci95'])}. The oracle run again "
                  f"under another sensor (it plans on the true mesh): {checks}.", ""]
        if plots and scenario in plots:
            lines += [f"![sensing sweep, {scenario}]({plots[scenario]})", ""]
        rows = []
        for c in _cells(summary, scenario):
            name = f"**`{c.method}`**" if c.best else f"`{c.method}`"
            rec = fmt.pct(c.recovery) + (f" [{fmt.pct(c.recovery_ci[0])}, "
                                         f"{fmt.pct(c.recovery_ci[1])}]" if c.recovery_ci else "")
            rows.append([short(c.setting), name, str(c.n), rec, fmt.p(c.p_vs_best),
                         fmt.p(c.p_within), fmt.p(c.p_below), fmt.f(c.rmse),
                         fmt.f(c.mean_visible, 1) + (f" ({c.blind} blind)" if c.blind else "")])
        lines += fmt.table(["sensor (points/sigma)", "estimator", "n", "recovery [95% CI]",
                            "p(best)", "p(>95%)", "p(<80%)", "RMSE", "points"], rows)
    lines += ["### Findings", "", *findings(summary), "",
              "### Which estimator for which sensor", "", *choice_lines(summary)]
    return lines


# --- plot ------------------------------------------------------------------------------------
def draw_sweep(run_dir: Path, summary: dict[str, Any], scenario: str) -> str | None:
    """plots/sweep_<scenario>.png: recovery (with CIs) and RMSE against density (at the paper's
    noise) and against noise (at the paper's density), per estimator; solid uniform, dashed
    camera. Its path relative to run_dir, None without cells."""

    cells = _cells(summary, scenario)
    if not cells:
        return None
    fig = new_figure(12, 7.5)
    axes = fig.subplots(2, 2)
    methods = study_order(sorted({c.method for c in cells}))
    colours = {m: f"C{i % 10}" for i, m in enumerate(methods)}
    axis_of: list[tuple[str, Callable[[CellSummary], bool], Callable[[CellSummary], float]]] = [
        ("points per observation (sigma 0.02)", lambda c: c.noise == PAPER_SETTING.noise,
         lambda c: c.observed),
        ("noise sigma (40 points)", lambda c: c.observed == PAPER_SETTING.observed,
         lambda c: c.noise)]
    for col, (label, on_axis, value) in enumerate(axis_of):
        for method in methods:
            for sensor, style in ((UNIFORM, "-"), (CAMERA, "--")):
                mine = sorted((c for c in cells if c.method == method and c.sensor == sensor
                               and on_axis(c)), key=value)
                if not mine:
                    continue
                xs = [value(c) for c in mine]
                rec = [np.nan if c.recovery is None else c.recovery for c in mine]
                low = [r - c.recovery_ci[0] if c.recovery_ci else 0.0 for r, c in zip(rec, mine)]
                high = [c.recovery_ci[1] - r if c.recovery_ci else 0.0 for r, c in zip(rec, mine)]
                label_of = f"{method} ({sensor})"
                axes[0, col].errorbar(xs, rec, yerr=[low, high], color=colours[method],
                                      linestyle=style, marker="o", markersize=3, capsize=2,
                                      label=label_of)
                axes[1, col].plot(xs, [np.nan if c.rmse is None else c.rmse for c in mine],
                                  color=colours[method], linestyle=style, marker="o",
                                  markersize=3)
        ticks = sorted({value(c) for c in cells if on_axis(c)})
        for row, ylabel in ((0, "oracle recovery (1 step)"), (1, "RMSE per vertex")):
            ax = axes[row, col]
            ax.set_xscale("log")
            ax.set_xticks(ticks, [f"{t:g}" for t in ticks])
            ax.minorticks_off()
            ax.set_xlabel(label)
            ax.set_ylabel(ylabel)
            ax.grid(alpha=0.3)
        axes[0, col].axhline(NEAR_ORACLE, color="grey", linewidth=0.8, linestyle=":")
        axes[0, col].axhline(BROKEN, color="grey", linewidth=0.8, linestyle=":")
        axes[1, col].set_yscale("log")
    axes[0, 1].legend(fontsize=6, ncol=2, loc="lower left")
    fig.suptitle(f"Sensing sweep, {scenario}: solid uniform sensor, dashed camera; dotted 95% "
                 "and 80% of the oracle")
    relative = f"plots/sweep_{scenario}.png"
    save_figure(fig, run_dir / relative)
    return relative


def build_sweep_report(run_dir: Path, workers: int | None = None) -> dict[str, Any]:
    """Write run_dir/sweep.json, report.md and plots/sweep_*.png; return the summary."""
    run_dir = Path(run_dir)
    summary = summarise_sweep(run_dir, workers)
    plots = {s: p for s in summary["scenarios"] if (p := draw_sweep(run_dir, summary, s))}
    (run_dir / SWEEP_FILE).write_text(json.dumps(summary, indent=1, allow_nan=False))
    (run_dir / REPORT_FILE).write_text("\n".join(["# Sensing sweep", "",
                                                  *sweep_section(summary, plots)[2:]]) + "\n")
    return summary
