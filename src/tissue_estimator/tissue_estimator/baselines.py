"""The two reference estimators, ``naive`` (the paper's baseline) and ``oracle`` (the upper
bound): no inference of their own. No ROS, no torch.

Covariances (``Estimate.covariance``): ``oracle`` 0; ``naive`` sigma^2 at observed vertices and
the gaussian prior's variance elsewhere (it reads the ``gaussian`` model file for it).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from tissue_contract.grid import COLS, DTYPE, NUM_VERTICES, REFERENCE, ROWS
from tissue_contract.observation import Observation
from tissue_model.observation import NOISE_STD

from .belief import Belief
from .gaussian_prior import load_gaussian
from .interface import Estimate, NonFusing, Registration, Settings, check_indices, model_file


class NaiveEstimator(NonFusing):
    """Observed vertices where they were seen, every other vertex at the reference."""

    method = "naive"
    needs_true_mesh = False

    def __init__(self, prior_variance: np.ndarray, noise_std: float = NOISE_STD) -> None:
        self.prior_variance = np.asarray(prior_variance, dtype=np.float32).reshape(NUM_VERTICES, 3)
        self.noise_std = float(noise_std)

    def estimate_full(self, observation: Observation, true_mesh: np.ndarray | None = None,
                      prior: Belief | None = None) -> Estimate:
        idx = check_indices(observation)
        mesh = REFERENCE.reshape(NUM_VERTICES, 2).copy()
        mesh[idx] = observation.points
        cov = self.prior_variance.copy()
        cov[idx] = (self.noise_std**2, 0.0, self.noise_std**2)
        return Estimate(mesh.reshape(ROWS, COLS, 2), cov.reshape(ROWS, COLS, 3))


class OracleEstimator(NonFusing):
    """The true state: the upper bound every other estimator is compared with."""

    method = "oracle"
    needs_true_mesh = True

    def estimate_full(self, observation: Observation, true_mesh: np.ndarray | None = None,
                      prior: Belief | None = None) -> Estimate:
        if true_mesh is None:
            raise ValueError("the oracle estimator needs the true mesh")
        mesh = np.array(true_mesh, dtype=DTYPE, copy=True)
        if mesh.shape != (ROWS, COLS, 2):
            raise ValueError(f"true mesh must have shape ({ROWS}, {COLS}, 2), got {mesh.shape}")
        return Estimate(mesh, np.zeros((ROWS, COLS, 3), dtype=DTYPE))


def _naive(scenario: str, path: Path | None, settings: Settings) -> NaiveEstimator:
    gaussian = load_gaussian(model_file(path, "naive")).prior.belief()
    return NaiveEstimator(gaussian.vertex_covariances(), settings.noise_std)


def _oracle(scenario: str, path: Path | None, settings: Settings) -> OracleEstimator:
    return OracleEstimator()


NAIVE = Registration("naive", _naive, model_suffix="_gaussian", order=4)
ORACLE = Registration("oracle", _oracle, needs_true_mesh=True, order=5)
