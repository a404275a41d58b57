"""The default planner's step time under uncertainty, and its choices, on seeded estimates.

    .venv/bin/python bench/bench_plan_speed.py                 # -> bench/results/plan_speed_default_*.json
    .venv/bin/python bench/bench_plan_speed.py --compare OLD.json   # also: same plans as OLD?

``Planner.plan(mesh, covariance, modes)`` with the default ``PlannerConfig`` (1,000 candidates,
``expected`` over 32 coherent samples of 8 posterior modes for the top 32, ``refine``,
``grasp_nearest``; ``--paper-budget``: 200 x 16 x 16, as before issue 24) on the first-step
``gaussian`` estimates (covariance and 8 modes) of episodes 0..N-1 of both scenarios, and on
the second-step estimate after the paper-budget planner's pull (so the states include pulled
sheets, the same states at every budget). BLAS limited to one thread; wall clock
(``perf_counter``) and this thread's CPU time (``thread_time``), after one warm-up call; every
estimate is planned ``--repeats`` times, round robin, so load from other jobs falls on all
alike, and each state's least CPU time over the repeats is reported too
(``cpu_least_of_repeats``: on a shared machine the least disturbed figure). The JSON records the load average.

Every plan's choice (grasp vertex, grasp and release point, predicted exposure, expected gain,
miss probability) is written in full float precision under ``plans``; ``--compare`` checks them
against another run's, bit for bit (the planner is a pure function of its inputs, so a faster
planner must choose identically).
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

from tissue_estimator.registry import make_estimator
from tissue_model.observation import observe
from tissue_model.physics import pull
from tissue_model.scenarios import get_scenario, make_episode, observation_rng
from tissue_planner.planner import Plan, Planner, PlannerConfig, paper_budget


RESULTS = Path(__file__).resolve().parent / "results"


def _choice(plan: Plan) -> list:
    return [plan.grasp_vertex, *map(float, plan.grasp_point), *map(float, plan.release_point),
            plan.predicted_exposure, plan.current_exposure, plan.expected_gain,
            plan.miss_probability]


def _inputs(scenario: str, episodes: int, planner: Planner) -> list:
    """First- and second-step gaussian estimates (mesh, covariance, modes) of the episodes."""
    sc = get_scenario(scenario)
    est = make_estimator("gaussian", scenario, posterior_modes=8)
    out = []
    for k in range(episodes):
        episode = make_episode(sc, 0, k)
        first = est.estimate_full(observe(episode.state, observation_rng(0, k, 0)))
        out.append((first.mesh, first.covariance, first.modes))
        plan = planner.plan(first.mesh, first.covariance, first.modes)
        state = episode.state if plan.is_noop else pull(episode.state, plan.grasp_vertex,
                                                        plan.displacement, episode.relaxation)
        second = est.estimate_full(observe(state, observation_rng(0, k, 1)))
        out.append((second.mesh, second.covariance, second.modes))
    return out


def _percentiles(seconds: list[float]) -> dict[str, float]:
    ms = np.asarray(seconds) * 1e3
    return {"p50_ms": round(float(np.median(ms)), 3), "p90_ms": round(float(np.quantile(ms, 0.9)), 3),
            "p99_ms": round(float(np.quantile(ms, 0.99)), 3), "samples": int(ms.size)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--episodes", type=int, default=100, help="per scenario (2 states each)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", type=Path, help="default: bench/results/plan_speed_default_<budget>.json, "
                    "with --paper-budget bench/results/plan_speed.json (the earlier rounds')")
    ap.add_argument("--compare", type=Path, help="a previous run's JSON: are the plans the same?")
    ap.add_argument("--paper-budget", action="store_true",
                    help="plan with the paper's 200 x 16 x 16 (the default before issue 24)")
    args = ap.parse_args(argv)
    config = paper_budget() if args.paper_budget else PlannerConfig()
    if args.out is None:
        args.out = RESULTS / ("plan_speed.json" if args.paper_budget else
                              f"plan_speed_default_{config.num_candidates}x{config.num_samples}"
                              f"x{config.top_k}.json")
    result: dict = {"machine": {"platform": platform.platform(), "cpus": os.cpu_count(),
                                "python": sys.version.split()[0], "numpy": np.__version__,
                                "load_average_start": list(os.getloadavg())},
                    "episodes": args.episodes, "repeats": args.repeats,
                    "config": "paper_budget" if args.paper_budget else "default",
                    "budget": f"{config.num_candidates}x{config.num_samples}x{config.top_k}",
                    "timing": {}, "plans": {}}
    with threadpool_limits(1):
        for scenario in ("paper", "beyond_edge"):
            planner = Planner(get_scenario(scenario).target, config)
            inputs = _inputs(scenario, args.episodes,
                             Planner(get_scenario(scenario).target, paper_budget()))
            planner.plan(*inputs[0])  # warm-up
            wall, cpu, plans = [], [], []
            for _ in range(args.repeats):
                plans = []
                for mesh, cov, modes in inputs:
                    w, c = time.perf_counter(), time.thread_time()
                    plans.append(planner.plan(mesh, cov, modes))
                    cpu.append(time.thread_time() - c)
                    wall.append(time.perf_counter() - w)
            # Each state's least CPU time over the repeats: the least disturbed by other jobs.
            least = np.asarray(cpu).reshape(args.repeats, len(inputs)).min(axis=0)
            result["timing"][scenario] = {"wall": _percentiles(wall), "cpu": _percentiles(cpu),
                                          "cpu_least_of_repeats": _percentiles(list(least))}
            result["plans"][scenario] = [_choice(p) for p in plans]
            t = result["timing"][scenario]
            print(f"{scenario:12s} {len(inputs)} states x {args.repeats}: wall p50 "
                  f"{t['wall']['p50_ms']:.2f} ms p99 {t['wall']['p99_ms']:.2f}, cpu p50 "
                  f"{t['cpu']['p50_ms']:.2f} ms p99 {t['cpu']['p99_ms']:.2f}; least of repeats p50 "
                  f"{t['cpu_least_of_repeats']['p50_ms']:.2f} ms", flush=True)
    result["machine"]["load_average_end"] = list(os.getloadavg())
    status = 0
    if args.compare:
        old = json.loads(args.compare.read_text())["plans"]
        for scenario, plans in result["plans"].items():
            same = sum(a == b for a, b in zip(plans, old[scenario]))
            print(f"{scenario}: {same} of {len(plans)} plans identical to {args.compare}")
            status |= same != len(plans) or len(plans) != len(old[scenario])
        result["compared_with"] = {"file": args.compare.name, "identical": not status}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1))
    print(f"wrote {args.out}")
    return status


if __name__ == "__main__":
    raise SystemExit(main())
