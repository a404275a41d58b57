"""Planner benchmark: planning-step times and the proposal comparison.

    .venv/bin/python bench/bench_planner.py            # -> bench/results/planner.json
    .venv/bin/python bench/bench_planner.py --quick    # -> bench/results/planner_quick.json

Step times: ``Planner.plan`` on the initial (true) states of the first episodes of both
scenarios, wall clock (``perf_counter``) and this thread's CPU time (``thread_time``, less
disturbed by other processes on a shared machine), after one warm-up call (which builds the
cached patch responses, about 20 ms once per process).

Proposal comparison: the oracle loop of one step. For each seeded episode the planner plans on
the true state; the pull is executed with the episode's TRUE relaxation (``physics.pull``, as the
simulator does) and scored by the true exposure after it minus before (0 for a no-op).
Improvable episodes start below exposure 0.95.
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

from tissue_model.exposure import exposure, exposure_batch_pixelwise
from tissue_model.physics import pull, pull_batch
from tissue_model.scenarios import SCENARIOS, make_episode
from tissue_planner.planner import Planner, PlannerConfig

RESULTS = Path(__file__).resolve().parent / "results"
CANDIDATES = (200, 2000)
IMPROVABLE_BELOW = 0.95
SUCCESS_ABOVE = 0.05

# The proposals compared: name -> PlannerConfig fields. "uniform, independent" is the prototype's.
PROPOSALS = {
    "uniform": dict(proposal="uniform", displacements_per_grasp=1),
    "uniform_grouped": dict(proposal="uniform", displacements_per_grasp=4),
    "target_weighted_independent": dict(proposal="target_weighted", displacements_per_grasp=1),
    "target_weighted": dict(proposal="target_weighted", displacements_per_grasp=4),  # default
}
SENSITIVITY = {  # full run only: the target_weighted knobs
    "target_weighted spread 0.05": dict(grasp_spread=0.05),
    "target_weighted spread 0.20": dict(grasp_spread=0.20),
    "target_weighted uniform_share 0": dict(uniform_share=0.0),
    "target_weighted uniform_share 0.3": dict(uniform_share=0.3),
}
TIMED = ("uniform", "target_weighted")


def percentiles(samples: list[float]) -> dict[str, float]:
    ms = np.asarray(samples) * 1e3
    return {"p50_ms": round(float(np.median(ms)), 3), "p99_ms": round(float(np.quantile(ms, 0.99)), 3),
            "mean_ms": round(float(ms.mean()), 3), "samples": int(ms.size)}


def time_steps(states: list[tuple[str, np.ndarray]], repeats: int) -> dict:
    out = {}
    for name in TIMED:
        for n in CANDIDATES:
            planners = {s: Planner(SCENARIOS[s].target, PlannerConfig(num_candidates=n, **PROPOSALS[name]))
                        for s in SCENARIOS}
            planners[states[0][0]].plan(states[0][1])  # warm-up: caches, allocator
            wall, cpu = [], []
            for _ in range(repeats):
                for scenario, state in states:
                    t0, c0 = time.perf_counter(), time.thread_time()
                    planners[scenario].plan(state)
                    cpu.append(time.thread_time() - c0)
                    wall.append(time.perf_counter() - t0)
            out[f"{name} {n}"] = {"wall": percentiles(wall), "cpu": percentiles(cpu)}
            print(f"  {name:16s} {n:5d}: wall p50 {out[f'{name} {n}']['wall']['p50_ms']:7.2f} ms "
                  f"p99 {out[f'{name} {n}']['wall']['p99_ms']:7.2f} ms, "
                  f"cpu p50 {out[f'{name} {n}']['cpu']['p50_ms']:7.2f} ms", flush=True)
    return out


def time_direct(states: list[tuple[str, np.ndarray]], counts: tuple[int, ...]) -> dict:
    """The straightforward pipeline for context: ``pull_batch`` (one relaxation per candidate)
    and the pixelwise reference exposure, on the default planner's candidates."""
    out = {}
    for n in counts:
        wall = []
        for scenario, state in states:
            planner = Planner(SCENARIOS[scenario].target, PlannerConfig(num_candidates=n))
            grasp, disp = planner.candidates(state)
            t0 = time.perf_counter()
            batch = pull_batch(state, grasp, disp, planner.config.relaxation)
            exposure_batch_pixelwise(batch, planner.target)
            wall.append(time.perf_counter() - t0)
        out[f"direct {n}"] = {"wall": percentiles(wall)}
        print(f"  direct pull_batch + pixelwise exposure {n:5d}: wall p50 "
              f"{out[f'direct {n}']['wall']['p50_ms']:7.1f} ms", flush=True)
    return out


