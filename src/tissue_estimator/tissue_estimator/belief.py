"""Gaussian beliefs over the full 1,800-d sheet state: conditioning on observations (one, or a
batch of them) and pushing through pulls. Plain numpy, no ROS, no torch; the scenario prior a
belief starts from is ``gaussian_prior``.

The scenario prior is the empirical Gaussian of generated states, stored low-rank plus diagonal:
``x ~ N(mean, F F^T + diag(residual))`` with ``F`` (1800, k) the top-k principal directions scaled
by their standard deviations. The states are nearly low-rank: k = 64 keeps 99.2% (``paper``) and
99.9% (``beyond_edge``) of the variance, and conditioning with it is within 0.3% RMSE of the
full 1800 x 1800 covariance (BENCHMARKS.md), which is what makes fusion across steps cheap.

A ``Belief`` is ``x = offset + factor @ z + e`` with ``z ~ N(z_mean, z_cov)`` (k-d) and an
independent per-coordinate ``e ~ N(0, diag(noise))``. Everything an estimator needs follows:

- ``condition``: the exact Gaussian posterior given observed vertices with noise sigma (a k x k
  update in the latent, the residual ``e`` of the observed coordinates counted as extra
  observation noise). For the prior belief this equals brute-force conditioning of
  ``N(mean, F F^T + diag(residual))`` except for the posterior of ``e`` at the observed vertices,
  which ``posterior_mean``/``vertex_covariances`` add back, so the output is exact.
  ``condition_batch`` is the same for many observations (training's batches), so training sees
  the estimators' own numbers.
- ``propagate``: a pull under the nominal relaxation is affine in the state
  (``x' = REF + R_g (x - REF) + d * R_g(w_g)``, ``R_g`` the relaxation that holds g's patch), so
  the offset and every column of the factor go through ``R_g`` exactly, the latent posterior is
  unchanged, and measured process noise (``ProcessNoise``) is added to ``noise``. ``R_g e`` is
  kept as ``e`` (diagonal; relaxation only averages, and ``e`` is 0.1% of the variance).
  ``propagate_pull`` takes the pull as the planner's points.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy.linalg import cho_solve, cholesky, solve_triangular

from tissue_contract.grid import COLS, NUM_VERTICES, REFERENCE, ROWS, STATE_DIM
from tissue_contract.runtime.blas import single_blas_thread
from tissue_model.physics import NOMINAL_RELAXATION, Relaxation, patch_responses, relax_held_by

VARIANCE_FLOOR = 1e-10
"""Pinned vertices have zero prior variance; a floor keeps every 2x2 covariance invertible."""
_REF_FLAT = REFERENCE.reshape(STATE_DIM).astype(np.float64)


@dataclass(frozen=True)
class ProcessNoise:
    """Extra variance a pull adds, for what the nominal model does not know: the episode's
    relaxation (alpha, steps), the true vertex the gripper closes on, and missed grasps.

    Measured (``measure_process_noise``) as the mean squared error of the nominal prediction per
    coordinate, binned by the vertex's reference distance to the grasp vertex and divided by the
    squared pull length: variance = ``profile[bin(r)] * |d|^2``.
    """

    bin_edges: np.ndarray
    """(B + 1,) reference distances, 0 first."""
    profile: np.ndarray
    """(B,) variance per coordinate per unit squared displacement."""

    def variance(self, grasp_vertex: int, displacement: np.ndarray) -> np.ndarray:
        """(1800,) per-coordinate variance added by a pull (zero for a no-op)."""
        ref = REFERENCE.reshape(NUM_VERTICES, 2).astype(np.float64)
        r = np.linalg.norm(ref - ref[int(grasp_vertex)], axis=1)
        which = np.clip(np.searchsorted(self.bin_edges, r, side="right") - 1, 0,
                        self.profile.size - 1)
        per_vertex = self.profile[which] * float(np.dot(displacement, displacement))
        per_vertex[:COLS] = 0.0  # the pinned row never moves
        return np.repeat(per_vertex, 2)


ZERO_PROCESS_NOISE = ProcessNoise(bin_edges=np.array([0.0, 10.0]), profile=np.zeros(1))


@dataclass(frozen=True)
class Belief:
    """``x = offset + factor @ z + e``, ``z ~ N(z_mean, z_cov)``, ``e ~ N(0, diag(noise))``."""

    offset: np.ndarray
    factor: np.ndarray
    z_mean: np.ndarray
    z_cov: np.ndarray
    noise: np.ndarray
    observed_correction: np.ndarray | None = None
    """(1800,) posterior mean of ``e`` after the last conditioning (non-zero only at observed
    coordinates); part of the estimate, dropped by ``propagate``."""
    marginal_correction: np.ndarray | None = None
    """(900, 3) what the posterior of ``e`` after the last conditioning (its variance and its
    covariance with ``z``, non-zero at observed vertices only) adds to the vertex marginals."""

    def posterior_mean(self) -> np.ndarray:
        """(1800,) mean state."""
        mean = self.offset + self.factor @ self.z_mean
        return mean if self.observed_correction is None else mean + self.observed_correction

    def mesh(self) -> np.ndarray:
        """The mean as a (ROWS, COLS, 2) float32 mesh."""
        return self.posterior_mean().reshape(ROWS, COLS, 2).astype(np.float32)

    def vertex_covariances(self) -> np.ndarray:
        """(ROWS, COLS, 3) float32: each vertex's 2x2 marginal covariance as (xx, xy, yy)."""
        return self.covariances_and_modes(0)[0]

    def covariances_and_modes(self, rank: int) -> tuple[np.ndarray, np.ndarray | None]:
        """``vertex_covariances`` and the top-``rank`` posterior modes (None for rank 0):
        (rank, ROWS, COLS, 2) float32, the leading eigenvectors of the latent part of the
        posterior covariance ``(F C)(F C)^T`` (``C = chol(z_cov)``) scaled by the square roots of
        their eigenvalues, so ``mean + sum_j eps_j mode_j`` (``eps ~ N(0, I)``) is a coherent
        sample of the posterior restricted to those directions. One k x k ``eigh`` of
        ``(F C)^T (F C)``; the spread ``F C`` is shared with the marginals."""
        # float32 for the one large product (1800 x k x k): its rounding is far below the
        # variances' own sampling error.
        chol = _psd_cholesky(self.z_cov).astype(np.float32)
        spread = self.factor.astype(np.float32) @ chol
        modes = _top_modes(spread, rank) if rank > 0 else None
        sx, sy = np.ascontiguousarray(spread[0::2]), np.ascontiguousarray(spread[1::2])
        xx = np.einsum("vk,vk->v", sx, sx)
        xy = np.einsum("vk,vk->v", sx, sy)
        yy = np.einsum("vk,vk->v", sy, sy)
        e = self.noise.reshape(NUM_VERTICES, 2)
        out = np.stack([xx + e[:, 0], xy, yy + e[:, 1]], axis=-1)
        if self.marginal_correction is not None:
            out += self.marginal_correction
        cov = np.maximum(out, [VARIANCE_FLOOR, -np.inf, VARIANCE_FLOOR]).reshape(
            ROWS, COLS, 3).astype(np.float32)
        return cov, modes


