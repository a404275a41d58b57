"""The ``residual_mlp`` estimator: the ``gaussian`` posterior corrected in the full 1,800-d state
by a network over the observed set, with its own per-vertex uncertainty. Numpy only (no ROS,
no torch); training is ``training.residual_mlp``.

1. Base: the exact Gaussian posterior (``belief.condition``) of the observation under the
   scenario prior, or under a fused prior (a previous posterior pushed through a pull).
2. Inputs of the network (``encode_batch``):
   - a dense vertex block of 900 x 3 values, ``((p - prior_mean_k) / input_scale, 1)`` for each
     observed vertex ``k`` at noisy position ``p``, zeros elsewhere (as ``learned_mlp``); only its
     M non-zero rows are formed, and the first layer gathers their weight rows (training too);
   - the posterior mean in the prior's whitened principal coordinates,
     ``u = pinv(F) (posterior_mean - prior_mean)`` (64-d; the same basis for a fused posterior,
     whose own factor has been pushed through the pull);
   - ``log(noise_std / 0.02)`` and ``M / 40``, so one model serves other sensors.
3. A three-layer MLP (``input -> hidden -> hidden -> 1800 + 900``, ReLU). The first 1,800
   outputs times ``output_scale`` are the correction of the mean (zero on the pinned row); the
   last 900 are a log-scale ``s_v`` per vertex. The last layer starts at zero, so an untrained
   model *is* the gaussian posterior.
4. Covariance of vertex ``v``: ``covariance_scale * exp(s_v) * C_v`` with ``C_v`` the gaussian
   posterior's 2 x 2 marginal; ``s`` is trained with the Gaussian likelihood of the corrected
   error, ``covariance_scale`` measured afterwards so 95% of held-out true vertices fall inside
   their 95% ellipse.
5. The returned ``belief`` is the gaussian posterior with the correction added to its
   ``observed_correction``, so a pull pushes the corrected mean forward (fusion).

At inference only M of the 900 vertex rows are non-zero, so the first layer is a gather of the
observed vertices' weight rows (as ``learned_mlp.LearnedInference``).

Model file: safetensors with the MLP weights and a copy of the gaussian model's tensors (the
file is self-contained); metadata ``format``, ``config``, ``info`` and the gaussian model's.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from tissue_contract.grid import COLS, NUM_VERTICES, ROWS
from tissue_contract.runtime.blas import single_blas_thread
from tissue_contract.observation import Observation
from tissue_model.observation import NOISE_STD, NUM_OBSERVED

from .belief import STATE_DIM, Belief, propagate_pull
from .gaussian_prior import TENSORS as GAUSSIAN_TENSORS
from .gaussian_prior import GaussianModel, GaussianPrior, gaussian_from_parts
from .interface import (Estimate, Registration, Settings, check_indices, checked_settings,
                        model_file)
from .robust import Robustness, robust_condition
from .safetensors_file import read_model_file, write_model_file

FORMAT = "tissue_estimator.residual_mlp/1"
CHANNELS = 3
"""Per-vertex input channels: dx, dy (from the prior mean, over ``input_scale``), observed flag.
(Two more with the gaussian's misfit at the vertex, (p - posterior mean) / noise_std, made no
measurable difference: BENCHMARKS.md.)"""
VERTEX_FEATURES = NUM_VERTICES * CHANNELS
EXTRA_FEATURES = 2
"""log(noise_std / NOISE_STD), num_observed / NUM_OBSERVED."""
LAYERS = ("mlp.0", "mlp.2", "mlp.4")
GAUSSIAN = "gaussian."
"""The prefix of the gaussian model's tensors and metadata in a residual_mlp file."""


def movable_mask() -> np.ndarray:
    """(1800,) 1.0 for every coordinate but the pinned row's (which never moves)."""
    mask = np.ones(STATE_DIM, dtype=np.float32)
    mask[: 2 * COLS] = 0.0
    return mask