def compare(configs: dict[str, dict], episodes: int) -> dict:
    out = {}
    for scenario_name, scenario in SCENARIOS.items():
        eps = [make_episode(scenario, 0, k) for k in range(episodes)]
        before = np.array([exposure(ep.state, scenario.target) for ep in eps])
        improvable = before < IMPROVABLE_BELOW
        rows = {}
        for name, fields in configs.items():
            row = {}
            for n in CANDIDATES:
                planner = Planner(scenario.target, PlannerConfig(num_candidates=n, **fields))
                gains, noops, predicted = [], 0, []
                for ep, e0 in zip(eps, before):
                    plan = planner.plan(ep.state)
                    noops += plan.is_noop
                    after = e0 if plan.is_noop else exposure(
                        pull(ep.state, plan.grasp_vertex, plan.displacement, ep.relaxation), scenario.target)
                    gains.append(after - e0)
                    predicted.append(plan.predicted_exposure - plan.current_exposure)
                gains = np.array(gains)
                row[str(n)] = {
                    "mean_improvement_improvable": round(float(gains[improvable].mean()), 4),
                    "mean_improvement_all": round(float(gains.mean()), 4),
                    "success_improvable": round(float((gains[improvable] > SUCCESS_ABOVE).mean()), 4),
                    "mean_predicted_improvement_improvable":
                        round(float(np.mean(np.array(predicted)[improvable])), 4),
                    "noops": int(noops),
                }
            m200, m2000 = (row[str(n)]["mean_improvement_improvable"] for n in CANDIDATES)
            row["gain_200_to_2000"] = round(m2000 / m200 - 1.0, 4) if m200 > 0 else None
            rows[name] = row
            print(f"  {scenario_name:11s} {name:34s} 200: {m200:.4f}  2000: {m2000:.4f}  "
                  f"gain {100 * row['gain_200_to_2000']:+.1f}%", flush=True)
        out[scenario_name] = {"episodes": episodes, "improvable": int(improvable.sum()),
                              "proposals": rows}
    return out


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer episodes and repetitions")
    parser.add_argument("--episodes", type=int, default=None,
                        help="episodes per scenario for the comparison (100; --quick 20)")
    parser.add_argument("--out", type=Path, default=None, help="output JSON path")
    args = parser.parse_args(argv)
    episodes = args.episodes or (20 if args.quick else 100)
    out_path = args.out or RESULTS / ("planner_quick.json" if args.quick else "planner.json")

    timing_eps = 6 if args.quick else 20
    states = [(name, make_episode(sc, 0, k).state) for name, sc in SCENARIOS.items()
              for k in range(timing_eps)]
    print(f"step times, {len(states)} states:")
    timing = time_steps(states, repeats=2 if args.quick else 5)
    timing.update(time_direct(states[:4] if args.quick else states[::4],
                              (200,) if args.quick else CANDIDATES))
    configs = dict(PROPOSALS) if args.quick else {**PROPOSALS, **{
        k: {**PROPOSALS["target_weighted"], **v} for k, v in SENSITIVITY.items()}}
    print(f"proposal comparison, {episodes} episodes per scenario (oracle, true relaxation):")
    comparison = compare(configs, episodes)

    result = {
        "machine": {"platform": platform.platform(), "processor": platform.processor(),
                    "cpus": os.cpu_count(), "python": sys.version.split()[0],
                    "numpy": np.__version__, "load_average": os.getloadavg()},
        "quick": args.quick,
        "default_config": {f.name: getattr(PlannerConfig(), f.name) for f in dataclasses.fields(PlannerConfig)
                           if f.name not in ("relaxation", "raster")},
        "proposals": PROPOSALS,
        "step_time": timing,
        "comparison": comparison,
    }
    out_path.parent.mkdir(parents=True, exist_ok=True)
    out_path.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {out_path}")


if __name__ == "__main__":
    main()
