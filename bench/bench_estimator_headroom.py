"""How far below the Gaussian posterior an estimator could go, and what two nonlinear
estimators get of it; writes bench/results/estimator_headroom.json.

    .venv/bin/python bench/bench_estimator_headroom.py            # 300 states per scenario
    .venv/bin/python bench/bench_estimator_headroom.py --quick    # 100 states, mixtures of 16

Every row is RMSE on the same held-out initial states (40 observed vertices, sigma 0.02), from
a stream no model file was fitted on:

- ``gaussian``: the shipped model (rank-64 empirical prior, the node's conditioning).
- ``known support``: a Gaussian fitted to 400 states drawn with the held-out state's own grasp
  vertices, pull count, alpha and steps, and fresh shifts and displacements, then conditioned.
  It is what an estimator that had recovered *where* the initial pulls grasped could reach:
  the state is nearly linear in the rest.
- ``mixture K``: a K-component Gaussian mixture prior (k-means in the prior's 64-d principal
  subspace, one mean and covariance per cluster plus its own residual variance), conditioned
  exactly: each component's posterior, weighted by its evidence. Its time per estimate is
  measured with one BLAS thread.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import numpy as np
from scipy.cluster.vq import kmeans2
from threadpoolctl import threadpool_limits

from tissue_estimator.belief import Belief, condition, observed_coordinates
from tissue_estimator.gaussian_prior import GaussianPrior, fit_prior, load_gaussian
from tissue_estimator.registry import default_model_path
from tissue_model.observation import NOISE_STD, observe_batch
from tissue_model.scenarios import (SCENARIOS, InitialDraws, draw_initial, get_scenario,
                                    sample_states, states_from_draws)

SUPPORT_SAMPLES = 400
SUPPORT_RANK = 16
"""A known support leaves 2 shift + 2 per pull (at most 5) = 12 free parameters."""
_STREAM_HELD_OUT, _STREAM_SUPPORT, _STREAM_MIXTURE = 301, 302, 303


def _rng(*key: int) -> np.random.Generator:
    return np.random.default_rng([*key])


def _with_own_support(draws: InitialDraws, k: int, fresh: InitialDraws) -> InitialDraws:
    """``fresh``'s shifts and displacements on state ``k``'s grasps, count and relaxation."""
    n = fresh.alpha.shape[0]
    active = np.arange(draws.grasps.shape[1]) < draws.num_pulls[k]
    return InitialDraws(alpha=np.full(n, draws.alpha[k]), steps=np.full(n, draws.steps[k]),
                        shift=fresh.shift, num_pulls=np.full(n, draws.num_pulls[k]),
                        grasps=np.broadcast_to(draws.grasps[k], fresh.grasps.shape).copy(),
                        displacements=fresh.displacements * active[None, :, None])


def _low_rank_prior(states: np.ndarray, rank: int) -> GaussianPrior:
    """``fit_prior`` for a few hundred states: a thin SVD instead of the 1800 x 1800 eigh."""
    flat = states.reshape(len(states), -1).astype(np.float64)
    mean = flat.mean(axis=0)
    _, singular, vt = np.linalg.svd((flat - mean) / np.sqrt(len(flat) - 1), full_matrices=False)
    factor = vt[:rank].T * singular[:rank]
    residual = np.maximum(flat.var(axis=0, ddof=1) - (factor**2).sum(axis=1), 0.0) + 1e-10
    return GaussianPrior(mean=mean, factor=factor, residual=residual)


def _log_evidence(belief: Belief, obs: np.ndarray, y: np.ndarray) -> float:
    """log N(y; observed mean, observed covariance + sigma^2), up to a constant."""
    rows = belief.factor[obs]
    cov = rows @ rows.T
    cov[np.diag_indices_from(cov)] += belief.noise[obs] + NOISE_STD**2
    chol = np.linalg.cholesky(cov)
    white = np.linalg.solve(chol, y - belief.offset[obs])
    return float(-0.5 * white @ white - np.log(np.diag(chol)).sum())


def fit_mixture(states: np.ndarray, components: int, seed: int) -> list[tuple[float, Belief]]:
    """k-means clusters of ``states`` in their 64-d principal subspace, each a Gaussian belief."""
    flat = states.reshape(len(states), -1).astype(np.float64)
    prior = fit_prior(states, 64)
    basis = prior.factor / np.linalg.norm(prior.factor, axis=0)
    coords = (flat - prior.mean) @ basis
    _, labels = kmeans2(coords, components, minit="++", seed=seed, iter=30)
    mixture = []
    for c in range(components):
        member = coords[labels == c]
        if len(member) < 2 * coords.shape[1]:  # too few states for a 64-d covariance
            continue
        cov = np.cov(member, rowvar=False) + 1e-8 * np.eye(coords.shape[1])
        residual = (flat[labels == c] - prior.mean - member @ basis.T).var(axis=0) + 1e-10
        belief = Belief(offset=prior.mean + basis @ member.mean(axis=0),
                        factor=basis @ np.linalg.cholesky(cov), z_mean=np.zeros(coords.shape[1]),
                        z_cov=np.eye(coords.shape[1]), noise=residual)
        mixture.append((len(member) / len(flat), belief))
    return mixture


def mixture_estimate(mixture: list[tuple[float, Belief]], indices: np.ndarray,
                     points: np.ndarray) -> np.ndarray:
    obs = observed_coordinates(indices)
    y = points.reshape(-1).astype(np.float64)
    log_w = np.array([np.log(w) + _log_evidence(b, obs, y) for w, b in mixture])
    weights = np.exp(log_w - log_w.max())
    weights /= weights.sum()
    means = np.array([condition(b, indices, points, NOISE_STD).posterior_mean() for _, b in mixture])
    return weights @ means


def _rmse(errors: list[float]) -> float:
    return float(np.sqrt(np.mean(errors)))


def run_scenario(name: str, count: int, components: list[int], mixture_states: int) -> dict:
    scenario = get_scenario(name)
    index = list(SCENARIOS).index(name)
    draws = draw_initial(scenario, _rng(_STREAM_HELD_OUT, index), count)
    truth = states_from_draws(scenario, draws)
    indices, points = observe_batch(truth, _rng(_STREAM_HELD_OUT, index, 1))
    flat_truth = truth.reshape(count, -1).astype(np.float64)
    prior = load_gaussian(default_model_path(name, "gaussian")).prior

    def sq_error(estimate: np.ndarray, k: int) -> float:
        return float(((estimate - flat_truth[k]) ** 2).sum() / (flat_truth.shape[1] // 2))

    gaussian, support = [], []
    for k in range(count):
        gaussian.append(sq_error(condition(prior.belief(), indices[k], points[k], NOISE_STD)
                                 .posterior_mean(), k))
        fresh = draw_initial(scenario, _rng(_STREAM_SUPPORT, index, k), SUPPORT_SAMPLES)
        local = _low_rank_prior(states_from_draws(scenario, _with_own_support(draws, k, fresh)),
                                SUPPORT_RANK)
        support.append(sq_error(condition(local.belief(), indices[k], points[k], NOISE_STD)
                                .posterior_mean(), k))
    rows = {"gaussian": {"rmse": _rmse(gaussian)},
            "known_support": {"rmse": _rmse(support)}}
    train = sample_states(scenario, _rng(_STREAM_MIXTURE, index), mixture_states).states
    for k_components in components:
        start = time.perf_counter()
        mixture = fit_mixture(train, k_components, seed=index)
        fit_s = time.perf_counter() - start
        errors, times = [], []
        for k in range(count):
            start = time.perf_counter()
            estimate = mixture_estimate(mixture, indices[k], points[k])
            times.append(time.perf_counter() - start)
            errors.append(sq_error(estimate, k))
        rows[f"mixture_{k_components}"] = {
            "rmse": _rmse(errors), "components_kept": len(mixture), "fit_s": fit_s,
            "ms_p50": 1e3 * float(np.percentile(times, 50)),
            "ms_p99": 1e3 * float(np.percentile(times, 99))}
    for row in rows.values():
        row["vs_gaussian"] = row["rmse"] / rows["gaussian"]["rmse"]
    return {"states": count, "mixture_states": mixture_states, "rows": rows}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="100 states, mixtures of 16")
    parser.add_argument("--states", type=int, default=300)
    parser.add_argument("--components", default="16,64", help="mixture sizes, comma-separated")
    parser.add_argument("--mixture-states", type=int, default=50_000)
    parser.add_argument("--out", type=Path, default=Path("bench/results/estimator_headroom.json"))
    args = parser.parse_args()
    count = 100 if args.quick else args.states
    components = [16] if args.quick else [int(c) for c in args.components.split(",")]
    results: dict = {"machine": {"cpus": os.cpu_count(), "platform": platform.platform(),
                                 "load": os.getloadavg()}, "scenarios": {}}
    with threadpool_limits(1):
        for name in SCENARIOS:
            result = run_scenario(name, count, components, args.mixture_states)
            results["scenarios"][name] = result
            for row, figures in result["rows"].items():
                extra = (f"  {figures['ms_p50']:.1f} ms p50" if "ms_p50" in figures else "")
                print(f"{name:12s} {row:14s} RMSE {figures['rmse']:.5f}  "
                      f"{figures['vs_gaussian']:.3f}x gaussian{extra}", flush=True)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