def input_scale(prior: GaussianPrior) -> float:
    """Typical coordinate spread about the prior mean: brings vertex offsets to O(1)."""
    total = float((prior.factor**2).sum() + prior.residual.sum())
    return float(np.sqrt(total / STATE_DIM))


def whitening(prior: GaussianPrior) -> np.ndarray:
    """(k, 1800) ``pinv(F)``: the whitened principal coordinates of a state's offset."""
    f = prior.factor.astype(np.float64)
    return np.linalg.solve(f.T @ f, f.T)


def num_inputs(rank: int) -> int:
    return VERTEX_FEATURES + rank + EXTRA_FEATURES


def extra_features(noise_std: float, num_observed: int) -> np.ndarray:
    return np.array([np.log(noise_std / NOISE_STD), num_observed / NUM_OBSERVED], np.float32)


def encode_batch(prior_mean: np.ndarray, scale: float, projection: np.ndarray,
                 indices: np.ndarray, points: np.ndarray, posterior_means: np.ndarray,
                 noise_std: float) -> tuple[np.ndarray, np.ndarray]:
    """Network inputs of B observations with M points each, (B, M), (B, M, 2), (B, 1800) ->
    the observed vertices' rows of the dense vertex block (B, M, 3) (they sit at ``indices``;
    every other row is zero) and the dense rest, latent and extras, (B, k + 2)."""
    idx = np.asarray(indices, dtype=np.intp)
    b, m = idx.shape
    mean = prior_mean.reshape(NUM_VERTICES, 2)
    vertex = np.ones((b, m, CHANNELS), dtype=np.float32)
    vertex[..., :2] = (np.asarray(points, np.float64) - mean[idx]) / scale
    latent = (np.asarray(posterior_means, np.float64) - prior_mean) @ projection.T
    extra = np.broadcast_to(extra_features(noise_std, m), (b, EXTRA_FEATURES))
    return vertex, np.concatenate([latent.astype(np.float32), extra], axis=1)


@dataclass(frozen=True)
class ResidualModel:
    """A trained model: its gaussian model, the MLP weights (torch Linear layout), its config
    (``input_scale``, ``output_scale``, ``covariance_scale``, ``correct_fused`` drive
    inference) and what training measured (``info``)."""

    gaussian: GaussianModel
    weights: dict[str, np.ndarray]
    config: dict[str, Any]
    info: dict[str, Any] = field(default_factory=dict)

    def save(self, path: str | Path) -> None:
        # The gaussian model's own fields, prefixed "gaussian.".
        tensors = {f"{GAUSSIAN}{k}": v for k, v in self.gaussian.tensors().items()}
        tensors.update({k: np.ascontiguousarray(v, dtype=np.float32)
                        for k, v in self.weights.items()})
        metadata = {"format": FORMAT, "config": json.dumps(self.config, sort_keys=True),
                    "info": json.dumps(self.info, sort_keys=True),
                    **{f"{GAUSSIAN}{k}": v for k, v in self.gaussian.metadata().items()}}
        write_model_file(path, tensors, metadata)


