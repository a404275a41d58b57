"""Episode throughput of the full ROS graph and of the in-process loop.

Writes bench/results/throughput.json. Usage:
    .venv/bin/python bench/bench_throughput.py [--episodes 50] [--method learned] [--steps 1]
"""
from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

from tissue_estimator.estimators import make_estimator
from tissue_planner.planner import Planner, PlannerConfig
from tissue_runner.experiment import machine
from tissue_runner.graph import load_params, run_graph
from tissue_runner.inprocess import run_inprocess
from tissue_runner.metrics import load_metrics
from tissue_sim.scenarios import get_scenario


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--method", default="learned")
    parser.add_argument("--candidates", type=int, default=200)
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "throughput.json")
    args = parser.parse_args()
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    results = {"machine": machine(), "episodes": args.episodes, "method": args.method,
               "num_candidates": args.candidates, "graph": {}, "inprocess": {}}
    for steps in (1, 2):
        params = load_params()
        params["tissue_runner"]["ros__parameters"].update(episodes=args.episodes, steps=steps,
                                                          progress=False)
        params["tissue_estimator"]["ros__parameters"]["method"] = args.method
        params["tissue_planner"]["ros__parameters"]["num_candidates"] = args.candidates
        with tempfile.TemporaryDirectory() as tmp:
            start = time.perf_counter()
            code = run_graph(params, Path(tmp) / "run", quiet=True)
            wall = time.perf_counter() - start
            _, records = load_metrics(Path(tmp) / "run" / "metrics.json")
        assert code == 0, f"graph run failed with {code}"
        # Steady state: from the first episode's first true mesh to the last one's (stamps are ns).
        span = (records[-1].stamps[-1] - records[0].stamps[0]) / 1e9
        results["graph"][f"{steps}step"] = {"wall_s_incl_startup": round(wall, 2),
                                            "episodes_per_s": round(len(records) / wall, 2),
                                            "steady_episodes_per_s": round((len(records) - 1) / span, 2)}
        scenario = get_scenario("paper")
        estimator = make_estimator(args.method, "paper")
        planner = Planner(scenario.target, PlannerConfig(num_candidates=args.candidates))
        start = time.perf_counter()
        run_inprocess("paper", 0, args.episodes, steps, estimator, planner)
        wall = time.perf_counter() - start
        results["inprocess"][f"{steps}step"] = {"wall_s": round(wall, 2),
                                                "episodes_per_s": round(args.episodes / wall, 2)}
        print(steps, results["graph"][f"{steps}step"], results["inprocess"][f"{steps}step"])
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, indent=1))
    print(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
