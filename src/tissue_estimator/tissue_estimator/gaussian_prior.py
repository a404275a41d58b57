"""The scenario's Gaussian prior (``GaussianPrior``, fitted by ``fit_prior``) and the ``gaussian``
model file around it (``GaussianModel``): the prior, the measured process noise of a pull and
the measured covariance calibration. Fitting the whole model is ``tissue-train --model gaussian``
(``training.gaussian_prior``). Plain numpy, no ROS, no torch.

Safetensors: tensors ``prior.mean``, ``prior.factor``, ``prior.residual``,
``process_noise.bin_edges``, ``process_noise.profile``; metadata ``format``, ``config`` and
``info`` (JSON), ``covariance_scale``.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tissue_contract.grid import NUM_VERTICES

from .belief import STATE_DIM, VARIANCE_FLOOR, Belief, ProcessNoise
from .safetensors_file import read_model_file, write_model_file

FORMAT = "tissue_estimator.gaussian/1"
DEFAULT_RANK = 64


@dataclass(frozen=True)
class GaussianPrior:
    """The scenario's empirical Gaussian prior, low-rank plus diagonal (float64)."""

    mean: np.ndarray
    """(1800,) mean state, vertex-major (x0, y0, x1, y1, ...)."""
    factor: np.ndarray
    """(1800, k): covariance = factor @ factor.T + diag(residual)."""
    residual: np.ndarray
    """(1800,) variance the k directions miss, per coordinate."""

    @property
    def rank(self) -> int:
        return int(self.factor.shape[1])

    def belief(self) -> Belief:
        k = self.rank
        return Belief(offset=self.mean.copy(), factor=self.factor.copy(), z_mean=np.zeros(k),
                      z_cov=np.eye(k), noise=self.residual.copy())

    def covariance(self) -> np.ndarray:
        """The full (1800, 1800) covariance (for tests and benchmarks)."""
        return self.factor @ self.factor.T + np.diag(self.residual)


def fit_prior(states: np.ndarray, rank: int = DEFAULT_RANK) -> GaussianPrior:
    """Mean and top-``rank`` covariance of states (N, ROWS, COLS, 2), in float64."""
    flat = np.asarray(states, dtype=np.float64).reshape(-1, STATE_DIM)
    if not 1 <= rank <= min(flat.shape):
        raise ValueError(f"rank must be in 1..{min(flat.shape)}, got {rank}")
    mean = flat.mean(axis=0)
    cov = np.cov(flat, rowvar=False)
    eig, vec = np.linalg.eigh(cov)
    eig, vec = eig[::-1][:rank], vec[:, ::-1][:, :rank]
    # Eigenvector signs are arbitrary; fix them (largest-magnitude entry positive) so refits agree.
    vec = vec * np.sign(vec[np.abs(vec).argmax(axis=0), np.arange(rank)])
    factor = vec * np.sqrt(np.maximum(eig, 0.0))
    residual = np.maximum(np.diag(cov) - (factor**2).sum(axis=1), 0.0) + VARIANCE_FLOOR
    return GaussianPrior(mean=mean, factor=factor, residual=residual)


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
