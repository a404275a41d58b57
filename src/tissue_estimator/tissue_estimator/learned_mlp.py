"""The learned estimator's input encoding, numpy inference and model file (no ROS, no torch).

Input encoding (permutation-invariant over the observed set, any number of observed vertices):

- a dense vertex block of 900 x 3 values: for each observed vertex ``k`` at noisy position
  ``p``, ``((p - mean_k) / input_scale, 1)``, the residual from the PCA mean and an "observed"
  flag, scattered at the vertex's index; zeros for unobserved vertices. The index is carried by
  *where* the values sit, so the first layer learns one weight column per (vertex, channel);
- (``map_feature``) the 12-d PCA-MAP latent of the same observation (``pca.MapSolver``) divided
  by the prior standard deviations.

A three-layer MLP (``input -> hidden -> hidden -> K``, ReLU) maps that to the whitened latent
``u``; with ``map_skip`` it predicts a correction added to the whitened MAP latent (its last
layer starts at zero, so an untrained model *is* PCA-MAP and training learns what the linear
Gaussian answer misses). The mesh is ``mean + (u * sqrt(variances)) @ components``.

At inference only M of the 900 vertex rows are non-zero, so the first layer is a gather of the
observed vertices' weight rows rather than a 2712-wide matmul: that is what keeps one estimate
well under a millisecond in numpy.

The model file is safetensors (loads without executing code): the MLP weights, the PCA basis
and the training config as JSON in the metadata.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from tissue_contract.grid import NUM_VERTICES

from .safetensors_file import read_model_file, write_model_file
from .pca import MapSolver, PCABasis

FORMAT = "tissue_estimator.learned/1"
CHANNELS = 3
"""Per-vertex input channels: dx, dy, observed flag."""
VERTEX_FEATURES = NUM_VERTICES * CHANNELS
LAYERS = ("mlp.0", "mlp.2", "mlp.4")
"""Parameter names of the three linear layers (torch ``nn.Sequential`` indices)."""
_PCA_KEYS = ("mean", "components", "variances", "residual_variance")


def input_scale(pca: PCABasis) -> float:
    """Typical coordinate spread about the mean: brings vertex residuals to O(1)."""
    total = float(pca.variances.astype(np.float64).sum() + pca.residual_variance.astype(np.float64).sum())
    return float(np.sqrt(total / pca.mean.size))


def num_inputs(num_components: int, map_feature: bool) -> int:
    return VERTEX_FEATURES + (num_components if map_feature else 0)


def encode_batch(pca: PCABasis, scale: float, indices: np.ndarray, points: np.ndarray,
                 map_latents: np.ndarray | None) -> np.ndarray:
    """Dense network inputs for B observations: (B, M), (B, M, 2), (B, K) | None -> (B, F)."""
    idx = np.asarray(indices, dtype=np.intp)
    b = idx.shape[0]
    rows = np.arange(b)[:, None]
    vertex = np.zeros((b, NUM_VERTICES, CHANNELS), dtype=np.float32)
    mean = pca.mean.reshape(NUM_VERTICES, 2)
    vertex[rows, idx, :2] = (np.asarray(points, dtype=np.float32) - mean[idx]) / np.float32(scale)
    vertex[rows, idx, 2] = 1.0
    parts = [vertex.reshape(b, VERTEX_FEATURES)]
    if map_latents is not None:
        parts.append((map_latents / np.sqrt(pca.variances)).astype(np.float32))
    return np.concatenate(parts, axis=1)


@dataclass(frozen=True)
class LearnedModel:
    """A trained model: PCA basis, MLP weights (torch Linear layout) and its config."""

    pca: PCABasis
    weights: dict[str, np.ndarray]
    """``mlp.{0,2,4}.{weight,bias}``, float32, weight shaped (out, in)."""
    config: dict[str, Any]
    """The training config; ``input_scale``, ``map_feature``, ``map_skip`` and ``noise_std``
    drive inference."""
    info: dict[str, Any]
    """What training measured (validation RMSE, time, PCA variance captured)."""

    def save(self, path: str | Path) -> None:
        tensors = {f"pca.{k}": np.ascontiguousarray(getattr(self.pca, k), dtype=np.float32)
                   for k in _PCA_KEYS}
        tensors.update({k: np.ascontiguousarray(v, dtype=np.float32) for k, v in self.weights.items()})
        metadata = {"format": FORMAT, "config": json.dumps(self.config, sort_keys=True),
                    "info": json.dumps(self.info, sort_keys=True),
                    "explained_ratio": repr(self.pca.explained_ratio)}
        write_model_file(path, tensors, metadata)


def load_model(path: str | Path) -> LearnedModel:
    """Read a model file; FileNotFoundError or ValueError naming the file if it is unusable."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"model file {path} does not exist")
    try:
        tensors, metadata = read_model_file(path, FORMAT)
        config = json.loads(metadata["config"])
        info = json.loads(metadata.get("info", "{}"))
        pca = PCABasis(**{k: tensors.pop(f"pca.{k}") for k in _PCA_KEYS},
                       explained_ratio=float(metadata["explained_ratio"]))
        weights = {f"{layer}.{kind}": tensors.pop(f"{layer}.{kind}")
                   for layer in LAYERS for kind in ("weight", "bias")}
        _check_shapes(pca, weights, config)
    except Exception as err:  # safetensors, JSON and key errors all mean "not a usable model"
        raise ValueError(f"model file {path} is corrupt or not a tissue_estimator model: "
                         f"{type(err).__name__}: {err}") from err
    return LearnedModel(pca=pca, weights=weights, config=config, info=info)


