"""The ``gaussian`` estimator's model file: the scenario prior, the measured process noise of a
pull and the measured covariance calibration. Fitting it is ``tissue-train --model gaussian``.

1. Prior: mean and top-``rank`` covariance of ``prior_states`` (20,000) random initial states.
2. Process noise (``ProcessNoise``): ``noise_rollouts`` rollouts of two planner pulls chosen on
   the gaussian estimate and executed by the simulator's rule (``rollouts``); the error of the
   nominal prediction of each pull from the true pre-pull state, per coordinate, binned by
   reference distance to the grasp vertex, over the squared pull length.
3. Calibration: the one scale on every posterior covariance that puts 95% of the true vertices
   of ``calibration_states`` states (initial and post-pull, disjoint from the benchmarks' and
   the validation's) inside their 95% ellipse; 1.0 if the raw covariance is already within 1%.

Safetensors: tensors ``prior.mean``, ``prior.factor``, ``prior.residual``,
``process_noise.bin_edges``, ``process_noise.profile``; metadata ``format``, ``config`` and
``info`` (JSON), ``covariance_scale``.
"""
from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tissue_contract.grid import NUM_VERTICES, REFERENCE
from tissue_model.observation import observe_batch
from tissue_model.physics import NOMINAL_RELAXATION, LinearPulls
from tissue_model.scenarios import get_scenario, sample_states

from .model_file import read_model_file, write_model_file
from .gaussian import DEFAULT_RANK, GaussianPrior, ProcessNoise, condition, fit_prior
from .rollouts import rollouts

FORMAT = "tissue_estimator.gaussian/1"
CHI2_2DOF_95 = 5.991464547107979
"""95% quantile of chi-squared with 2 degrees of freedom: the 95% ellipse of a 2-d Gaussian."""
# Random streams, disjoint from tissue-train's learned-model streams (101..104) and the benches.
STREAM_PRIOR, STREAM_NOISE, STREAM_CALIBRATION = 201, 202, 203


@dataclass(frozen=True)
class GaussianConfig:
    scenario: str = "paper"
    seed: int = 0
    prior_states: int = 20000
    rank: int = DEFAULT_RANK
    noise_std: float = 0.02
    num_observed: int = 40
    noise_rollouts: int = 600
    noise_bins: int = 24
    calibration_states: int = 600


@dataclass(frozen=True)
class GaussianModel:
    prior: GaussianPrior
    process_noise: ProcessNoise
    covariance_scale: float
    config: dict[str, Any] = field(default_factory=dict)
    info: dict[str, Any] = field(default_factory=dict)

    def tensors(self) -> dict[str, np.ndarray]:
        """The model's arrays, float64, by their names in a model file (``TENSORS``)."""
        arrays = {"prior.mean": self.prior.mean, "prior.factor": self.prior.factor,
                  "prior.residual": self.prior.residual,
                  "process_noise.bin_edges": self.process_noise.bin_edges,
                  "process_noise.profile": self.process_noise.profile}
        return {k: np.ascontiguousarray(v, dtype=np.float64) for k, v in arrays.items()}

    def metadata(self) -> dict[str, str]:
        """The model's other fields as model-file metadata strings."""
        return {"config": json.dumps(self.config, sort_keys=True),
                "info": json.dumps(self.info, sort_keys=True),
                "covariance_scale": repr(float(self.covariance_scale))}

    def save(self, path: str | Path) -> None:
        write_model_file(path, self.tensors(), {"format": FORMAT, **self.metadata()})


TENSORS = ("prior.mean", "prior.factor", "prior.residual", "process_noise.bin_edges",
           "process_noise.profile")
"""The names of ``GaussianModel.tensors``; a residual_mlp file holds them prefixed."""


def gaussian_from_parts(tensors: dict[str, np.ndarray], metadata: dict[str, str]) -> GaussianModel:
    """The model of ``GaussianModel.tensors`` and ``.metadata`` (``info`` may be missing),
    checked; KeyError, ValueError (naming what is wrong) otherwise."""
    prior = GaussianPrior(mean=tensors["prior.mean"], factor=tensors["prior.factor"],
                          residual=tensors["prior.residual"])
    noise = ProcessNoise(bin_edges=tensors["process_noise.bin_edges"],
                         profile=tensors["process_noise.profile"])
    scale = float(metadata["covariance_scale"])
    dim = 2 * NUM_VERTICES
    if prior.mean.shape != (dim,) or prior.factor.ndim != 2 or prior.factor.shape[0] != dim \
            or prior.residual.shape != (dim,):
        raise ValueError("prior tensors have inconsistent shapes")
    if noise.bin_edges.shape != (noise.profile.size + 1,):
        raise ValueError("process noise tensors have inconsistent shapes")
    if not (np.isfinite(prior.factor).all() and (prior.residual > 0).all() and scale > 0):
        raise ValueError("non-finite factor, non-positive residual or scale")
    return GaussianModel(prior, noise, scale, json.loads(metadata["config"]),
                         json.loads(metadata.get("info", "{}")))


def load_gaussian(path: str | Path) -> GaussianModel:
    """Read a gaussian model file; FileNotFoundError or ValueError naming the file."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"model file {path} does not exist")
    try:
        tensors, metadata = read_model_file(path, FORMAT)
        model = gaussian_from_parts(tensors, metadata)
    except Exception as err:  # safetensors, JSON and key errors all mean "not a usable model"
        raise ValueError(f"model file {path} is corrupt or not a gaussian model: "
                         f"{type(err).__name__}: {err}") from err
    return model


def inside_ellipse(errors: np.ndarray, covariances: np.ndarray) -> np.ndarray:
    """Whether each 2-d error (..., 2) lies inside the 95% ellipse of its (..., 3) covariance
    given as (xx, xy, yy)."""
    xx, xy, yy = (covariances[..., i].astype(np.float64) for i in range(3))
    ex, ey = errors[..., 0].astype(np.float64), errors[..., 1].astype(np.float64)
    det = xx * yy - xy**2
    mahalanobis = (yy * ex**2 - 2 * xy * ex * ey + xx * ey**2) / np.maximum(det, 1e-300)
    return mahalanobis <= CHI2_2DOF_95


def calibration_scale(errors: np.ndarray, covariances: np.ndarray, share: float = 0.95) -> float:
    """The scale c with ``share`` of the errors inside the 95% ellipses of ``c * covariance``."""
    xx, xy, yy = (covariances[..., i].astype(np.float64) for i in range(3))
    ex, ey = errors[..., 0].astype(np.float64), errors[..., 1].astype(np.float64)
    det = np.maximum(xx * yy - xy**2, 1e-300)
    mahalanobis = (yy * ex**2 - 2 * xy * ex * ey + xx * ey**2) / det
    # Inside for c when mahalanobis / c <= chi2, so the c-quantile follows directly.
    return float(np.quantile(mahalanobis.ravel(), share) / CHI2_2DOF_95)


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