def _top_modes(spread: np.ndarray, rank: int) -> np.ndarray:
    """The top-``rank`` scaled eigenvectors of ``spread @ spread.T`` (spread (1800, k)), as
    (rank, ROWS, COLS, 2) float32, each with its largest-magnitude entry positive."""
    rank = min(int(rank), spread.shape[1])
    _, v = np.linalg.eigh((spread.T @ spread).astype(np.float64))
    top = v[:, ::-1][:, :rank].astype(np.float32)  # eigh sorts ascending
    modes = (spread @ top).T  # (rank, 1800): |mode_j|^2 = its eigenvalue
    modes *= np.sign(modes[np.arange(rank), np.abs(modes).argmax(axis=1)])[:, None]
    return np.ascontiguousarray(modes.reshape(rank, ROWS, COLS, 2), dtype=np.float32)


def _psd_cholesky(cov: np.ndarray) -> np.ndarray:
    try:
        return np.linalg.cholesky(cov)
    except np.linalg.LinAlgError:  # rounding made it slightly indefinite
        w, v = np.linalg.eigh(cov)
        return v * np.sqrt(np.maximum(w, 0.0))


def observed_coordinates(indices: np.ndarray) -> np.ndarray:
    """Flat state coordinates (2M,) of observed vertex indices (M,): x then y of each."""
    idx = np.asarray(indices, dtype=np.intp).reshape(-1)
    return (2 * idx[:, None] + np.arange(2)).reshape(-1)


