"""Robust conditioning: find the observed points the Gaussian belief cannot explain (a tracker's
far-off points and swapped identities) and discount them before ``belief.condition``. Plain
numpy, no ROS.

Two screens, measured side by side in ``bench/bench_robust.py`` (BENCHMARKS.md):

- ``gate`` (the default): a leave-one-out posterior-predictive gate. With ``S = K + sigma^2 I``
  the predictive covariance of the observed coordinates and ``a = S^-1 innovation``, point i's
  residual given all *other* points is ``B_i^-1 a_i`` with covariance ``B_i^-1`` (``B_i`` the
  2 x 2 block of ``S^-1``), so its squared Mahalanobis distance is ``a_i^T B_i^-1 a_i``, every
  point's in one pass. The worst point beyond ``threshold`` is removed, ``S^-1`` and ``a`` are
  downdated in O(M^2) (no new factorisation) and the rest judged again, until every kept point
  is consistent with the others or half are gone (a consensus needs a majority). Then each
  removed point is judged once against the kept ones and re-admitted if consistent. A swapped
  index is a point that is plausible for some vertex, but not its own: the gate catches it
  when the two vertices are farther apart than the predictive spread. Kept points beyond
  ``soft`` count with their noise inflated by ``d2 / soft``.
- ``student_t``: a Student-t likelihood (``dof`` degrees of freedom) solved by iteratively
  reweighted conditioning: each point's noise variance is ``sigma^2 / w_i`` with
  ``w_i = (dof + 2) / (dof + |r_i|^2 / sigma^2)``, ``r_i`` its residual after the last
  reweighted conditioning. Smooth, but a far point keeps a weight of its own.

Either returns a ``Screened``: the points to condition on, their noise scales (``student_t``)
and how many were discounted (removed, or weighted below one half).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import cho_solve, cholesky, lapack

from .belief import Belief, condition, predictive

SCREENS = ("gate", "student_t")
DEFAULT_SCREEN = "gate"
GATE_THRESHOLD = 25.0
"""Squared leave-one-out Mahalanobis distance beyond which a point is discounted. A chi-square
with 2 degrees of freedom passes it with probability 4e-6; the empirical prior is not exactly
Gaussian, so inliers do reach farther than that (BENCHMARKS.md: the share discounted on clean
observations)."""
SOFT_THRESHOLD = 9.0
"""A point the gate keeps with a squared distance d2 beyond this counts with its noise variance
times d2 / SOFT_THRESHOLD (a Huber-like taper; 0 = off): the far inliers and the swaps too close
to call weigh less (BENCHMARKS.md: with 10% outliers and swaps, on ``beyond_edge``, RMSE 0.0268
instead of 0.0272 without the taper)."""
WORST_SHARE = 0.25
"""A gate round removes every point beyond the threshold and beyond this share of the worst."""
STUDENT_DOF = 4.0
STUDENT_ITERATIONS = 10
MIN_POINTS = 4
"""Fewer points than this are taken as they are: too few to outvote one."""


@dataclass(frozen=True)
class Screened:
    """What a screen makes of an observation."""

    kept: np.ndarray
    """(M,) bool: the points conditioned on."""
    noise_scale: np.ndarray | None
    """(kept,) per-point noise-variance multipliers (None: all 1)."""
    discounted: int
    """Points removed, or (``student_t``) weighted below one half."""


@dataclass(frozen=True)
class Robustness:
    """Which screen, with its setting."""

    screen: str = DEFAULT_SCREEN
    threshold: float = GATE_THRESHOLD
    dof: float = STUDENT_DOF
    soft: float = SOFT_THRESHOLD

    def __post_init__(self) -> None:
        if self.screen not in SCREENS:
            raise ValueError(f"unknown screen {self.screen!r}; known: {', '.join(SCREENS)}")

    def __call__(self, belief: Belief, indices: np.ndarray, points: np.ndarray,
                 noise_std: float) -> Screened:
        m = int(np.asarray(indices).size)
        if m < MIN_POINTS:
            return Screened(np.ones(m, dtype=bool), None, 0)
        if self.screen == "gate":
            kept, d2 = gate(belief, indices, points, noise_std, self.threshold)
            scale = None
            if self.soft:
                # Huber-like: a kept point beyond `soft` counts with its noise inflated by d2/soft.
                scale = np.maximum(d2[kept] / self.soft, 1.0)
            return Screened(kept, scale, int((~kept).sum()))
        weights = student_t_weights(belief, indices, points, noise_std, self.dof)
        return Screened(np.ones(m, dtype=bool), 1.0 / weights, int((weights < 0.5).sum()))


def _spd_inverse(s: np.ndarray) -> np.ndarray:
    """The inverse of a symmetric positive-definite matrix from its Cholesky factor (LAPACK
    potrf + potri: half the work of solving against the identity)."""
    chol, info = lapack.dpotrf(s, lower=True, clean=False)
    if info:
        raise np.linalg.LinAlgError("the predictive covariance is not positive definite")
    inv, info = lapack.dpotri(chol, lower=True)
    if info:
        raise np.linalg.LinAlgError("the predictive covariance is singular")
    lower = np.tril(inv)
    return lower + np.tril(inv, -1).T


def _block_distances(s_inv: np.ndarray, alpha: np.ndarray) -> np.ndarray:
    """Per point, ``a_i^T B_i^-1 a_i`` with ``B_i`` the 2 x 2 diagonal blocks of ``s_inv``."""
    bxx = np.diagonal(s_inv)[0::2]
    byy = np.diagonal(s_inv)[1::2]
    bxy = np.diagonal(s_inv, offset=1)[0::2]
    ax, ay = alpha[0::2], alpha[1::2]
    det = bxx * byy - bxy**2
    with np.errstate(divide="ignore", invalid="ignore"):
        return (byy * ax**2 - 2 * bxy * ax * ay + bxx * ay**2) / det


def gate(belief: Belief, indices: np.ndarray, points: np.ndarray, noise_std: float,
         threshold: float = GATE_THRESHOLD) -> tuple[np.ndarray, np.ndarray]:
    """The points the leave-one-out gate keeps, (M,) bool, and each kept point's squared
    leave-one-out distance among the kept ones (M,), for the removed ones their distance to
    the kept ones (see the module docstring)."""
    _, innovation, k = predictive(belief, indices, points)
    s = k.copy()
    s.flat[:: s.shape[0] + 1] += noise_std**2
    s_inv = _spd_inverse(s)
    alpha = s_inv @ innovation
    m = s.shape[0] // 2
    kept = np.ones(m, dtype=bool)
    budget = m // 2
    while True:
        d2 = np.where(kept, _block_distances(s_inv, alpha), -np.inf)
        worst = float(d2.max())
        if not worst > threshold or budget <= 0:
            break
        # The worst points (within a factor WORST_SHARE of the worst, so a far outlier does not
        # condemn the inliers it distorts): removed together, then the rest judged again.
        out = np.flatnonzero(d2 > max(threshold, WORST_SHARE * worst))[:budget]
        budget -= out.size
        c = np.stack([2 * out, 2 * out + 1], 1).reshape(-1)
        b_inv = np.linalg.inv(s_inv[np.ix_(c, c)])
        column = s_inv[:, c]
        alpha -= column @ (b_inv @ alpha[c])
        s_inv -= column @ b_inv @ column.T  # block downdate: the removed rows become zero
        kept[out] = False
    removed = np.flatnonzero(~kept)
    if removed.size:
        # Each removed point against the kept ones: re-admitted if consistent with them.
        coords = np.stack([2 * removed, 2 * removed + 1], 1)  # (R, 2)
        rows = k[coords]  # (R, 2, 2M); the zero alpha and s_inv rows leave the removed out
        residual = innovation[coords] - rows @ alpha  # (R, 2)
        cov = s[coords[:, :, None], coords[:, None, :]] - (rows @ s_inv) @ rows.transpose(0, 2, 1)
        d2[removed] = (residual[:, None, :] @ np.linalg.solve(cov, residual[:, :, None]))[:, 0, 0]
        kept[removed[d2[removed] <= threshold]] = True
    return kept, d2


def student_t_weights(belief: Belief, indices: np.ndarray, points: np.ndarray,
                      noise_std: float, dof: float = STUDENT_DOF,
                      iterations: int = STUDENT_ITERATIONS) -> np.ndarray:
    """(M,) weights of the Student-t likelihood by iteratively reweighted conditioning."""
    _, innovation, k = predictive(belief, indices, points)
    m = k.shape[0] // 2
    weights = np.ones(m)
    var = noise_std**2
    for _ in range(iterations):
        noise = np.repeat(var / weights, 2)
        s = k.copy()
        s[np.diag_indices_from(s)] += noise
        alpha = cho_solve((cholesky(s, lower=True, check_finite=False), True), innovation,
                          check_finite=False)
        residual = (noise * alpha).reshape(m, 2)  # y - posterior mean = R S^-1 innovation
        new = (dof + 2.0) / (dof + (residual**2).sum(axis=1) / var)
        if np.allclose(new, weights, rtol=1e-3, atol=1e-4):
            weights = new
            break
        weights = new
    return weights


def robust_condition(belief: Belief, indices: np.ndarray, points: np.ndarray, noise_std: float,
                     robustness: Robustness | None) -> tuple[Belief, np.ndarray, int]:
    """``condition`` on the points ``robustness`` keeps, with its weights (None: on all of
    them): (posterior, the kept points' mask (M,), how many were discounted)."""
    if robustness is None:
        return condition(belief, indices, points, noise_std), np.ones(len(indices), bool), 0
    screened = robustness(belief, indices, points, noise_std)
    kept = screened.kept
    posterior = condition(belief, np.asarray(indices)[kept], np.asarray(points)[kept], noise_std,
                          screened.noise_scale)
    return posterior, kept, screened.discounted
