"""The ``gaussian`` estimator: the exact posterior under the scenario's empirical Gaussian prior
of the full state (``gaussian_prior``, conditioned with ``belief``; ``robust`` discounts the
points the others contradict), fusing pulls. No ROS, no torch.

Covariance (``Estimate.covariance``): its posterior marginals times the model's calibration.
Fusion: ``estimate_full`` takes a ``prior`` belief, ``propagate`` pushes a posterior through an
executed pull; ``fusion.BeliefFilter`` decides when.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from tissue_contract.runtime.blas import single_blas_thread
from tissue_contract.observation import Observation
from tissue_model.observation import NOISE_STD

from .belief import Belief, propagate_pull
from .gaussian_prior import GaussianModel, load_gaussian
from .interface import (DEFAULT_POSTERIOR_MODES, Estimate, Registration, Settings, check_indices,
                        checked_settings, model_file)
from .robust import Robustness, robust_condition

class GaussianEstimator:
    """The exact posterior under the scenario's Gaussian prior (``gaussian``), fusing pulls."""

    method = "gaussian"
    needs_true_mesh = False
    fuses = True

    def __init__(self, model: GaussianModel, noise_std: float = NOISE_STD,
                 posterior_modes: int = DEFAULT_POSTERIOR_MODES,
                 robustness: Robustness | None = None) -> None:
        self.noise_std, self.posterior_modes = checked_settings(noise_std, posterior_modes,
                                                                model.prior.rank)
        self.model = model
        self.robustness = robustness
        """The screen that discounts inconsistent points; None: every point is conditioned on."""
        self._prior = model.prior.belief()

    @single_blas_thread
    def screened_posterior(self, observation: Observation,
                           prior: Belief | None = None) -> tuple[Belief, int]:
        """The posterior and how many points the screen discounted."""
        belief, _, discounted = robust_condition(
            self._prior if prior is None else prior, check_indices(observation),
            observation.points, self.noise_std, self.robustness)
        return belief, discounted

    @single_blas_thread
    def posterior(self, observation: Observation, prior: Belief | None = None) -> Belief:
        return self.screened_posterior(observation, prior)[0]

    @single_blas_thread
    def estimate_full(self, observation: Observation, true_mesh: np.ndarray | None = None,
                      prior: Belief | None = None) -> Estimate:
        belief, discounted = self.screened_posterior(observation, prior)
        cov, modes = belief.covariances_and_modes(self.posterior_modes)
        scale = np.float32(self.model.covariance_scale)
        if modes is not None:
            modes *= np.sqrt(scale)
        return Estimate(belief.mesh(), cov * scale, belief, modes, discounted)

    @single_blas_thread
    def estimate(self, observation: Observation, true_mesh: np.ndarray | None = None) -> np.ndarray:
        return self.posterior(observation).mesh()

    @single_blas_thread
    def propagate(self, belief: Belief, grasp_point: np.ndarray,
                  release_point: np.ndarray) -> Belief:
        """The belief after an executed pull: the grasp vertex is the one of the belief's mean
        nearest the grasp point (the planner's, when it planned on this estimate)."""
        return propagate_pull(belief, self.model.process_noise, grasp_point, release_point)


def _gaussian(scenario: str, path: Path | None, settings: Settings) -> GaussianEstimator:
    return GaussianEstimator(load_gaussian(model_file(path, "gaussian")), settings.noise_std,
                             settings.posterior_modes, settings.robustness)


REGISTRATION = Registration("gaussian", _gaussian, fuses=True, model_suffix="_gaussian",
                            trainer="tissue_estimator.training.gaussian_prior:TRAINER", order=1)
