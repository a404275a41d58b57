"""Covariance calibration: whether errors lie inside the 95% ellipses of their 2 x 2
covariances (``inside_ellipse``: coverage), and the one scale on the covariances that puts a share
of them inside (``calibration_scale``). Plain numpy; the model fits, the training and the
study's report use the same rule."""
from __future__ import annotations

import numpy as np

CHI2_2DOF_95 = 5.991464547107979
"""95% quantile of chi-squared with 2 degrees of freedom: the 95% ellipse of a 2-d Gaussian."""


def inside_ellipse(errors: np.ndarray, covariances: np.ndarray) -> np.ndarray:
    """Whether each 2-d error (..., 2) lies inside the 95% ellipse of its (..., 3) covariance
    given as (xx, xy, yy)."""
    xx, xy, yy = (covariances[..., i].astype(np.float64) for i in range(3))
    ex, ey = errors[..., 0].astype(np.float64), errors[..., 1].astype(np.float64)
    det = xx * yy - xy**2
    mahalanobis = (yy * ex**2 - 2 * xy * ex * ey + xx * ey**2) / np.maximum(det, 1e-300)
    return mahalanobis <= CHI2_2DOF_95


def calibration_scale(errors: np.ndarray, covariances: np.ndarray, share: float = 0.95) -> float:
    """The scale c with ``share`` of the errors inside the 95% ellipses of ``c * covariance``."""
    xx, xy, yy = (covariances[..., i].astype(np.float64) for i in range(3))
    ex, ey = errors[..., 0].astype(np.float64), errors[..., 1].astype(np.float64)
    det = np.maximum(xx * yy - xy**2, 1e-300)
    mahalanobis = (yy * ex**2 - 2 * xy * ex * ey + xx * ey**2) / det
    # Inside for c when mahalanobis / c <= chi2, so the c-quantile follows directly.
    return float(np.quantile(mahalanobis.ravel(), share) / CHI2_2DOF_95)