def load_residual(path: str | Path) -> ResidualModel:
    """Read a model file; FileNotFoundError or ValueError naming the file if it is unusable."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"model file {path} does not exist")
    try:
        tensors, metadata = read_model_file(path, FORMAT)
        gaussian = gaussian_from_parts(
            {k: tensors.pop(f"{GAUSSIAN}{k}") for k in GAUSSIAN_TENSORS},
            {k.removeprefix(GAUSSIAN): v for k, v in metadata.items() if k.startswith(GAUSSIAN)})
        weights = {f"{layer}.{kind}": tensors.pop(f"{layer}.{kind}")
                   for layer in LAYERS for kind in ("weight", "bias")}
        config = json.loads(metadata["config"])
        _check(gaussian, weights, config)
        model = ResidualModel(gaussian, weights, config, json.loads(metadata.get("info", "{}")))
    except Exception as err:  # safetensors, JSON and key errors all mean "not a usable model"
        raise ValueError(f"model file {path} is corrupt or not a residual_mlp model: "
                         f"{type(err).__name__}: {err}") from err
    return model


def _check(gaussian: GaussianModel, weights: dict[str, np.ndarray], config: dict[str, Any]) -> None:
    """The MLP's layers and scales (``gaussian_from_parts`` checked the gaussian model)."""
    width = num_inputs(gaussian.prior.rank)
    for layer in LAYERS:
        w, b = weights[f"{layer}.weight"], weights[f"{layer}.bias"]
        if w.ndim != 2 or w.shape[1] != width or b.shape != (w.shape[0],):
            raise ValueError(f"layer {layer} has shape {w.shape}, expected (*, {width})")
        if not (np.isfinite(w).all() and np.isfinite(b).all()):
            raise ValueError(f"layer {layer} has non-finite values")
        width = w.shape[0]
    if width != STATE_DIM + NUM_VERTICES:
        raise ValueError(f"the MLP outputs {width} values, expected {STATE_DIM + NUM_VERTICES}")
    for key in ("input_scale", "output_scale", "covariance_scale"):
        if not float(config[key]) > 0:
            raise ValueError(f"config {key} must be > 0")


class ResidualInference:
    """Single-observation forward pass in numpy: (correction (1800,), log-scale (900,))."""

    def __init__(self, model: ResidualModel) -> None:
        w, prior = model.weights, model.gaussian.prior
        k = prior.rank
        self.scale = float(model.config["input_scale"])
        self.prior_mean = prior.mean.astype(np.float64)
        self._mean_v = self.prior_mean.reshape(NUM_VERTICES, 2)
        first = w["mlp.0.weight"]
        hidden = first.shape[0]
        self._first_vertex = np.ascontiguousarray(
            first[:, :VERTEX_FEATURES].T.reshape(NUM_VERTICES, CHANNELS, hidden))
        self._projection = whitening(prior)  # (k, 1800) float64, as in training
        self._first_latent = np.ascontiguousarray(first[:, VERTEX_FEATURES:VERTEX_FEATURES + k].T)
        self._first_extra = np.ascontiguousarray(first[:, VERTEX_FEATURES + k:].T)
        self._b0 = w["mlp.0.bias"]
        self._w1, self._b1 = np.ascontiguousarray(w["mlp.2.weight"].T), w["mlp.2.bias"]
        last, bias = w["mlp.4.weight"], w["mlp.4.bias"]
        out_scale = np.float32(model.config["output_scale"]) * movable_mask()
        self._w2 = np.ascontiguousarray(
            np.concatenate([last[:STATE_DIM] * out_scale[:, None], last[STATE_DIM:]]).T)
        self._b2 = np.concatenate([bias[:STATE_DIM] * out_scale, bias[STATE_DIM:]])

    def __call__(self, indices: np.ndarray, points: np.ndarray, posterior_mean: np.ndarray,
                 noise_std: float) -> tuple[np.ndarray, np.ndarray]:
        idx = np.asarray(indices, dtype=np.intp)
        p = np.asarray(points, np.float64)
        mean = np.asarray(posterior_mean, np.float64)
        features = np.empty((idx.size, CHANNELS), dtype=np.float32)
        features[:, :2] = (p - self._mean_v[idx]) / self.scale
        features[:, 2] = 1.0
        latent = self._projection @ (mean - self.prior_mean)
        hidden = (self._b0 + features.reshape(-1) @ self._first_vertex[idx].reshape(-1, self._b0.size)
                  + latent.astype(np.float32) @ self._first_latent
                  + extra_features(noise_std, idx.size) @ self._first_extra)
        hidden = np.maximum(hidden, 0.0, out=hidden)
        hidden = np.maximum(hidden @ self._w1 + self._b1, 0.0)
        out = hidden @ self._w2 + self._b2
        return out[:STATE_DIM].astype(np.float64), out[STATE_DIM:]


