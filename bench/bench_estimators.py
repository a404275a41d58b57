"""Estimator benchmarks: accuracy, calibration, robustness and latency; writes
bench/results/estimators.json.

    .venv/bin/python bench/bench_estimators.py            # full: 1,000 states per scenario
    .venv/bin/python bench/bench_estimators.py --quick    # 200 states, fewer timings

- Held-out data (a stream no training or fitting draws from): per scenario, ``--states``
  rollouts (``tissue_estimator.training.rollouts``): random initial states, then two planner pulls
  planned on the ``gaussian`` estimate and executed by the simulator's rule.
- Accuracy: per-vertex RMSE (sqrt of the mean over states and vertices of the squared Euclidean
  vertex error) of every method on the initial states' observations, on observations after one
  pull and after two pulls (every method from the scenario prior), and on the observation after
  the first pull fused with the first observation and the executed pull (methods that fuse). Next
  to it: the PCA-12 projection floor, the textbook PCA-MAP, and the gaussian with the full
  1800 x 1800 covariance of the same 20,000 prior states (the shipped model keeps rank 64).
- Calibration: the share of true vertices inside the 95% ellipse of their published covariance.
- Robustness: initial-state RMSE for 10..160 observed vertices (sigma 0.02) and for sigma
  0.005..0.05 (40 vertices); closed-form methods are told the true sigma, the learned ones were
  trained as their model file says.
- Latency: ``estimate_full`` in process (p50/p99, one BLAS thread as in the node), the fused
  step (propagation + conditioning), and through the node (a cloud published -> its estimate).
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

from estimator_timing import latency_fused, latency_in_process, latency_node
from tissue_contract.observation import Observation
from tissue_estimator.belief import observed_coordinates
from tissue_estimator.calibration import inside_ellipse
from tissue_estimator.gaussian_prior import load_gaussian
from tissue_estimator.pca_latent import LatentEstimator
from tissue_estimator.learned_mlp import load_model
from tissue_estimator.pca import MapSolver
from tissue_estimator.registry import METHODS, default_model_path, make_estimator
from tissue_estimator.training.gaussian_prior import STREAM_PRIOR
from tissue_estimator.training.learned_mlp import per_vertex_rmse
from tissue_estimator.training.rollouts import rollouts
from tissue_model.observation import NOISE_STD, NUM_OBSERVED, observe
from tissue_model.scenarios import SCENARIOS, get_scenario, sample_states

REPO = Path(__file__).resolve().parents[1]
BENCH_STREAM = 7001  # disjoint from every stream tissue-train draws from
OBSERVED_GRID = (10, 20, 40, 80, 160)
NOISE_GRID = (0.005, 0.01, 0.02, 0.05)


def _rng(*key: int) -> np.random.Generator:
    return np.random.default_rng([BENCH_STREAM, *key])


def available_methods() -> list[str]:
    """Every method whose shipped model files exist."""
    return [m for m in METHODS if m == "oracle" or default_model_path("paper", m).exists()]


def _evaluate(estimator, observations, truths, priors=None) -> dict:
    estimates = [estimator.estimate_full(o, t, None if priors is None else priors[k])
                 for k, (o, t) in enumerate(zip(observations, truths))]
    meshes = np.stack([e.mesh for e in estimates])
    inside = [inside_ellipse(e.mesh - t, e.covariance) for e, t in zip(estimates, truths)]
    return {"rmse": round(per_vertex_rmse(meshes, truths), 5),
            "coverage95": round(float(np.mean(inside)), 4) if estimator.method != "oracle" else None}


def _full_covariance_rmse(scenario: str, observations, truths) -> float:
    """Conditioning with the full sample covariance of the model's own prior states."""
    config = load_gaussian(default_model_path(scenario, "gaussian")).config
    rng = np.random.default_rng([STREAM_PRIOR, config["seed"]])
    states = sample_states(get_scenario(scenario), rng, config["prior_states"]).states
    flat = states.reshape(len(states), -1).astype(np.float64)
    mean, cov = flat.mean(0), np.cov(flat, rowvar=False)
    meshes = []
    for o in observations:
        obs = observed_coordinates(o.indices)
        s = cov[np.ix_(obs, obs)] + config["noise_std"] ** 2 * np.eye(obs.size)
        meshes.append(mean + cov[:, obs] @ np.linalg.solve(s, o.points.reshape(-1) - mean[obs]))
    return round(per_vertex_rmse(np.stack(meshes).reshape(truths.shape), truths), 5)