def _check_shapes(pca: PCABasis, weights: dict[str, np.ndarray], config: dict[str, Any]) -> None:
    k = pca.num_components
    d = pca.mean.size
    if pca.mean.shape != (2 * NUM_VERTICES,) or pca.components.shape != (k, d) \
            or pca.variances.shape != (k,) or pca.residual_variance.shape != (d,):
        raise ValueError("PCA tensors have inconsistent shapes")
    if config["map_skip"] and not config["map_feature"]:
        raise ValueError("map_skip needs map_feature")
    width = num_inputs(k, bool(config["map_feature"]))
    for layer in LAYERS:
        w, b = weights[f"{layer}.weight"], weights[f"{layer}.bias"]
        if w.ndim != 2 or w.shape[1] != width or b.shape != (w.shape[0],):
            raise ValueError(f"layer {layer} has shape {w.shape}, expected (*, {width})")
        width = w.shape[0]
    if width != k:
        raise ValueError(f"the MLP outputs {width} values for {k} PCA components")
    for name, value in [*weights.items(), ("pca.mean", pca.mean), ("pca.components", pca.components)]:
        if not np.isfinite(value).all():
            raise ValueError(f"tensor {name} has non-finite values")
    if not (pca.variances > 0).all():
        raise ValueError("PCA variances must be positive")


class LearnedInference:
    """Fast single-observation forward pass of a ``LearnedModel`` in numpy."""

    def __init__(self, model: LearnedModel) -> None:
        pca, w = model.pca, model.weights
        self.pca = pca
        self.scale = np.float32(model.config["input_scale"])
        self.map_solver = (MapSolver(pca, float(model.config["noise_std"]))
                           if model.config["map_feature"] else None)
        self.map_skip = bool(model.config["map_skip"])
        first = w["mlp.0.weight"]
        hidden = first.shape[0]
        # (vertex, channel, hidden): the first layer's columns grouped by vertex for the gather.
        self._first_vertex = np.ascontiguousarray(
            first[:, :VERTEX_FEATURES].T.reshape(NUM_VERTICES, CHANNELS, hidden))
        # The MAP-latent columns, with the whitening of that input folded in.
        self._first_latent = (np.ascontiguousarray((first[:, VERTEX_FEATURES:]
                                                    / np.sqrt(pca.variances)[None, :]).T)
                              if self.map_solver is not None else None)
        self._b0 = w["mlp.0.bias"]
        self._w1, self._b1 = np.ascontiguousarray(w["mlp.2.weight"].T), w["mlp.2.bias"]
        # Fold the un-whitening into the last layer: it outputs the latent z directly.
        std = np.sqrt(pca.variances)
        self._w2 = np.ascontiguousarray(w["mlp.4.weight"].T * std[None, :])
        self._b2 = w["mlp.4.bias"] * std
        self._mean = pca.mean.reshape(NUM_VERTICES, 2)

    def latent(self, indices: np.ndarray, points: np.ndarray) -> np.ndarray:
        """The predicted latent z (K,) of one observation: (M,), (M, 2)."""
        idx = np.asarray(indices, dtype=np.intp)
        features = np.empty((idx.size, CHANNELS), dtype=np.float32)
        features[:, :2] = (np.asarray(points, dtype=np.float32) - self._mean[idx]) / self.scale
        features[:, 2] = 1.0
        hidden = self._b0 + features.reshape(-1) @ self._first_vertex[idx].reshape(-1, self._b0.size)
        if self.map_solver is not None and self._first_latent is not None:
            map_latent = self.map_solver.latent(idx, points).astype(np.float32)
            hidden += map_latent @ self._first_latent
        else:
            map_latent = None
        hidden = np.maximum(hidden, 0.0, out=hidden)
        hidden = np.maximum(hidden @ self._w1 + self._b1, 0.0)
        latent = hidden @ self._w2 + self._b2
        return latent + map_latent if self.map_skip else latent
