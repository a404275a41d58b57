"""What an estimator returns, and the pieces the estimators share (no ROS, no torch).

Its own module so every estimator module (``estimators``, ``residual``) imports it downward.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tissue_contract.grid import NUM_VERTICES
from tissue_contract.observation import Observation

from .gaussian import Belief, propagate
from .gaussian_model import GaussianModel


@dataclass(frozen=True)
class Estimate:
    """One estimate: the mesh, each vertex's 2x2 covariance, and (fusing estimators) the
    posterior belief a later pull can be pushed through."""

    mesh: np.ndarray
    """(ROWS, COLS, 2) float32."""
    covariance: np.ndarray
    """(ROWS, COLS, 3) float32: (xx, xy, yy) per vertex."""
    belief: Belief | None = None
    modes: np.ndarray | None = None
    """(r, ROWS, COLS, 2) float32 or None: r coherent posterior modes, so
    ``mesh + sum_j eps_j modes[j]`` (``eps ~ N(0, I_r)``) samples the posterior (gaussian:
    ``Belief.covariances_and_modes``, scaled like ``covariance``). What ``mode{j}_x``,
    ``mode{j}_y`` carry on the wire; None for estimators without a joint posterior."""
    discounted: int = 0
    """Observed points a robust estimator discounted as inconsistent (``robust``)."""


def check_indices(observation: Observation) -> np.ndarray:
    """The observation's vertex indices as intp; ValueError for one outside the grid."""
    idx = np.asarray(observation.indices, dtype=np.intp)
    if idx.size and (idx.min() < 0 or idx.max() >= NUM_VERTICES):
        raise ValueError(f"vertex indices must be in 0..{NUM_VERTICES - 1}")
    return idx


def propagate_pull(belief: Belief, model: GaussianModel, grasp_point: np.ndarray,
                   release_point: np.ndarray) -> Belief:
    """``gaussian.propagate`` of a pull given as points, with the model's process noise."""
    grasp = np.asarray(grasp_point, dtype=np.float64)
    displacement = np.asarray(release_point, dtype=np.float64) - grasp
    if not displacement.any():
        return belief  # a no-op pull leaves the sheet, and so the belief, as it is
    mean = belief.posterior_mean().reshape(NUM_VERTICES, 2)
    vertex = int(np.argmin(((mean - grasp) ** 2).sum(axis=1)))
    return propagate(belief, vertex, displacement, model.process_noise)
