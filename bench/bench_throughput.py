"""Episode throughput and per-stage latency of the full ROS graph, against the in-process loop
measured in the same run.

Writes bench/results/throughput.json. Usage:
    .venv/bin/python bench/bench_throughput.py [--episodes 200] [--method learned] [--candidates 200]

For each step count (1, 2): one graph run (``tissue_study.graphs.graph.run_graph``: simulator,
estimator, planner and runner as four processes over DDS, the bag recorded as in the study),
then the in-process loop (``tissue_study.graphs.inprocess.run_inprocess``) on the same seeded
episodes with the same estimator and planner settings, BLAS limited to one thread as the nodes
do. Steady throughput counts from the first recorded episode's reset request to the last
episode's last message (the graph's start-up, discovery and warm-up excluded; the wall time
with them is recorded too). The per-stage latency is ``tissue_study.report.stats`` over the bag's
receive times: observation -> estimate is the estimator node (the issue's "<= 2 ms p99" figure
includes the DDS hops to and from it), estimate -> pull the planner node.
"""
from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from dataclasses import asdict, replace
from pathlib import Path

from threadpoolctl import threadpool_limits

from tissue_estimator.registry import make_estimator
from tissue_model.scenarios import get_scenario
from tissue_planner.planner import Planner, paper_budget
from tissue_record.bag.steplog import StepLog
from tissue_record.metrics import load_metrics
from tissue_study.configure import load_params
from tissue_study.experiment.host import machine
from tissue_study.graphs.graph import run_graph
from tissue_study.graphs.inprocess import run_inprocess
from tissue_study.report.stats import stage_samples, summarise_stages


def graph_run(episodes: int, steps: int, method: str, candidates: int, scenario: str) -> dict:
    params = load_params()
    params["tissue_runner"]["ros__parameters"].update(episodes=episodes, steps=steps,
                                                      progress=False, scenario=scenario)
    params["tissue_estimator"]["ros__parameters"].update(method=method, scenario=scenario)
    params["tissue_planner"]["ros__parameters"]["num_candidates"] = candidates
    params["tissue_sim"]["ros__parameters"]["scenario"] = scenario
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        code = run_graph(params, Path(tmp) / "run", quiet=True)
        wall = time.perf_counter() - start
        _, records = load_metrics(Path(tmp) / "run" / "metrics.json")
        log = StepLog.from_bag(Path(tmp) / "run" / "bag")
    assert code == 0, f"graph run failed with {code}"
    last = max(t for per_topic in log.received.values() for t in per_topic.values())
    first_reset = records[0].reset_ns
    assert first_reset is not None
    span = (last - first_reset) / 1e9
    latency = summarise_stages(stage_samples(records, log.received))
    return {"wall_s_incl_startup": round(wall, 2), "steady_s": round(span, 2),
            "steady_episodes_per_s": round(len(records) / span, 2),
            "startup_s": round(wall - span, 2),
            "latency_ms": [{k: (round(v, 2) if isinstance(v, float) else v)
                            for k, v in asdict(row).items()} for row in latency]}


def inprocess_run(episodes: int, steps: int, method: str, candidates: int, scenario: str) -> dict:
    estimator = make_estimator(method, scenario)
    # the graph's search (config/graph.yaml: the paper's samples) with these candidates
    planner = Planner(get_scenario(scenario).target,
                      replace(paper_budget(), num_candidates=candidates))
    with threadpool_limits(1):
        start = time.perf_counter()
        run_inprocess(scenario, 0, episodes, steps, estimator, planner)
        wall = time.perf_counter() - start
    return {"wall_s": round(wall, 2), "episodes_per_s": round(episodes / wall, 2)}


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--method", default="learned")
    parser.add_argument("--candidates", type=int, default=200)
    parser.add_argument("--scenario", default="paper")
    parser.add_argument("--out", type=Path,
                        default=Path(__file__).parent / "results" / "throughput.json")
    args = parser.parse_args()
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    results: dict = {"machine": machine(), "load_average_start": os.getloadavg(),
                     "episodes": args.episodes, "method": args.method, "scenario": args.scenario,
                     "num_candidates": args.candidates, "graph": {}, "inprocess": {}, "ratio": {}}
    for steps in (1, 2):
        key = f"{steps}step"
        graph = graph_run(args.episodes, steps, args.method, args.candidates, args.scenario)
        inproc = inprocess_run(args.episodes, steps, args.method, args.candidates, args.scenario)
        results["graph"][key], results["inprocess"][key] = graph, inproc
        results["ratio"][key] = round(inproc["episodes_per_s"] / graph["steady_episodes_per_s"], 2)
        print(key, {k: v for k, v in graph.items() if k != "latency_ms"}, inproc,
              f"in-process / graph = {results['ratio'][key]}")
        for row in graph["latency_ms"]:
            print(f"  {row['stage']:28s} n={row['n']:4d} p50={row['p50_ms']} p90={row['p90_ms']} "
                  f"p99={row['p99_ms']} ms")
    results["load_average_end"] = os.getloadavg()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
