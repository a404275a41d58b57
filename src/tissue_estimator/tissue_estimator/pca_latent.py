"""The estimators through the PCA-12 latent: ``pca_map`` (the MAP latent under the PCA prior,
``pca.MapSolver``) and ``learned`` (the paper's method: an MLP to the latent,
``learned_mlp``), then inverse PCA. Both read the learned model file (its PCA basis). No ROS,
no torch.

Covariance (``Estimate.covariance``): the PCA-12 posterior covariance of the same observation
(the paper's MLP has none of its own).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from tissue_contract.runtime.blas import single_blas_thread
from tissue_contract.observation import Observation

from .belief import Belief
from .interface import Estimate, NonFusing, Registration, Settings, check_indices, model_file
from .learned_mlp import LearnedInference, load_model
from .pca import MapSolver


class LatentEstimator(NonFusing):
    """Inverse PCA of a latent inferred from the observation: the MAP latent (``pca_map``) or
    the MLP's (``learned``, the paper's estimator). Covariance: the PCA-MAP posterior."""

    needs_true_mesh = False

    def __init__(self, method: str, latent_model: MapSolver | LearnedInference,
                 posterior: MapSolver) -> None:
        self.method = method
        self.latent_model = latent_model
        self.posterior = posterior

    @single_blas_thread
    def estimate_full(self, observation: Observation, true_mesh: np.ndarray | None = None,
                      prior: Belief | None = None) -> Estimate:
        idx = check_indices(observation)
        # Nothing seen (a blind step): the PCA prior's mean; the network never saw M = 0.
        z = (self.latent_model.latent(idx, observation.points) if idx.size
             else np.zeros(self.latent_model.pca.num_components))
        mesh = self.latent_model.pca.reconstruct(z)[0]
        return Estimate(mesh, self.posterior.vertex_covariances(idx))


def _pca_map(scenario: str, path: Path | None, settings: Settings) -> LatentEstimator:
    posterior = MapSolver(load_model(model_file(path, "pca_map")).pca, settings.noise_std)
    return LatentEstimator("pca_map", posterior, posterior)


def _learned(scenario: str, path: Path | None, settings: Settings) -> LatentEstimator:
    model = load_model(model_file(path, "learned"))
    return LatentEstimator("learned", LearnedInference(model),
                           MapSolver(model.pca, settings.noise_std))


LEARNED = Registration("learned", _learned, model_suffix="",
                       trainer="tissue_estimator.training.learned_mlp:TRAINER", order=2)
PCA_MAP = Registration("pca_map", _pca_map, model_suffix="", order=3)
