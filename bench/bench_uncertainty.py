"""Planning under uncertainty: what the planner's objective and miss-risk limit do, in process.

    .venv/bin/python bench/bench_uncertainty.py             # -> bench/results/uncertainty.json
    .venv/bin/python bench/bench_uncertainty.py --scenario beyond_edge --episodes 50 --out u.json
    .venv/bin/python bench/bench_uncertainty.py --method learned --condition mean ...
    .venv/bin/python bench/bench_uncertainty.py --timing 200 --out timing.json

The committed ``uncertainty.json`` merges one run per scenario (run at once, as two processes)
and adds, per setting, the default's paired difference from the held grasp vertex;
``uncertainty_learned.json`` is ``--method learned`` with the conditions mean, mean miss <= 0.05
/ 0.10 / 0.25 and the covariance-only miss discount (measured as ``objective=expected`` before
``miss_discount`` existed; the same computation, renamed); ``uncertainty_residual_mlp.json`` is
``--method residual_mlp`` with mean, expected and the held grasp vertex;
``uncertainty_seeds.json`` is ``--scenario beyond_edge --steps 1 --planner-seeds 4`` with the
five ``expected`` conditions of ``SEED_CONDITIONS``; ``uncertainty_timing.json`` is
``--timing 200 --out bench/results/uncertainty_timing.json`` (without ``--out`` a run writes
``uncertainty.json``).

For each scenario and number of steps (1, 2): the in-process closed loop
(``tissue_study.graphs.inprocess.run_inprocess``, seed 0, the same seeded episodes for every
condition) with the ``gaussian`` estimator (posterior covariance and ``posterior_modes`` = 8
modes handed to the planner, unless the condition says otherwise) under each planner condition
below, and with the ``oracle``. The
oracle recovery of a condition is its mean improvement (final minus initial true exposure) over
the oracle's (the oracle plans with the default config; its covariance is 0 and it has no
modes, so every condition plans the oracle's pulls alike). Missed grasps: pulls whose grasp point
was off the true sheet (``Step.missed_grasp``). Planning time: ``Planner.plan`` per call, wall
clock and this thread's CPU time, with BLAS limited to one thread as the nodes do.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

from tissue_estimator.registry import make_estimator
from tissue_model.scenarios import get_scenario
from tissue_planner.planner import Planner, PlannerConfig, paper_budget
from tissue_study.graphs.inprocess import run_inprocess


RESULTS = Path(__file__).resolve().parent / "results"
def paper_config(**fields) -> PlannerConfig:
    """The paper's search (200 x 16 x 16, the planner's default when these were measured) with
    ``fields`` changed."""
    return dataclasses.replace(paper_budget(), **fields)


CONDITIONS = {  # name -> PlannerConfig fields, and "modes": the estimator's posterior_modes (8)
    "mean": dict(objective="mean"),
    "mean, miss <= 0.10": dict(objective="mean", max_miss_probability=0.10),
    "expected": dict(objective="expected"),
    "expected, grasp vertex held in samples": dict(objective="expected", grasp_nearest=False),
    "expected, miss <= 0.10": dict(objective="expected", max_miss_probability=0.10),
    "expected, risk_aversion 0.5": dict(objective="expected", risk_aversion=0.5),
    "expected, top_k 8": dict(objective="expected", top_k=8),
    "expected, top_k 32, samples 8": dict(objective="expected", top_k=32, num_samples=8),
    "expected, top_k 32": dict(objective="expected", top_k=32),
    "expected, covariance only (miss discount)": dict(objective="expected", miss_discount=True,
                                                      modes=0),
    "mean, miss <= 0.05": dict(objective="mean", max_miss_probability=0.05),
    "mean, miss <= 0.25": dict(objective="mean", max_miss_probability=0.25),
    "expected, grasp vertex held, top_k 32": dict(objective="expected", grasp_nearest=False,
                                                 top_k=32),
    "expected, samples 8": dict(objective="expected", num_samples=8),
}
CONDITIONS["expected, refine"] = dict(objective="expected", refine=True)
CONDITIONS["expected, refine, top_k 8"] = dict(objective="expected", refine=True, top_k=8)
for _fields in CONDITIONS.values():  # measured before refine was the default: without it
    _fields.setdefault("refine", False)
DEFAULT_CONDITIONS = list(CONDITIONS)[:10]
TIMED_CONDITIONS = ["mean", "mean, miss <= 0.10", "expected",
                    "expected, grasp vertex held in samples", "expected, top_k 8",
                    "expected, top_k 32", "expected, samples 8", "expected, refine",
                    "expected, refine, top_k 8"]
"""What ``--timing`` times, round robin over the same estimates."""
SEED_CONDITIONS = ["mean", "expected", "expected, grasp vertex held in samples",
                   "expected, top_k 8", "expected, top_k 32", "expected, samples 8",
                   "expected, grasp vertex held, top_k 32"]
"""``--planner-seeds``' default conditions: the planner's own draws move a 200-episode
recovery in ``beyond_edge`` by +-2 points, so close variants are compared over seeds."""


class TimedPlanner:
    """A Planner whose plan() calls are timed."""

    def __init__(self, planner: Planner) -> None:
        self.planner, self.target = planner, planner.target
        self.wall: list[float] = []
        self.cpu: list[float] = []

    def plan(self, *args):
        w, c = time.perf_counter(), time.thread_time()
        out = self.planner.plan(*args)
        self.cpu.append(time.thread_time() - c)
        self.wall.append(time.perf_counter() - w)
        return out


def percentiles(seconds: list[float]) -> dict[str, float]:
    ms = np.asarray(seconds) * 1e3
    return {"p50_ms": round(float(np.median(ms)), 3),
            "p99_ms": round(float(np.quantile(ms, 0.99)), 3)}


def run_condition(scenario: str, steps: int, episodes: int, method: str,
                  config: PlannerConfig, modes: int = 8) -> dict:
    estimator = make_estimator(method, scenario, posterior_modes=modes)
    planner = TimedPlanner(Planner(get_scenario(scenario).target, config))
    log: list = []
    records = run_inprocess(scenario, seed=0, episodes=episodes, steps=steps, estimator=estimator,
                            planner=planner, pull_log=log)
    improvement = np.array([r.improvement for r in records])
    return {"improvement": improvement.tolist(),
            "mean_improvement": float(improvement.mean()),
            "missed_grasps": sum(missed is not None for _, missed in log),
            "noop_pulls": sum(plan.is_noop for plan, _ in log),
            "pulls": len(log),
            "plan_wall": percentiles(planner.wall), "plan_cpu": percentiles(planner.cpu)}


def timing(scenarios: list[str], count: int) -> dict:
    """Planning and estimation cost alone, on ``count`` first-step gaussian estimates per
    scenario (nothing else running in this process): plan() per config, estimate_full() with and
    without modes, and the bytes of one /tissue/mesh_estimate."""
    from builtin_interfaces.msg import Time
    from tissue_contract.codecs import encode_mesh
    from tissue_model.observation import observe
    from tissue_model.scenarios import make_episode, observation_rng

    out: dict = {}
    for scenario in scenarios:
        sc = get_scenario(scenario)
        observations = [observe(make_episode(sc, 0, k).state, observation_rng(0, k, 0))
                        for k in range(count)]
        rows: dict = {}
        for modes in (0, 8, 16):
            est = make_estimator("gaussian", scenario, posterior_modes=modes)
            est.estimate_full(observations[0])
            wall, cpu, estimates = [], [], []
            for obs in observations:
                w, c = time.perf_counter(), time.thread_time()
                estimates.append(est.estimate_full(obs))
                cpu.append(time.thread_time() - c)
                wall.append(time.perf_counter() - w)
            e = estimates[0]
            msg = encode_mesh(e.mesh, Time(), "tissue", e.covariance, e.modes)
            rows[f"estimate_full, posterior_modes {modes}"] = {
                "wall": percentiles(wall), "cpu": percentiles(cpu), "message_bytes": len(msg.data)}
            if modes == 8:
                with_modes = estimates
        # Round robin: every estimate is planned by each config in turn, so a change of load
        # from other jobs during the run falls on all configs alike.
        planners = {name: TimedPlanner(Planner(sc.target, paper_config(**CONDITIONS[name])))
                    for name in TIMED_CONDITIONS}
        for planner in planners.values():
            planner.plan(with_modes[0].mesh, with_modes[0].covariance, with_modes[0].modes)
            planner.wall.clear(), planner.cpu.clear()
        for e in with_modes:
            for planner in planners.values():
                planner.plan(e.mesh, e.covariance, e.modes)
        for name, planner in planners.items():
            rows[f"plan, {name}"] = {"wall": percentiles(planner.wall),
                                     "cpu": percentiles(planner.cpu)}
            cell = rows[f"plan, {name}"]
            print(f"{scenario:12s} plan {name:40s} wall p50 {cell['wall']['p50_ms']:.2f} ms "
                  f"p99 {cell['wall']['p99_ms']:.2f}, cpu p50 {cell['cpu']['p50_ms']:.2f}",
                  flush=True)
        out[scenario] = rows
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--scenario", action="append", choices=("paper", "beyond_edge"))
    ap.add_argument("--episodes", type=int, default=200)
    ap.add_argument("--method", default="gaussian", help="the estimator compared with the oracle")
    ap.add_argument("--steps", type=int, action="append", choices=(1, 2))
    ap.add_argument("--condition", action="append", choices=tuple(CONDITIONS))
    ap.add_argument("--out", type=Path, default=RESULTS / "uncertainty.json")
    ap.add_argument("--planner-seeds", type=int, default=0, metavar="N",
                    help="run each condition with PlannerConfig.seed 0..N-1 (default conditions: "
                         "SEED_CONDITIONS) -> recovery per seed and its mean")
    ap.add_argument("--timing", type=int, default=0, metavar="N",
                    help="only time plan() and estimate_full() on N first-step estimates")
    args = ap.parse_args(argv)
    scenarios = args.scenario or ["paper", "beyond_edge"]
    conditions = args.condition or (SEED_CONDITIONS if args.planner_seeds else
                                    DEFAULT_CONDITIONS)
    result = {"machine": {"platform": platform.platform(), "cpus": os.cpu_count(),
                          "python": sys.version.split()[0], "numpy": np.__version__,
                          "load_average_start": list(os.getloadavg())},
              "episodes": args.episodes, "seed": 0, "estimator": args.method, "posterior_modes": 8,
              "conditions": {name: CONDITIONS[name] for name in conditions}, "results": {}}
    started = time.perf_counter()
    if args.timing:
        with threadpool_limits(1):
            result = {"machine": result["machine"], "timing": timing(scenarios, args.timing)}
        result["machine"]["load_average_end"] = list(os.getloadavg())
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(result, indent=1) + "\n")
        print(f"wrote {args.out}")
        return 0
    if args.planner_seeds:
        with threadpool_limits(1):
            result["results"] = seed_sweep(scenarios, args.steps or [1], args.episodes,
                                           args.method, conditions, args.planner_seeds)
        return write(result, args.out, started)
    with threadpool_limits(1):
        for scenario in scenarios:
            for steps in args.steps or [1, 2]:
                key = f"{scenario} {steps} step"
                oracle = run_condition(scenario, steps, args.episodes, "oracle",
                                       paper_config(objective="mean"))
                rows = {"oracle": oracle}
                for name in conditions:
                    fields = dict(CONDITIONS[name])
                    modes = fields.pop("modes", 8)
                    row = run_condition(scenario, steps, args.episodes, args.method,
                                        paper_config(**fields), modes)
                    row["oracle_recovery"] = row["mean_improvement"] / oracle["mean_improvement"]
                    diff = np.array(row["improvement"]) - np.array(rows.get(
                        f"{args.method} mean", row)["improvement"])
                    row["paired_vs_mean"] = {"mean_diff": float(diff.mean()),
                                             "se": float(diff.std(ddof=1) / np.sqrt(diff.size))}
                    rows[f"{args.method} {name}"] = row
                    print(f"{key:22s} {name:30s} recovery {row['oracle_recovery']:.3f} "
                          f"missed {row['missed_grasps']:3d}/{row['pulls']} "
                          f"noop {row['noop_pulls']:3d} "
                          f"plan p50 {row['plan_cpu']['p50_ms']:.1f} ms cpu "
                          f"({row['plan_wall']['p50_ms']:.1f} wall, "
                          f"p99 {row['plan_wall']['p99_ms']:.1f})",
                          flush=True)
                result["results"][key] = rows
    return write(result, args.out, started)


def write(result: dict, out: Path, started: float) -> int:
    result["machine"]["load_average_end"] = list(os.getloadavg())
    result["seconds"] = round(time.perf_counter() - started, 1)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=1) + "\n")
    print(f"wrote {out} in {result['seconds']} s")
    return 0


def seed_sweep(scenarios: list[str], steps_list: list[int], episodes: int, method: str,
               conditions: list[str], seeds: int) -> dict:
    """Oracle recovery of each condition with planner seeds 0..seeds-1 (the oracle with the
    default seed, as in the main table), their mean and the planning CPU p50 per seed."""
    out: dict = {}
    for scenario in scenarios:
        for steps in steps_list:
            key = f"{scenario} {steps} step"
            oracle = run_condition(scenario, steps, episodes, "oracle",
                                   paper_config(objective="mean"))["mean_improvement"]
            rows: dict = {"oracle_mean_improvement": oracle}
            for name in conditions:
                fields = dict(CONDITIONS[name])
                modes = fields.pop("modes", 8)
                recovery, cpu = [], []
                for seed in range(seeds):
                    row = run_condition(scenario, steps, episodes, method,
                                        paper_config(seed=seed, **fields), modes)
                    recovery.append(row["mean_improvement"] / oracle)
                    cpu.append(row["plan_cpu"]["p50_ms"])
                rows[f"{method} {name}"] = {"recovery": recovery,
                                            "mean_recovery": float(np.mean(recovery)),
                                            "plan_cpu_p50_ms": cpu}
                print(f"{key:22s} {name:40s} recovery " + " ".join(f"{r:.3f}" for r in recovery)
                      + f" mean {np.mean(recovery):.3f}", flush=True)
            out[key] = rows
    return out


if __name__ == "__main__":
    sys.exit(main())
