"""The PCA latent space of sheet states, and the MAP latent of a partial noisy observation.

A state (ROWS, COLS, 2) is flattened to a 1800-vector ``x``; the basis is
``x ~ mean + z @ components``, ``z`` in R^K with prior ``z_k ~ N(0, variances_k)``. What the K
components miss is kept as a per-coordinate ``residual_variance``, so the MAP estimate can treat
it as extra observation noise (probabilistic-PCA style). Plain numpy, no ROS, no torch.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tissue_contract.grid import COLS, NUM_VERTICES, ROWS, STATE_DIM


@dataclass(frozen=True)
class PCABasis:
    """A fitted PCA basis of sheet states (all arrays float32)."""

    mean: np.ndarray
    """(1800,) mean state, flattened."""
    components: np.ndarray
    """(K, 1800) orthonormal principal directions, largest variance first."""
    variances: np.ndarray
    """(K,) variance of the data along each component (the eigenvalues)."""
    residual_variance: np.ndarray
    """(1800,) per-coordinate variance of the data outside the K components."""
    explained_ratio: float
    """Share of the total variance the K components capture."""

    @property
    def num_components(self) -> int:
        return int(self.components.shape[0])

    def project(self, states: np.ndarray) -> np.ndarray:
        """Latents of states: (N, ROWS, COLS, 2) -> (N, K)."""
        flat = np.asarray(states, dtype=np.float32).reshape(-1, STATE_DIM)
        return (flat - self.mean) @ self.components.T

    def reconstruct(self, latents: np.ndarray) -> np.ndarray:
        """Inverse PCA: (N, K) -> (N, ROWS, COLS, 2) float32."""
        z = np.asarray(latents, dtype=np.float32).reshape(-1, self.num_components)
        return (self.mean + z @ self.components).reshape(-1, ROWS, COLS, 2)


def fit_pca(states: np.ndarray, num_components: int) -> PCABasis:
    """Fit a K-component PCA to states (N, ROWS, COLS, 2), in float64 for accuracy."""
    flat = np.asarray(states, dtype=np.float64).reshape(-1, STATE_DIM)
    if not 1 <= num_components <= min(flat.shape):
        raise ValueError(f"num_components must be in 1..{min(flat.shape)}, got {num_components}")
    mean = flat.mean(axis=0)
    centred = flat - mean
    _, singular, vt = np.linalg.svd(centred, full_matrices=False)
    # SVD signs are arbitrary; fix them (largest-magnitude entry positive) so refits agree.
    vt *= np.sign(vt[np.arange(vt.shape[0]), np.abs(vt).argmax(axis=1)])[:, None]
    eig = singular**2 / (flat.shape[0] - 1)
    components = vt[:num_components]
    residual = centred - (centred @ components.T) @ components
    return PCABasis(mean=mean.astype(np.float32),
                    components=components.astype(np.float32),
                    variances=eig[:num_components].astype(np.float32),
                    residual_variance=(residual**2).sum(axis=0).astype(np.float32)
                    / np.float32(flat.shape[0] - 1),
                    explained_ratio=float(eig[:num_components].sum() / eig.sum()))


class MapSolver:
    """MAP latent under the PCA prior given observed vertices with known Gaussian noise.

    Minimises ``sum_obs (y - mean - W z)^2 / v + sum_k z_k^2 / variances_k`` with
    ``v = noise_std^2 + residual_variance`` per observed coordinate: regularised least squares
    on the K components, one K x K solve per observation. ``include_residual=False`` gives the
    textbook version that trusts the K components fully (``v = noise_std^2``).
    """

    def __init__(self, pca: PCABasis, noise_std: float, include_residual: bool = True) -> None:
        if not noise_std > 0:
            raise ValueError(f"noise_std must be > 0, got {noise_std}")
        k = pca.num_components
        self.pca = pca
        self.noise_std = float(noise_std)
        # Per-vertex views so a gather by vertex index picks both coordinates at once.
        self._basis = np.ascontiguousarray(
            pca.components.T.reshape(NUM_VERTICES, 2, k), dtype=np.float64)
        self._mean = pca.mean.reshape(NUM_VERTICES, 2).astype(np.float64)
        var = noise_std**2 + (pca.residual_variance.astype(np.float64) if include_residual else 0.0)
        self._weight = (1.0 / np.broadcast_to(var, (STATE_DIM,))).reshape(NUM_VERTICES, 2)
        self._prior_precision = np.diag(1.0 / pca.variances.astype(np.float64))

    def latent_batch(self, indices: np.ndarray, points: np.ndarray) -> np.ndarray:
        """MAP latents for B observations of M vertices each: (B, M), (B, M, 2) -> (B, K)."""
        idx = np.asarray(indices, dtype=np.intp)
        b, m = idx.shape
        k = self.pca.num_components
        basis = self._basis[idx].reshape(b, 2 * m, k)  # rows of W at the observed coordinates
        weight = self._weight[idx].reshape(b, 2 * m)
        residual = (np.asarray(points, dtype=np.float64) - self._mean[idx]).reshape(b, 2 * m)
        weighted = basis * weight[..., None]
        normal = np.einsum("bnk,bnl->bkl", weighted, basis) + self._prior_precision
        rhs = np.einsum("bnk,bn->bk", weighted, residual)
        return np.linalg.solve(normal, rhs[..., None])[..., 0]

    def vertex_covariances(self, indices: np.ndarray) -> np.ndarray:
        """Each vertex's 2x2 posterior covariance (ROWS, COLS, 3) float32 as (xx, xy, yy):
        ``W_v P W_v^T`` plus the PCA residual variance, ``P`` the latent posterior covariance
        given vertices ``indices`` observed (it does not depend on where they were seen)."""
        idx = np.asarray(indices, dtype=np.intp).reshape(-1)
        basis = self._basis[idx].reshape(2 * idx.size, self.pca.num_components)
        weight = self._weight[idx].reshape(-1)
        normal = (basis * weight[:, None]).T @ basis + self._prior_precision
        spread = self._basis @ np.linalg.cholesky(np.linalg.inv(normal))  # (V, 2, K)
        residual = self.pca.residual_variance.reshape(NUM_VERTICES, 2)
        cov = np.stack([(spread[:, 0] ** 2).sum(-1) + residual[:, 0],
                        (spread[:, 0] * spread[:, 1]).sum(-1),
                        (spread[:, 1] ** 2).sum(-1) + residual[:, 1]], axis=-1)
        return cov.reshape(ROWS, COLS, 3).astype(np.float32)

    def latent(self, indices: np.ndarray, points: np.ndarray) -> np.ndarray:
        """MAP latent of one observation: (M,), (M, 2) -> (K,) float64."""
        return self.latent_batch(np.asarray(indices)[None], np.asarray(points)[None])[0]
