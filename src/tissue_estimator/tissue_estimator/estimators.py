"""State estimators: observed vertex indices + noisy coordinates -> a full (30, 30, 2) mesh.

One interface (``Estimator``) for the four methods; no ROS here, so the node, the in-process
episode loop and the benchmarks call the same code.

- ``naive``: the paper's baseline, observed vertices at their noisy positions, all others at the
  undeformed reference.
- ``oracle``: the true mesh (needs it: ``needs_true_mesh``).
- ``pca_map``: the MAP latent under the PCA prior (see ``pca.MapSolver``), then inverse PCA.
- ``learned``: the paper's method, an MLP to the PCA latent (see ``model``).

``pca_map`` and ``learned`` read the PCA basis from the same model file, so both work in the
latent space the shipped model was trained in.
"""
from __future__ import annotations

from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np

from tissue_sim.grid import COLS, DTYPE, NUM_VERTICES, REFERENCE, ROWS
from tissue_sim.observation import NOISE_STD, Observation
from tissue_sim.scenarios import get_scenario

from .model import LearnedInference, load_model
from .pca import MapSolver

METHODS = ("learned", "naive", "pca_map", "oracle")
MODELS_DIR = Path(__file__).resolve().parent / "models"


@runtime_checkable
class Estimator(Protocol):
    method: str
    needs_true_mesh: bool

    def estimate(self, observation: Observation,
                 true_mesh: np.ndarray | None = None) -> np.ndarray:
        """The estimated mesh, (ROWS, COLS, 2) float32; deterministic in its inputs."""
        ...


def default_model_path(scenario: str) -> Path:
    """The model shipped in this package for ``scenario`` (one per state distribution)."""
    return MODELS_DIR / f"{get_scenario(scenario).name}.safetensors"


def _check_indices(observation: Observation) -> np.ndarray:
    idx = np.asarray(observation.indices, dtype=np.intp)
    if idx.size and (idx.min() < 0 or idx.max() >= NUM_VERTICES):
        raise ValueError(f"vertex indices must be in 0..{NUM_VERTICES - 1}")
    return idx


class NaiveEstimator:
    """Observed vertices where they were seen, every other vertex at the reference."""

    method = "naive"
    needs_true_mesh = False

    def estimate(self, observation: Observation, true_mesh: np.ndarray | None = None) -> np.ndarray:
        mesh = REFERENCE.reshape(NUM_VERTICES, 2).copy()
        mesh[_check_indices(observation)] = observation.points
        return mesh.reshape(ROWS, COLS, 2)


class OracleEstimator:
    """The true state: the upper bound every other estimator is compared with."""

    method = "oracle"
    needs_true_mesh = True

    def estimate(self, observation: Observation, true_mesh: np.ndarray | None = None) -> np.ndarray:
        if true_mesh is None:
            raise ValueError("the oracle estimator needs the true mesh")
        mesh = np.array(true_mesh, dtype=DTYPE, copy=True)
        if mesh.shape != (ROWS, COLS, 2):
            raise ValueError(f"true mesh must have shape ({ROWS}, {COLS}, 2), got {mesh.shape}")
        return mesh


class LatentEstimator:
    """Inverse PCA of a latent inferred from the observation: the MAP latent (``pca_map``) or
    the MLP's (``learned``, the paper's estimator)."""

    needs_true_mesh = False

    def __init__(self, method: str, latent_model: MapSolver | LearnedInference) -> None:
        self.method = method
        self.latent_model = latent_model

    def estimate(self, observation: Observation, true_mesh: np.ndarray | None = None) -> np.ndarray:
        z = self.latent_model.latent(_check_indices(observation), observation.points)
        return self.latent_model.pca.reconstruct(z)[0]


def make_estimator(method: str, scenario: str = "paper", model_path: str | Path | None = None,
                   noise_std: float = NOISE_STD) -> Estimator:
    """Build an estimator; ``model_path`` defaults to the shipped model for ``scenario``.

    ``noise_std`` is the observation noise ``pca_map`` assumes (the learned model was trained at
    the sigma in its config). A missing or corrupt model file raises FileNotFoundError or
    ValueError naming the file.
    """
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; known: {', '.join(METHODS)}")
    get_scenario(scenario)  # an unknown scenario is an error for every method
    if method == "naive":
        return NaiveEstimator()
    if method == "oracle":
        return OracleEstimator()
    model = load_model(model_path if model_path else default_model_path(scenario))
    if method == "pca_map":
        return LatentEstimator("pca_map", MapSolver(model.pca, noise_std))
    return LatentEstimator("learned", LearnedInference(model))
