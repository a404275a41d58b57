"""The report's plots (matplotlib, Agg, no pyplot state): per-episode improvement against the
oracle, the initial-exposure distribution, the oracle's planning budget, and a few episodes
drawn step by step from a bag."""
from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection, PolyCollection
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from tissue_contract.grid import TRIANGLES
from tissue_contract.target import Target
from tissue_record.bag.steplog import StepLog
from tissue_record.metrics import IMPROVABLE_BELOW, SUCCESS_THRESHOLD, EpisodeRecord

from ..study import (ORACLE_BASELINE, PAPER_METHOD, condition_names, main_condition,
                     reported_methods)
from .load import LoadedCondition
from .schema import Distribution, OracleAnalysis, ScenarioSummary
from .stats import paired_arrays


DPI = 110
EPISODES_OF = main_condition(PAPER_METHOD, 2)
"""The condition whose episodes are drawn, where it has a bag."""


def new_figure(width: float, height: float) -> Figure:
    """A figure on its own Agg canvas: no pyplot state, no display, nothing left to close."""
    fig = Figure(figsize=(width, height), layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def save_figure(fig: Figure, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=DPI)


def _plot_scatter(scenario: str, conds: dict[str, LoadedCondition], path: Path) -> bool:
    """Per-episode improvement of each estimator against the oracle's, single step."""
    oracle = conds.get(ORACLE_BASELINE.name)
    present = {c.condition.method for c in conds.values() if c.condition is not None}
    others = [m for m in reported_methods(present) if m != ORACLE_BASELINE.method
              and main_condition(m, 1).name in conds]
    if oracle is None or not others:
        return False
    fig = new_figure(3.8 * len(others), 3.9)
    axes = fig.subplots(1, len(others), squeeze=False)
    for ax, method in zip(axes[0], others):
        y, x = paired_arrays(conds[main_condition(method, 1).name].improvement, oracle.improvement)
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
    save_figure(fig, path)
    return True


def _plot_histogram(scenario: str, dist: Distribution | None, path: Path) -> bool:
    if dist is None:
        return False
    h = dist.histogram
    fig = new_figure(5.5, 3.5)
    ax = fig.subplots()
    edges = np.array(h.edges)
    width = float(np.diff(edges)[0])
    ax.bar(edges[:-1], h.counts, width=width, align="edge", edgecolor="white", label="< 1.0")
    ax.bar([1.0 + width / 2], [dist.fully_exposed], width=width, align="edge",
           color="tab:gray", edgecolor="white", label="= 1.0 (fully exposed)")
    ax.axvline(IMPROVABLE_BELOW, color="tab:red", ls="--", lw=1,
               label=f"improvable below {IMPROVABLE_BELOW}")
    ax.set(xlabel="initial exposure", ylabel="episodes",
           title=f"{scenario}: initial exposure ({dist.source}, n = {dist.n})")
    ax.legend(loc="upper left")
    save_figure(fig, path)
    return True


def _plot_budget(scenario: str, analysis: OracleAnalysis, path: Path) -> bool:
    points = [p for p in analysis.points if p.mean_improvement is not None]
    if len(points) < 2:
        return False
    x = np.array([p.num_candidates for p in points], dtype=float)
    y = np.array([p.mean_improvement for p in points])
    err = np.array([[m - p.ci95[0], p.ci95[1] - m] if p.ci95 else [0.0, 0.0]
                    for p, m in zip(points, y)]).T
    fig = new_figure(5.0, 3.5)
    ax = fig.subplots()
    ax.errorbar(x, y, yerr=err, marker="o", capsize=4)
    ax.set_xscale("log")
    ax.set_xticks(x, [str(int(v)) for v in x])
    ax.minorticks_off()
    ax.set(xlabel="candidate pulls (log scale)", ylabel="mean improvement (95% CI)",
           title=f"{scenario}: oracle, 1 step, by planning budget")
    save_figure(fig, path)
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


def _pick_episodes(cond: LoadedCondition, log: StepLog, count: int = 3) -> list[EpisodeRecord]:
    """Best, median and worst improvable episode (by improvement) whose meshes are all in the
    bag; too few improvable ones are topped up with the other episodes, by index."""
    usable = [r for r in cond.completed if all(s in log.true for s in r.stamps)]
    pool = sorted((r for r in usable if r.exposures[0] < IMPROVABLE_BELOW),
                  key=lambda r: (r.improvement, r.index))
    picks = [pool[-1], pool[len(pool) // 2], pool[0]] if pool else []
    chosen: list[EpisodeRecord] = []
    for r in picks + usable:
        if len(chosen) < count and r not in chosen:
            chosen.append(r)
    return chosen


def _plot_episodes(scenario: str, conds: dict[str, LoadedCondition], path: Path) -> str | None:
    """True sheet, estimate, target and pull per step of a few episodes; returns the condition."""
    preferred = [EPISODES_OF.name] + [n for n in condition_names() if n != EPISODES_OF.name]
    order = [n for n in preferred if n in conds] + sorted(set(conds) - set(preferred))
    for name in order:
        if conds[name].has_bag and conds[name].completed:
            break
    else:
        return None
    cond = conds[name]
    content = cond.log
    if content is None:
        return None
    episodes = _pick_episodes(cond, content)
    if content.target is None or not episodes:
        return None
    cols = max(len(r.stamps) for r in episodes)
    fig = new_figure(3.2 * cols, 3.4 * len(episodes))
    axes = fig.subplots(len(episodes), cols, squeeze=False)
    for row, r in zip(axes, episodes):
        # The pull answering an episode's last observation is never applied.
        outcomes = [content.pull_outcome(stamp, cond.grasp_tolerance) for stamp in r.stamps[:-1]]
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
    save_figure(fig, path)
    return name


def _plot_frames(scenario: str, s: ScenarioSummary, path: Path) -> bool:
    """Recovery and RMSE against K, one line per step count."""
    if len({r.frames for r in s.frames}) < 2:
        return False
    fig = new_figure(8.0, 3.4)
    recovery_ax, rmse_ax = fig.subplots(1, 2)
    for steps in sorted({r.steps for r in s.frames}):
        rows = sorted((r for r in s.frames if r.steps == steps), key=lambda r: r.frames)
        ks = [r.frames for r in rows]
        # One frame on the episodes the K conditions ran (the study's first), where known.
        same = next((r.one_frame_recovery for r in rows if r.one_frame_recovery is not None),
                    None)
        recovery = [same if r.frames == 1 and same is not None else r.recovery for r in rows]
        recovery_ax.plot(ks, [100 * (v if v is not None else np.nan) for v in recovery], "o-",
                         label=f"{steps} step")
        rmse_ax.plot(ks, [r.rmse or np.nan for r in rows], "o-", label=f"{steps} step")
    for ax, label in ((recovery_ax, "oracle recovery (%)"), (rmse_ax, "RMSE (planned on)")):
        ax.set_xscale("log", base=2)
        ax.set(xlabel="frames per observation K", ylabel=label)
        ax.legend(fontsize=8)
    method = s.frames[0].condition.rsplit("_", 1)[0]
    fig.suptitle(f"{scenario}: {method} with K frames per observation (recovery on the same "
                 "episodes)", fontsize=10)
    save_figure(fig, path)
    return True


def draw_plots(run_dir: Path, scenario: str, s: ScenarioSummary,
               conds: dict[str, LoadedCondition]) -> dict[str, str]:
    """Draw the scenario's plots; returns title -> path relative to run_dir for the ones drawn."""
    out = {}
    rel = f"plots/{scenario}_"
    if _plot_scatter(scenario, conds, run_dir / f"{rel}scatter_1step.png"):
        out["improvement per episode against the oracle, 1 step"] = f"{rel}scatter_1step.png"
    if _plot_histogram(scenario, s.distribution, run_dir / f"{rel}initial_exposure.png"):
        out["initial exposure"] = f"{rel}initial_exposure.png"
    if _plot_budget(scenario, s.oracle_analysis, run_dir / f"{rel}oracle_budget.png"):
        out["oracle planning budget"] = f"{rel}oracle_budget.png"
    if _plot_frames(scenario, s, run_dir / f"{rel}frames.png"):
        out["recovery and RMSE against frames per observation"] = f"{rel}frames.png"
    drawn = _plot_episodes(scenario, conds, run_dir / f"{rel}episodes.png")
    if drawn:
        out[f"episodes of {drawn}"] = f"{rel}episodes.png"
    return out
