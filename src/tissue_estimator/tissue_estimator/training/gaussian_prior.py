"""``tissue-train --model gaussian``: fit the ``gaussian`` model file (``gaussian_prior``) of a
scenario, seeded. Numpy (no torch); the planner for the rollouts.

1. Prior: mean and top-``rank`` covariance of ``prior_states`` (20,000) random initial states.
2. Process noise (``ProcessNoise``): ``noise_rollouts`` rollouts of two planner pulls chosen on
   the gaussian estimate and executed by the simulator's rule (``rollouts``); the error of the
   nominal prediction of each pull from the true pre-pull state, per coordinate, binned by
   reference distance to the grasp vertex, over the squared pull length.
3. Calibration: the one scale on every posterior covariance that puts 95% of the true vertices
   of ``calibration_states`` states (initial and post-pull, disjoint from the benchmarks' and
   the validation's) inside their 95% ellipse; 1.0 if the raw covariance is already within 1%.
"""
from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from tissue_contract.grid import NUM_VERTICES, REFERENCE
from tissue_model.observation import NOISE_STD, NUM_OBSERVED, observe_batch
from tissue_model.physics import NOMINAL_RELAXATION, LinearPulls
from tissue_model.scenarios import DEFAULT_SCENARIO, get_scenario, sample_states

from ..belief import ProcessNoise, condition
from ..calibration import calibration_scale, inside_ellipse
from ..gaussian_prior import DEFAULT_RANK, GaussianModel, GaussianPrior, fit_prior
from ..interface import Trainer
from .rollouts import rollouts

# Random streams, disjoint from tissue-train's learned-model streams (101..104) and the benches.
STREAM_PRIOR, STREAM_NOISE, STREAM_CALIBRATION = 201, 202, 203


@dataclass(frozen=True)
class GaussianConfig:
    scenario: str = DEFAULT_SCENARIO
    seed: int = 0
    prior_states: int = 20000
    rank: int = DEFAULT_RANK
    noise_std: float = NOISE_STD
    num_observed: int = NUM_OBSERVED
    noise_rollouts: int = 600
    noise_bins: int = 24
    calibration_states: int = 600


def measure_process_noise(prior: GaussianPrior, scenario_name: str, rng: np.random.Generator,
                          count: int, noise_std: float, num_observed: int,
                          bins: int) -> tuple[ProcessNoise, dict[str, Any]]:
    """Profile of the nominal model's pull error (see the module docstring)."""
    base = prior.belief()

    def estimate(indices: np.ndarray, points: np.ndarray) -> np.ndarray:
        return condition(base, indices, points, noise_std).mesh()

    rolled = rollouts(get_scenario(scenario_name), rng, count, estimate, 2, num_observed, noise_std)
    ref = REFERENCE.reshape(NUM_VERTICES, 2).astype(np.float64)
    edges = np.linspace(0.0, float(np.sqrt(2.0)) + 1e-9, bins + 1)
    sums, weights = np.zeros(bins), np.zeros(bins)
    for s, (g, d) in enumerate(zip(rolled.grasp_vertices, rolled.displacements)):
        for k in range(count):
            length2 = float(d[k] @ d[k])
            if length2 == 0.0:
                continue  # a no-op is exact
            before = rolled.states[s][k]
            predicted = LinearPulls(before, g[k:k + 1], NOMINAL_RELAXATION).states(d[k:k + 1])[0]
            err2 = ((rolled.states[s + 1][k].astype(np.float64) - predicted) ** 2).reshape(-1, 2)
            r = np.linalg.norm(ref - ref[g[k]], axis=1)
            which = np.clip(np.searchsorted(edges, r, side="right") - 1, 0, bins - 1)
            # Per coordinate: mean of the x and y squared errors, per unit squared length.
            np.add.at(sums, which, err2.mean(axis=1) / length2)
            np.add.at(weights, which, 1.0)
    profile = sums / np.maximum(weights, 1.0)
    missed = float(np.mean(np.concatenate(rolled.missed)))
    return ProcessNoise(bin_edges=edges, profile=profile), {"process_noise_missed_share": missed}


def fit_gaussian(config: GaussianConfig, log=print) -> GaussianModel:
    """Fit prior, process noise and calibration for one scenario (module docstring)."""
    start = time.perf_counter()
    scenario = get_scenario(config.scenario)
    rng = lambda stream: np.random.default_rng([stream, config.seed])  # noqa: E731
    states = sample_states(scenario, rng(STREAM_PRIOR), config.prior_states).states
    prior = fit_prior(states, config.rank)
    total = float(np.trace(np.cov(states.reshape(len(states), -1), rowvar=False)))
    kept = float((prior.factor**2).sum() / total)
    log(f"prior: {config.prior_states} states, rank {config.rank} keeps {100 * kept:.3f}% of the "
        f"variance ({time.perf_counter() - start:.0f}s)")
    noise, noise_info = measure_process_noise(prior, config.scenario, rng(STREAM_NOISE),
                                              config.noise_rollouts, config.noise_std,
                                              config.num_observed, config.noise_bins)
    log(f"process noise from {2 * config.noise_rollouts} pulls "
        f"({time.perf_counter() - start:.0f}s)")
    scale, coverage = _calibrate(prior, config, rng(STREAM_CALIBRATION))
    log(f"calibration: raw 95% coverage {100 * coverage:.1f}%, scale {scale:.3f} "
        f"({time.perf_counter() - start:.0f}s)")
    info = {"variance_kept": kept, "raw_coverage": coverage, **noise_info,
            "fit_seconds": round(time.perf_counter() - start, 1)}
    return GaussianModel(prior, noise, scale, asdict(config), info)


def _calibrate(prior: GaussianPrior, config: GaussianConfig,
               rng: np.random.Generator) -> tuple[float, float]:
    truths = sample_states(get_scenario(config.scenario), rng, config.calibration_states).states
    indices, points = observe_batch(truths, rng, config.num_observed, config.noise_std)
    base = prior.belief()
    errors, covs = [], []
    for truth, idx, pts in zip(truths, indices, points):
        post = condition(base, idx, pts, config.noise_std)
        errors.append(post.mesh() - truth)
        covs.append(post.vertex_covariances())
    errors_a, covs_a = np.stack(errors), np.stack(covs)
    coverage = float(inside_ellipse(errors_a, covs_a).mean())
    scale = 1.0 if abs(coverage - 0.95) <= 0.01 else calibration_scale(errors_a, covs_a)
    return scale, coverage


def _train(config: GaussianConfig, progress: bool, log: Callable[[str], None]) -> GaussianModel:
    from threadpoolctl import threadpool_limits

    with threadpool_limits(1):  # small BLAS calls: threads only contend on 2 cores
        return fit_gaussian(config, log=log)


TRAINER = Trainer(GaussianConfig, _train)
"""``tissue-train --model gaussian`` (no progress bar of its own)."""