def accuracy(scenario: str, methods: list[str], count: int, seed: int) -> tuple[dict, object]:
    gaussian = make_estimator("gaussian", scenario)
    rolled = rollouts(get_scenario(scenario), _rng(seed, 1, len(scenario)), count,
                      lambda i, p: gaussian.estimate_full(Observation(i, p)).mesh)
    after2 = [observe(s, _rng(seed, 2, len(scenario), k)) for k, s in enumerate(rolled.states[2])]
    sets = {"initial": (rolled.observations[0], rolled.states[0]),
            "after_1_pull": (rolled.observations[1], rolled.states[1]),
            "after_2_pulls": (after2, rolled.states[2])}
    out: dict = {m: {} for m in methods}
    for m in methods:
        est = make_estimator(m, scenario)
        for name, (observations, truths) in sets.items():
            out[m][name] = _evaluate(est, observations, truths)
        if est.fuses:
            firsts = [est.estimate_full(o).belief for o in rolled.observations[0]]
            priors = [est.propagate(b, g, g + d)  # type: ignore[attr-defined]
                      for b, g, d in zip(firsts, rolled.grasp_points[0], rolled.displacements[0])]
            out[m]["after_1_pull_fused"] = _evaluate(est, rolled.observations[1], rolled.states[1],
                                                     priors)
        print(f"  {scenario} {m}: {json.dumps(out[m])}", flush=True)
    pca = load_model(default_model_path(scenario)).pca
    textbook = LatentEstimator("pca_map_textbook", MapSolver(pca, NOISE_STD, include_residual=False),
                               MapSolver(pca, NOISE_STD))
    reference = {
        "pca_map_textbook": {k: _evaluate(textbook, *v)["rmse"] for k, v in sets.items()},
        "projection_floor": {k: round(per_vertex_rmse(pca.reconstruct(pca.project(t)), t), 5)
                             for k, (_, t) in sets.items()},
        "gaussian_full_covariance_initial": _full_covariance_rmse(scenario, *sets["initial"]),
        "missed_grasps": [int(m.sum()) for m in rolled.missed],
    }
    return {"states": count, "methods": out, "reference": reference}, rolled


def robustness(scenario: str, methods: list[str], truths: np.ndarray, seed: int) -> dict:
    out: dict[str, dict] = {"num_observed": {}, "noise_std": {}}
    grid = [("num_observed", m, m, NOISE_STD) for m in OBSERVED_GRID] + \
           [("noise_std", s, NUM_OBSERVED, s) for s in NOISE_GRID]
    for k, (axis, value, count, sigma) in enumerate(grid):
        rng = _rng(seed, 100 + k)
        observations = [observe(s, rng, count, sigma) for s in truths]
        row = {}
        for m in methods:
            est = make_estimator(m, scenario, noise_std=sigma)
            meshes = np.stack([est.estimate(o, t) for o, t in zip(observations, truths)])
            row[m] = round(per_vertex_rmse(meshes, truths), 5)
        out[axis][str(value)] = row
    return out


def _machine() -> dict:
    cpu = next((line.split(":", 1)[1].strip() for line in
                Path("/proc/cpuinfo").read_text().splitlines() if line.startswith("model name")),
               platform.processor())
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
    count = args.states or (200 if args.quick else 1000)
    started = time.perf_counter()
    methods = available_methods()
    estimating = [m for m in methods if m != "oracle"]
    result: dict = {"machine": _machine(), "methods": methods,
                    "config": {"states": count, "seed": args.seed, "quick": args.quick,
                               "rmse": "sqrt(mean over states and vertices of squared "
                                       "Euclidean error)"},
                    "accuracy": {}, "robustness": {}}
    rolled_paper = None
    with threadpool_limits(1):
        for name in SCENARIOS:
            print(f"{name}: accuracy", flush=True)
            result["accuracy"][name], rolled = accuracy(name, methods, count, args.seed)
            rolled_paper = rolled if name == "paper" else rolled_paper
            grid_states = rolled.states[0][: min(count, 500)]
            result["robustness"][name] = robustness(name, estimating, grid_states, args.seed)
            print(f"{name} robustness: {json.dumps(result['robustness'][name])}", flush=True)
    assert rolled_paper is not None
    truths = rolled_paper.states[0]
    observations = rolled_paper.observations[0]
    repeats = 2000 if args.quick else 10000
    result["latency_in_process"] = latency_in_process(methods, observations, truths, repeats)
    print(f"in process: {json.dumps(result['latency_in_process'])}", flush=True)
    fusing = [m for m in methods if make_estimator(m, "paper").fuses]
    result["latency_fused"] = latency_fused(fusing, rolled_paper, repeats // 5)
    print(f"fused step: {json.dumps(result['latency_fused'])}", flush=True)
    if not args.no_node:
        result["latency_node"] = latency_node(methods, observations, truths,
                                              100 if args.quick else 500)
        print(f"node: {json.dumps(result['latency_node'])}", flush=True)
    result["seconds"] = round(time.perf_counter() - started, 1)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {args.out} ({result['seconds']}s)")


if __name__ == "__main__":
    main()
