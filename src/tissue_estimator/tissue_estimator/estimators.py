"""State estimators: observed vertex indices + noisy coordinates -> a full (30, 30, 2) mesh and
each vertex's 2x2 covariance.

One interface (``Estimator``) for every method; no ROS here, so the node, the in-process episode
loop and the benchmarks call the same code.

- ``naive``: the paper's baseline, observed vertices at their noisy positions, all others at the
  undeformed reference.
- ``oracle``: the true mesh (needs it: ``needs_true_mesh``).
- ``pca_map``: the MAP latent under the PCA-12 prior (see ``pca.MapSolver``), then inverse PCA.
- ``learned``: the paper's method, an MLP to the PCA-12 latent (see ``model``).
- ``gaussian``: the exact posterior under the scenario's empirical Gaussian prior of the full
  state (``gaussian``), with fusion across pulls.
- ``residual_mlp``: the ``gaussian`` posterior corrected in the full state space by a network
  over the observed set, with its own uncertainty (``residual``).

Covariances (``Estimate.covariance``, what goes on the wire): ``oracle`` 0; ``naive`` sigma^2 at
observed vertices and the prior variance elsewhere; ``pca_map`` and ``learned`` the PCA-12
posterior covariance of the same observation (the paper's MLP has none of its own);
``gaussian`` its posterior, calibrated; ``residual_mlp`` its own head.

Fusion: estimators with ``fuses`` accept a ``prior`` belief in ``estimate_full`` and can push a
posterior through an executed pull (``propagate``); ``fusion.FusionTracker`` decides when.
"""
from __future__ import annotations

from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np

from tissue_contract.grid import COLS, DTYPE, NUM_VERTICES, REFERENCE, ROWS
from tissue_contract.kernels import single_blas_thread
from tissue_contract.observation import Observation
from tissue_model.observation import NOISE_STD
from tissue_model.scenarios import get_scenario

from .estimate import Estimate, check_indices, propagate_pull
from .gaussian import Belief
from .gaussian_model import GaussianModel, load_gaussian
from .model import LearnedInference, load_model
from .pca import MapSolver
from .robust import Robustness, robust_condition

METHODS = ("residual_mlp", "gaussian", "learned", "pca_map", "naive", "oracle")
"""Every estimator; the first is the node's default."""
DEFAULT_ROBUST = True
"""The estimator node's ``robust`` default: gaussian and residual_mlp discount inconsistent
points (``robust.Robustness``, the leave-one-out gate)."""
DEFAULT_POSTERIOR_MODES = 8
"""Posterior modes the gaussian estimator hands over by default (the node's ``posterior_modes``)."""
MODELS_DIR = Path(__file__).resolve().parent / "models"
MODEL_SUFFIX = {"learned": "", "pca_map": "", "gaussian": "_gaussian", "naive": "_gaussian",
                "residual_mlp": "_residual_mlp"}
"""Which shipped file a method reads: ``models/<scenario><suffix>.safetensors``."""


@runtime_checkable
class Estimator(Protocol):
    method: str
    needs_true_mesh: bool
    fuses: bool

    def estimate_full(self, observation: Observation, true_mesh: np.ndarray | None = None,
                      prior: Belief | None = None) -> Estimate:
        """Mesh and covariances; deterministic in its inputs. ``prior`` (fusing estimators
        only): the belief to condition instead of the scenario prior."""
        ...

    def estimate(self, observation: Observation,
                 true_mesh: np.ndarray | None = None) -> np.ndarray:
        """Just the mesh, from the scenario prior, (ROWS, COLS, 2) float32."""
        ...


def default_model_path(scenario: str, method: str = "learned") -> Path:
    """The model shipped in this package for ``scenario`` and ``method``."""
    return MODELS_DIR / f"{get_scenario(scenario).name}{MODEL_SUFFIX[method]}.safetensors"


class _MeshOnly:
    """``estimate`` in terms of ``estimate_full``."""

    fuses = False

    def estimate_full(self, observation: Observation, true_mesh: np.ndarray | None = None,
                      prior: Belief | None = None) -> Estimate:
        raise NotImplementedError

    def estimate(self, observation: Observation, true_mesh: np.ndarray | None = None) -> np.ndarray:
        return self.estimate_full(observation, true_mesh).mesh


class NaiveEstimator(_MeshOnly):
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


class OracleEstimator(_MeshOnly):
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


class LatentEstimator(_MeshOnly):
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


class GaussianEstimator:
    """The exact posterior under the scenario's Gaussian prior (``gaussian``), fusing pulls."""

    method = "gaussian"
    needs_true_mesh = False
    fuses = True

    def __init__(self, model: GaussianModel, noise_std: float = NOISE_STD,
                 posterior_modes: int = DEFAULT_POSTERIOR_MODES,
                 robustness: Robustness | None = None) -> None:
        if not noise_std > 0:
            raise ValueError(f"noise_std must be > 0, got {noise_std}")
        if not 0 <= posterior_modes <= model.prior.rank:
            raise ValueError(f"posterior_modes must be in 0..{model.prior.rank}, "
                             f"got {posterior_modes}")
        self.model = model
        self.noise_std = float(noise_std)
        self.posterior_modes = int(posterior_modes)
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
        return propagate_pull(belief, self.model, grasp_point, release_point)


def make_estimator(method: str, scenario: str = "paper", model_path: str | Path | None = None,
                   noise_std: float = NOISE_STD,
                   posterior_modes: int = DEFAULT_POSTERIOR_MODES,
                   robust: bool | Robustness = DEFAULT_ROBUST) -> Estimator:
    """Build an estimator; ``model_path`` defaults to the shipped model of ``scenario`` and
    ``method`` (``default_model_path``).

    ``noise_std`` is the observation noise the closed-form methods assume (the learned models
    were trained at the sigma in their config). ``posterior_modes``: how many coherent
    posterior modes (``Estimate.modes``) the gaussian estimator hands over (0 = none).
    ``robust`` (gaussian, residual_mlp): discount inconsistent points with the default screen
    (True), a given ``Robustness``, or condition on every point (False). A missing or corrupt
    model file raises FileNotFoundError or ValueError naming the file.
    """
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; known: {', '.join(METHODS)}")
    get_scenario(scenario)  # an unknown scenario is an error for every method
    if method == "oracle":
        return OracleEstimator()
    path = model_path if model_path else default_model_path(scenario, method)
    if method == "naive":
        gaussian = load_gaussian(path).prior.belief()
        return NaiveEstimator(gaussian.vertex_covariances(), noise_std)
    robustness = (Robustness() if robust is True else robust) or None
    if method == "gaussian":
        return GaussianEstimator(load_gaussian(path), noise_std, posterior_modes, robustness)
    if method == "residual_mlp":
        from .residual import ResidualEstimator, load_residual

        return ResidualEstimator(load_residual(path), noise_std, posterior_modes, robustness)
    model = load_model(path)
    posterior = MapSolver(model.pca, noise_std)
    if method == "pca_map":
        return LatentEstimator("pca_map", posterior, posterior)
    return LatentEstimator("learned", LearnedInference(model), posterior)
