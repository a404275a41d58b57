"""Recovery against plan time over planning budgets (candidates x samples x top_k), in process.

    .venv/bin/python bench/bench_plan_budgets.py                 # -> bench/results/plan_budgets.json, .png
    .venv/bin/python bench/bench_plan_budgets.py --timing-only   # only the timing pass
    .venv/bin/python bench/bench_plan_budgets.py --episodes 50 --budget 1000x64x64 --out b.json

Two passes, BLAS limited to one thread as the nodes do:

- **timing**: ``Planner.plan`` with the reference scoring and with ``fast_scoring``
  (``tissue_planner.fast``), round robin on the same estimates (the first- and second-step
  ``gaussian`` estimates, 8 posterior modes, of episodes 0..N-1 of each scenario, as
  bench/bench_plan_speed.py), so the other jobs' load falls on both alike: wall clock
  (``perf_counter``) and this thread's CPU time (``thread_time``) p50 / p90 / p99 per budget,
  after one warm-up call each (the first fast call compiles or loads the kernels); every pair
  of plans is compared field by field (``identical``: the fast path must choose the same pull,
  bit for bit).
- **recovery**: the in-process closed loop (``tissue_study.graphs.inprocess.run_inprocess``, seed 0,
  the same episodes for every budget, fusion on, ``gaussian`` with its covariance and 8 modes)
  at 1 and 2 steps, planned with ``fast_scoring`` (the same plans as the reference, checked in
  the timing pass and by tests/planner/test_planner_fast.py), against the oracle (default planner on
  the true mesh): oracle recovery = mean improvement / the oracle's, missed grasps, no-ops, and
  the in-loop plan time; and against the oracle at the budget's own candidate count
  (``same_candidates_oracle_recovery``: the oracle also gains from more candidates).

The plot (``plan_budgets.png`` beside the JSON): each scenario's and step count's oracle recovery
against the in-loop plan CPU time p50, one point per budget.

Every budget is ``objective = expected`` with ``refine`` and ``grasp_nearest`` (the defaults);
only the three numbers change. The JSON records the machine, its load average and the kernels.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

from bench_plan_speed import _choice as choice
from bench_plan_speed import _inputs as plan_speed_states
from bench_plan_speed import _percentiles as percentiles
from bench_uncertainty import TimedPlanner

import tissue_contract  # noqa: F401  (pins the kernels before numpy loads)
from tissue_contract.runtime import blas
from tissue_estimator.registry import make_estimator
from tissue_model.scenarios import get_scenario
from tissue_planner.planner import Planner, PlannerConfig, paper_budget
from tissue_study.experiment.host import machine
from tissue_study.graphs.inprocess import run_inprocess


RESULTS = Path(__file__).resolve().parent / "results"
BUDGETS = ["200x16x16", "200x32x32", "500x16x16", "500x32x32", "1000x16x16", "1000x32x32",
           "1000x64x64", "2000x64x64"]
"""candidates x samples x top_k; 200x16x16 is the paper's, 1000x32x32 the planner's default
(chosen from this bench's curve)."""
TIMED = ["200x16x16", "500x32x32", "1000x32x32", "1000x64x64", "2000x64x64"]


def config_of(budget: str, fast: bool) -> PlannerConfig:
    candidates, samples, top = (int(v) for v in budget.split("x"))
    return PlannerConfig(num_candidates=candidates, num_samples=samples, top_k=top,
                         fast_scoring=fast)


def timing(scenario: str, episodes: int, budgets: list[str]) -> dict:
    sc = get_scenario(scenario)
    # bench_plan_speed's states: the first- and second-step gaussian estimates
    inputs = plan_speed_states(scenario, episodes,
                               Planner(sc.target, paper_budget(PlannerConfig(fast_scoring=True))))
    out = {}
    for budget in budgets:
        planners = {"reference": Planner(sc.target, config_of(budget, False)),
                    "fast": Planner(sc.target, config_of(budget, True))}
        wall: dict[str, list[float]] = {name: [] for name in planners}
        cpu: dict[str, list[float]] = {name: [] for name in planners}
        for planner in planners.values():
            planner.plan(*inputs[0])
        identical = 0
        for x in inputs:
            chosen = []
            for name, planner in planners.items():
                w, c = time.perf_counter(), time.thread_time()
                chosen.append(choice(planner.plan(*x)))
                cpu[name].append(time.thread_time() - c)
                wall[name].append(time.perf_counter() - w)
            identical += chosen[0] == chosen[1]
        row = {name: {"wall": percentiles(wall[name]), "cpu": percentiles(cpu[name])}
               for name in planners}
        row["identical_plans"] = identical
        row["states"] = len(inputs)
        row["cpu_ratio_p50"] = round(float(np.median(np.asarray(cpu["reference"])
                                                     / np.asarray(cpu["fast"]))), 2)
        out[budget] = row
        r, f = row["reference"], row["fast"]
        print(f"{scenario:12s} {budget:11s} reference wall p50 {r['wall']['p50_ms']:7.2f} p90 "
              f"{r['wall']['p90_ms']:7.2f} cpu p50 {r['cpu']['p50_ms']:7.2f} | fast wall p50 "
              f"{f['wall']['p50_ms']:6.2f} p90 {f['wall']['p90_ms']:6.2f} cpu p50 "
              f"{f['cpu']['p50_ms']:6.2f} | identical {identical}/{len(inputs)}", flush=True)
    return out


def loop(scenario: str, steps: int, episodes: int, method: str, config: PlannerConfig) -> dict:
    estimator = make_estimator(method, scenario, posterior_modes=8)
    planner = TimedPlanner(Planner(get_scenario(scenario).target, config))
    log: list = []
    records = run_inprocess(scenario, seed=0, episodes=episodes, steps=steps, estimator=estimator,
                            planner=planner, pull_log=log)  # type: ignore[arg-type]
    improvement = np.array([r.improvement for r in records])
    return {"improvement": improvement.tolist(), "mean_improvement": float(improvement.mean()),
            "missed_grasps": sum(missed is not None for _, missed in log),
            "noop_pulls": sum(plan.is_noop for plan, _ in log), "pulls": len(log),
            "plan_wall": percentiles(planner.wall), "plan_cpu": percentiles(planner.cpu)}


def recovery(scenario: str, episodes: int, budgets: list[str], steps_list: list[int],
             method: str = "gaussian") -> dict:
    out: dict = {}
    for steps in steps_list:
        # the oracle as bench_uncertainty.py has it: the mean's objective on the true mesh, at
        # the paper's 200 candidates and at each budget's own candidate count (fair recovery)
        oracles = {n: loop(scenario, steps, episodes, "oracle",
                           PlannerConfig(objective="mean", num_candidates=n, fast_scoring=True))
                   for n in sorted({200, *(int(b.split("x")[0]) for b in budgets)})}
        oracle = oracles[200]
        rows: dict = {"oracle": oracle, "oracle_by_candidates": {
            str(n): {"mean_improvement": o["mean_improvement"]} for n, o in oracles.items()}}
        base = None
        for budget in budgets:
            row = loop(scenario, steps, episodes, method, config_of(budget, True))
            row["oracle_recovery"] = row["mean_improvement"] / oracle["mean_improvement"]
            same = oracles[int(budget.split("x")[0])]["mean_improvement"]
            row["same_candidates_oracle_recovery"] = row["mean_improvement"] / same
            gain = np.asarray(row["improvement"])
            if base is None:
                base = gain
            # paired with the first budget (the paper's 200x16x16, the default until issue 24),
            # in points of the oracle's improvement
            diff = (gain - base) / oracle["mean_improvement"] * 100.0
            row["vs_default_points"] = [float(diff.mean()),
                                        float(diff.std(ddof=1) / np.sqrt(diff.size))]
            rows[budget] = row
            print(f"{scenario:12s} {steps} step(s) {budget:11s} recovery "
                  f"{100 * row['oracle_recovery']:5.1f}% (same-budget oracle "
                  f"{100 * row['same_candidates_oracle_recovery']:5.1f}%; "
                  f"{row['vs_default_points'][0]:+.1f} ± "
                  f"{row['vs_default_points'][1]:.1f}; missed {row['missed_grasps']}, no-ops "
                  f"{row['noop_pulls']}) plan cpu p50 {row['plan_cpu']['p50_ms']:.1f} ms",
                  flush=True)
        out[f"{steps}_steps"] = rows
    return out


def plot(result: dict, path: Path) -> None:
    """Oracle recovery against in-loop plan CPU p50, a line per scenario and step count."""
    import matplotlib
    import matplotlib.ticker
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.5, 4.5))
    for scenario, per_steps in result["recovery"].items():
        for steps, rows in per_steps.items():
            budgets = sorted((b for b in rows if not b.startswith("oracle")),
                             key=lambda b: rows[b]["plan_cpu"]["p50_ms"])
            x = [rows[b]["plan_cpu"]["p50_ms"] for b in budgets]
            y = [100 * rows[b]["oracle_recovery"] for b in budgets]
            ax.plot(x, y, "o-", label=f"{scenario}, {steps.split('_')[0]} step(s)")
            for b, xi, yi in zip(budgets, x, y):
                ax.annotate(b, (xi, yi), fontsize=6, xytext=(3, 2), textcoords="offset points")
    ax.set_xscale("log")
    ax.xaxis.set_major_formatter(matplotlib.ticker.ScalarFormatter())
    ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
    ax.set_xticks([3, 4, 6, 8, 10, 15, 20])
    ax.set_xlabel("plan CPU time p50 in the loop, ms (fast scoring, 1 BLAS thread)")
    ax.set_ylabel("% of the oracle's mean improvement")
    ax.set_title("Planning budget (candidates x samples x top_k): recovery against time")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--scenario", action="append", choices=("paper", "beyond_edge"))
    ap.add_argument("--episodes", type=int, default=200, help="recovery: episodes per scenario")
    ap.add_argument("--timing-episodes", type=int, default=50,
                    help="timing: episodes per scenario (2 states each)")
    ap.add_argument("--budget", action="append", help=f"candidates x samples x top_k ({BUDGETS})")
    ap.add_argument("--steps", type=int, action="append", choices=(1, 2))
    ap.add_argument("--method", default="gaussian",
                    help="recovery: the estimator (with its covariance and 8 modes where it has them)")
    ap.add_argument("--timing-only", action="store_true")
    ap.add_argument("--plot-only", action="store_true", help="redraw the plot from --out's JSON")
    ap.add_argument("--out", type=Path, default=RESULTS / "plan_budgets.json")
    args = ap.parse_args(argv)
    if args.plot_only:
        plot(json.loads(args.out.read_text()), args.out.with_suffix(".png"))
        return 0
    scenarios = args.scenario or ["paper", "beyond_edge"]
    budgets = args.budget or BUDGETS
    result: dict = {"method": args.method,
                    "machine": {"description": machine(), "python": sys.version.split()[0],
                                "numpy": np.__version__, "kernels": blas.state().summary(),
                                "load_average_start": list(os.getloadavg())},
                    "budgets": budgets, "timing": {}, "recovery": {}}
    started = time.perf_counter()
    with threadpool_limits(1):
        for scenario in scenarios:
            result["timing"][scenario] = timing(scenario, args.timing_episodes,
                                                [b for b in budgets if b in TIMED] or budgets)
        if not args.timing_only:
            for scenario in scenarios:
                result["recovery"][scenario] = recovery(scenario, args.episodes, budgets,
                                                        args.steps or [1, 2], args.method)
    result["machine"]["load_average_end"] = list(os.getloadavg())
    result["seconds"] = round(time.perf_counter() - started, 1)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1))
    print(f"wrote {args.out} ({result['seconds']} s)")
    if result["recovery"]:
        plot(result, args.out.with_suffix(".png"))
    same = all(row["identical_plans"] == row["states"] for rows in result["timing"].values()
               for row in rows.values())
    return 0 if same else 1


if __name__ == "__main__":
    raise SystemExit(main())