class ResidualEstimator:
    """``residual_mlp``: the gaussian posterior, corrected by the network, with its own
    per-vertex covariance; fuses pulls like ``gaussian``. On a fused prior the correction and
    head are applied only if the model's ``correct_fused`` says so (measured at training);
    otherwise the fused gaussian posterior is returned with the gaussian's calibration. With
    ``robustness`` the points its screen discounts are left out of the conditioning and of the
    network's input alike. With no points (a blind step) the answer is the prior itself (the
    network never saw M = 0), with the gaussian's calibration."""

    method = "residual_mlp"
    needs_true_mesh = False
    fuses = True

    def __init__(self, model: ResidualModel, noise_std: float = NOISE_STD,
                 posterior_modes: int = 0, robustness: Robustness | None = None) -> None:
        self.noise_std, self.posterior_modes = checked_settings(noise_std, posterior_modes,
                                                                model.gaussian.prior.rank)
        self.model = model
        self.robustness = robustness
        self.network = ResidualInference(model)
        self.correct_fused = bool(model.config.get("correct_fused", True))
        self._cov_scale = np.float32(model.config["covariance_scale"])
        self._prior = model.gaussian.prior.belief()

    @single_blas_thread
    def posterior(self, observation: Observation,
                  prior: Belief | None = None) -> tuple[Belief, np.ndarray, int]:
        """The corrected belief, the (ROWS, COLS, 1) scale of its vertex covariances and how
        many points the screen discounted."""
        idx = check_indices(observation)
        belief, kept, discounted = robust_condition(
            self._prior if prior is None else prior, idx, observation.points, self.noise_std,
            self.robustness)
        if (prior is not None and not self.correct_fused) or not kept.any():
            return belief, np.full((ROWS, COLS, 1), self.model.gaussian.covariance_scale,
                                   np.float32), discounted
        delta, log_scale = self.network(idx[kept], observation.points[kept],
                                        belief.posterior_mean(), self.noise_std)
        base = belief.observed_correction
        belief = replace(belief, observed_correction=delta if base is None else base + delta)
        scale = self._cov_scale * np.exp(np.clip(log_scale, -8.0, 8.0))  # as in training
        return belief, scale.reshape(ROWS, COLS, 1).astype(np.float32), discounted

    @single_blas_thread
    def estimate_full(self, observation: Observation, true_mesh: np.ndarray | None = None,
                      prior: Belief | None = None) -> Estimate:
        belief, scale, discounted = self.posterior(observation, prior)
        if not self.posterior_modes:
            return Estimate(belief.mesh(), belief.vertex_covariances() * scale, belief,
                            discounted=discounted)
        cov, modes = belief.covariances_and_modes(self.posterior_modes)
        modes *= np.sqrt(scale)[None]  # per vertex: the modes' marginals follow the covariance
        return Estimate(belief.mesh(), cov * scale, belief, modes, discounted)

    @single_blas_thread
    def estimate(self, observation: Observation, true_mesh: np.ndarray | None = None) -> np.ndarray:
        return self.posterior(observation)[0].mesh()

    @single_blas_thread
    def propagate(self, belief: Belief, grasp_point: np.ndarray,
                  release_point: np.ndarray) -> Belief:
        """The belief after an executed pull (see ``gaussian.GaussianEstimator.propagate``)."""
        return propagate_pull(belief, self.model.gaussian.process_noise, grasp_point,
                              release_point)


def _residual_mlp(scenario: str, path: Path | None, settings: Settings) -> ResidualEstimator:
    return ResidualEstimator(load_residual(model_file(path, "residual_mlp")), settings.noise_std,
                             settings.posterior_modes, settings.robustness)


REGISTRATION = Registration("residual_mlp", _residual_mlp, fuses=True,
                            model_suffix="_residual_mlp",
                            trainer="tissue_estimator.training.residual_mlp:TRAINER", order=0)
