"""Estimator benchmarks: accuracy, robustness and latency; writes bench/results/estimators.json.

    .venv/bin/python bench/bench_estimators.py            # full: 1,000 states per scenario
    .venv/bin/python bench/bench_estimators.py --quick    # 200 states, fewer timings (~1 min)

- Accuracy: per-vertex RMSE (sqrt of the mean over states and vertices of the squared Euclidean
  vertex error) of every method on held-out seeded states and observations (40 vertices,
  sigma 0.02), per scenario, next to the PCA projection floor (the true state projected onto the
  shipped model's 12 components) and the textbook PCA-MAP that ignores the PCA residual.
- Robustness: the same RMSE for 10..160 observed vertices (sigma 0.02) and for sigma
  0.005..0.05 (40 vertices). ``pca_map`` is told the true sigma; ``learned`` was trained at
  40 / 0.02 only and sees the shifted data as is.
- Latency: one ``estimate`` call per observation in process (p50/p99), and through the node:
  a cloud published -> the estimate with its stamp received, one at a time (ping-pong).
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from tissue_estimator.estimators import METHODS, LatentEstimator, default_model_path, make_estimator
from tissue_estimator.model import load_model
from tissue_estimator.pca import MapSolver
from tissue_estimator.train import per_vertex_rmse
from tissue_sim.observation import NOISE_STD, NUM_OBSERVED, Observation, observe
from tissue_sim.scenarios import SCENARIOS, get_scenario, sample_states

REPO = Path(__file__).resolve().parents[1]
BENCH_STREAM = 7001  # disjoint from every stream tissue-train draws from
OBSERVED_GRID = (10, 20, 40, 80, 160)
NOISE_GRID = (0.005, 0.01, 0.02, 0.05)
ESTIMATING = ("naive", "pca_map", "learned")


def _rng(*key: int) -> np.random.Generator:
    return np.random.default_rng([BENCH_STREAM, *key])


def _rmse_of(estimator, observations: list[Observation], truths: np.ndarray) -> float:
    estimates = np.stack([estimator.estimate(o, t) for o, t in zip(observations, truths)])
    return round(per_vertex_rmse(estimates, truths), 5)


def _mean_state_rmse(estimator, observations, truths) -> float:
    estimates = np.stack([estimator.estimate(o, t) for o, t in zip(observations, truths)])
    return round(float(np.sqrt(((estimates - truths) ** 2).sum(-1).mean(axis=(1, 2))).mean()), 5)


def accuracy(scenario: str, truths: np.ndarray, seed: int) -> dict:
    rng = _rng(seed, 1)
    observations = [observe(s, rng) for s in truths]
    model = load_model(default_model_path(scenario))
    pca = model.pca
    estimators = {m: make_estimator(m, scenario) for m in METHODS}
    rmse = {m: _rmse_of(e, observations, truths) for m, e in estimators.items()}
    # The textbook closed form that trusts the 12 components fully (noise only, no residual).
    textbook = LatentEstimator("pca_map_textbook", MapSolver(pca, NOISE_STD, include_residual=False))
    rmse["pca_map_textbook"] = _rmse_of(textbook, observations, truths)
    rmse["projection_floor"] = round(per_vertex_rmse(pca.reconstruct(pca.project(truths)), truths), 5)
    return {"states": len(truths), "num_observed": NUM_OBSERVED, "noise_std": NOISE_STD,
            "pca_explained_ratio": round(pca.explained_ratio, 4), "rmse": rmse,
            "mean_state_rmse": {m: _mean_state_rmse(e, observations, truths)
                                for m, e in estimators.items() if m != "oracle"}}


def robustness(scenario: str, truths: np.ndarray, seed: int) -> dict:
    out: dict[str, dict] = {"num_observed": {}, "noise_std": {}}
    conditions = [("num_observed", m, m, NOISE_STD) for m in OBSERVED_GRID] + \
                 [("noise_std", s, NUM_OBSERVED, s) for s in NOISE_GRID]
    for k, (axis, value, count, sigma) in enumerate(conditions):
        rng = _rng(seed, 100 + k)
        observations = [observe(s, rng, count, sigma) for s in truths]
        estimators = {"naive": make_estimator("naive"),
                      "pca_map": make_estimator("pca_map", scenario, noise_std=sigma),
                      "learned": make_estimator("learned", scenario)}
        out[axis][str(value)] = {m: _rmse_of(estimators[m], observations, truths) for m in ESTIMATING}
    return out


def _percentiles(samples: list[float], scale: float, unit: str) -> dict:
    arr = np.asarray(samples) * scale
    return {"unit": unit, "n": int(arr.size), "p50": round(float(np.percentile(arr, 50)), 4),
            "p99": round(float(np.percentile(arr, 99)), 4), "mean": round(float(arr.mean()), 4),
            "max": round(float(arr.max()), 4)}


def latency_in_process(truths: np.ndarray, seed: int, repeats: int) -> dict:
    rng = _rng(seed, 2)
    observations = [observe(s, rng) for s in truths]
    out = {}
    for method in METHODS:
        est = make_estimator(method, "paper")
        for o, t in zip(observations[:50], truths[:50]):  # warm caches and allocators
            est.estimate(o, t)
        samples = []
        for r in range(repeats):
            o, t = observations[r % len(observations)], truths[r % len(truths)]
            start = time.perf_counter_ns()
            est.estimate(o, t)
            samples.append(time.perf_counter_ns() - start)
        out[method] = _percentiles(samples, 1e-3, "us")
    return out


def latency_node(truths: np.ndarray, seed: int, round_trips: int) -> dict:
    """Start one tissue-estimator per method and time publish -> estimate received."""
    os.environ.setdefault("ROS_DOMAIN_ID", str(150 + os.getpid() % 80))
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from sensor_msgs.msg import PointCloud2

    from tissue_sim import interfaces as ifc
    from tissue_sim.codecs import encode_mesh, encode_observation, ns_to_stamp, stamp_to_ns

    rng = _rng(seed, 3)
    observations = [observe(s, rng) for s in truths]
    exe = str(Path(sys.executable).parent / "tissue-estimator")
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node("bench_estimators", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    obs_pub = node.create_publisher(PointCloud2, ifc.OBSERVATION_TOPIC, ifc.RELIABLE)
    mesh_pub = node.create_publisher(PointCloud2, ifc.MESH_TRUE_TOPIC, ifc.RELIABLE)
    received: dict[int, int] = {}
    node.create_subscription(
        PointCloud2, ifc.MESH_ESTIMATE_TOPIC,
        lambda m: received.setdefault(stamp_to_ns(m.header.stamp), time.perf_counter_ns()),
        ifc.RELIABLE)

    def spin_until(done, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while not done():
            if time.monotonic() > deadline:
                return False
            executor.spin_once(timeout_sec=0.001)
        return True

    out = {}
    stamp_ns = 1
    try:
        for method in METHODS:
            proc = subprocess.Popen([exe, "--ros-args", "-p", f"method:={method}"],
                                    stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            try:
                if not spin_until(lambda: obs_pub.get_subscription_count() > 0
                                  and node.count_publishers(ifc.MESH_ESTIMATE_TOPIC) > 0, 30):
                    raise RuntimeError(f"tissue-estimator ({method}) did not join the graph")
                time.sleep(0.5)  # let discovery settle before timing
                samples, lost = [], 0
                for r in range(round_trips + 20):
                    stamp_ns += 1
                    stamp = ns_to_stamp(stamp_ns)
                    k = r % len(observations)
                    msg = encode_observation(observations[k], stamp, "tissue")
                    truth_msg = encode_mesh(truths[k], stamp, "tissue")
                    start = time.perf_counter_ns()
                    obs_pub.publish(msg)
                    if method == "oracle":
                        mesh_pub.publish(truth_msg)
                    if not spin_until(lambda sent=stamp_ns: sent in received, 2.0):
                        lost += 1
                        continue
                    if r >= 20:  # the first round trips warm up DDS and the node
                        samples.append(received[stamp_ns] - start)
                out[method] = {**_percentiles(samples, 1e-6, "ms"), "lost": lost}
            finally:
                # SIGINT, not SIGTERM: an idle node can miss SIGTERM (spin_node handles it in
                # Python, which runs only once the executor wakes); rclpy handles SIGINT itself.
                proc.send_signal(signal.SIGINT)
                try:
                    proc.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()
            while node.count_publishers(ifc.MESH_ESTIMATE_TOPIC) > 0:
                executor.spin_once(timeout_sec=0.05)
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    return out


def _machine() -> dict:
    cpu = next((line.split(":", 1)[1].strip() for line in Path("/proc/cpuinfo").read_text().splitlines()
                if line.startswith("model name")), platform.processor())
    import torch

    return {"cpu": cpu, "cores": os.cpu_count(), "python": platform.python_version(),
            "numpy": np.__version__, "torch": torch.__version__,
            "load_average_at_start": [round(x, 2) for x in os.getloadavg()]}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="200 states, fewer timing samples")
    parser.add_argument("--states", type=int, default=None, help="held-out states per scenario")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no-node", action="store_true", help="skip the node round-trip timing")
    parser.add_argument("--out", type=Path, default=REPO / "bench" / "results" / "estimators.json")
    args = parser.parse_args(argv)
    states = args.states or (200 if args.quick else 1000)
    started = time.perf_counter()
    result: dict = {"machine": _machine(),
                    "config": {"states": states, "seed": args.seed, "quick": args.quick,
                               "rmse": "sqrt(mean over states and vertices of squared Euclidean error)"},
                    "models": {}, "accuracy": {}, "robustness": {}}
    truths = {}
    for name in SCENARIOS:
        truths[name] = sample_states(get_scenario(name), _rng(args.seed, 0, len(name)), states).states
        info = load_model(default_model_path(name)).info
        result["models"][name] = {k: v for k, v in info.items() if k != "history"}
        result["accuracy"][name] = accuracy(name, truths[name], args.seed)
        print(f"{name}: {json.dumps(result['accuracy'][name]['rmse'])}", flush=True)
        result["robustness"][name] = robustness(name, truths[name], args.seed)
        print(f"{name} robustness: {json.dumps(result['robustness'][name])}", flush=True)
    result["latency_in_process"] = latency_in_process(truths["paper"], args.seed,
                                                      2000 if args.quick else 10000)
    print(f"in process: {json.dumps(result['latency_in_process'])}", flush=True)
    if not args.no_node:
        result["latency_node"] = latency_node(truths["paper"], args.seed, 100 if args.quick else 500)
        print(f"node: {json.dumps(result['latency_node'])}", flush=True)
    result["seconds"] = round(time.perf_counter() - started, 1)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {args.out} ({result['seconds']}s)")


if __name__ == "__main__":
    main()