def predictive(belief: Belief, indices: np.ndarray,
               points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The observed coordinates' prior predictive: (rows of the factor (2M, k), innovation
    ``points - predicted mean`` (2M,), covariance of the true coordinates ``K`` (2M, 2M),
    without the observation noise): what the robust screens (``robust``) judge points by."""
    obs = observed_coordinates(indices)
    y = np.asarray(points, dtype=np.float64).reshape(-1)
    rows = belief.factor[obs]  # (2M, k)
    innovation = y - belief.offset[obs] - rows @ belief.z_mean
    k = (rows @ belief.z_cov) @ rows.T
    k[np.diag_indices_from(k)] += belief.noise[obs]
    return rows, innovation, k


def condition(belief: Belief, indices: np.ndarray, points: np.ndarray,
              noise_std: float, noise_scale: np.ndarray | None = None) -> Belief:
    """The posterior given observed vertices ``indices`` (M,) at ``points`` (M, 2) with
    independent N(0, noise_std^2) noise per coordinate (times ``noise_scale`` (M,) per point, if
    given: how a reweighting screen discounts a point). M = 0 returns the belief unchanged."""
    if not noise_std > 0:
        raise ValueError(f"noise_std must be > 0, got {noise_std}")
    obs = observed_coordinates(indices)
    if obs.size == 0:
        return belief
    y = np.asarray(points, dtype=np.float64).reshape(-1)
    rows = belief.factor[obs]  # (2M, k)
    innovation = y - belief.offset[obs] - rows @ belief.z_mean
    noise_var = np.full(obs.size, noise_std**2) if noise_scale is None else \
        noise_std**2 * np.repeat(np.asarray(noise_scale, dtype=np.float64), 2)
    e_var = belief.noise[obs]
    spread = rows @ belief.z_cov  # (2M, k)
    s = spread @ rows.T
    s[np.diag_indices_from(s)] += e_var + noise_var
    chol = cholesky(s, lower=True, check_finite=False)
    # alpha = S^-1 innovation, gain^T = S^-1 spread
    alpha = cho_solve((chol, True), innovation, check_finite=False)
    gain_t = cho_solve((chol, True), spread, check_finite=False)
    z_mean = belief.z_mean + spread.T @ alpha
    z_cov = belief.z_cov - spread.T @ gain_t
    z_cov = 0.5 * (z_cov + z_cov.T)
    correction = np.zeros(STATE_DIM)
    correction[obs] = e_var * alpha
    # The residual e of the observed vertices: its posterior variance and covariance with z
    # (x = F z + e), exact, for the observed vertices' marginals.
    chol_inv = solve_triangular(chol, np.eye(obs.size), lower=True, check_finite=False)
    s_inv_x, s_inv_y = chol_inv[:, 0::2], chol_inv[:, 1::2]
    ex, ey = e_var[0::2], e_var[1::2]
    fx, fy = rows[0::2], rows[1::2]
    gx, gy = gain_t[0::2], gain_t[1::2]
    delta = np.stack([
        -ex**2 * np.einsum("ij,ij->j", s_inv_x, s_inv_x) - 2 * ex * np.einsum("jk,jk->j", fx, gx),
        -ex * ey * np.einsum("ij,ij->j", s_inv_x, s_inv_y) - ey * np.einsum("jk,jk->j", fx, gy)
        - ex * np.einsum("jk,jk->j", fy, gx),
        -ey**2 * np.einsum("ij,ij->j", s_inv_y, s_inv_y) - 2 * ey * np.einsum("jk,jk->j", fy, gy),
    ], axis=1)
    marginal = np.zeros((NUM_VERTICES, 3))
    np.add.at(marginal, np.asarray(indices, dtype=np.intp).reshape(-1), delta)
    return replace(belief, z_mean=z_mean, z_cov=z_cov, observed_correction=correction,
                   marginal_correction=marginal)


@single_blas_thread
def condition_batch(belief: Belief, indices: np.ndarray, points: np.ndarray,
                    noise_std: float) -> list[Belief]:
    """``condition`` of ``belief`` on each of B observations: ``indices`` (B, M), ``points``
    (B, M, 2) -> B posteriors. On one BLAS thread, as the estimators' entries, so a batch gives
    the numbers the estimators give one observation at a time."""
    return [condition(belief, idx, pts, noise_std) for idx, pts in zip(indices, points)]


def propagate(belief: Belief, grasp_vertex: int, displacement: np.ndarray,
              process_noise: ProcessNoise = ZERO_PROCESS_NOISE,
              relaxation: Relaxation = NOMINAL_RELAXATION) -> Belief:
    """The belief after a pull of ``grasp_vertex`` by ``displacement`` under ``relaxation``.

    Exact for the offset and factor (the pull is affine in the state); ``e``'s posterior from the
    last conditioning is folded into the offset first (its mean) and otherwise dropped.
    """
    disp = np.asarray(displacement, dtype=np.float64).reshape(2)
    g = int(grasp_vertex)
    if not 0 <= g < NUM_VERTICES:
        raise ValueError(f"grasp vertex must be in 0..{NUM_VERTICES - 1}, got {g}")
    base = belief.offset if belief.observed_correction is None else \
        belief.offset + belief.observed_correction
    k = belief.factor.shape[1]
    # Planar fields (k + 1, 2, ROWS, COLS): the offset's displacement, then each factor column.
    fields = np.empty((k + 1, 2, ROWS, COLS), dtype=np.float32)
    fields[0] = np.moveaxis((base - _REF_FLAT).reshape(ROWS, COLS, 2), -1, 0)
    fields[1:] = np.moveaxis(belief.factor.T.reshape(k, ROWS, COLS, 2), -1, 1)
    relax_held_by(fields, g, relaxation)
    moved = np.moveaxis(fields, 1, -1).reshape(k + 1, STATE_DIM).astype(np.float64)
    response = patch_responses(relaxation)[g].astype(np.float64).reshape(NUM_VERTICES)
    offset = _REF_FLAT + moved[0] + (response[:, None] * disp).reshape(STATE_DIM)
    noise = belief.noise + process_noise.variance(g, disp)
    return Belief(offset=offset, factor=moved[1:].T.copy(), z_mean=belief.z_mean.copy(),
                  z_cov=belief.z_cov.copy(), noise=noise)


def propagate_pull(belief: Belief, process_noise: ProcessNoise, grasp_point: np.ndarray,
                   release_point: np.ndarray) -> Belief:
    """``propagate`` of a pull given as points, with ``process_noise``: the grasp vertex is the
    one of the belief's mean nearest the grasp point (the planner's, when it planned on this
    belief's estimate)."""
    grasp = np.asarray(grasp_point, dtype=np.float64)
    displacement = np.asarray(release_point, dtype=np.float64) - grasp
    if not displacement.any():
        return belief  # a no-op pull leaves the sheet, and so the belief, as it is
    mean = belief.posterior_mean().reshape(NUM_VERTICES, 2)
    vertex = int(np.argmin(((mean - grasp) ** 2).sum(axis=1)))
    return propagate(belief, vertex, displacement, process_noise)
