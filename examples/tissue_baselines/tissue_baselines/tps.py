"""``tps``: a smoothing thin-plate spline through the observed displacements over the reference
positions (``scipy.interpolate.RBFInterpolator``, kernel ``thin_plate_spline``, degree-1
polynomial), evaluated at every vertex.

``SMOOTHING`` = 0.025 was chosen by measurement for sigma-0.02 noise (``calibrate.py
--scan-smoothing``, 1,000 states per scenario): RMSE is flat between 0.02 and 0.03 and 0.025 is
within 0.1% of each scenario's best (paper best at 0.03, beyond_edge at 0.02); 0 (exact
interpolation of the noise) is 20% worse. Fewer than 3 points, or points the degree-1 term
cannot be fitted to (all on one line): every vertex gets the mean observed displacement; a
blind step gets the reference. Covariance: ``_common.Calibration``.
"""
from __future__ import annotations

import numpy as np

from ._common import REF, Interpolator

SMOOTHING = 0.025


class TpsEstimator(Interpolator):
    method = "tps"

    def interpolate(self, idx: np.ndarray, displacement: np.ndarray,
                    r2: np.ndarray) -> np.ndarray:
        if idx.size >= 3:
            # Imported on first use: listing the registered methods loads this module in every
            # process that lists them, and scipy.interpolate takes 0.6-1.4 s to import.
            from scipy.interpolate import RBFInterpolator
            try:
                spline = RBFInterpolator(REF[idx], displacement, kernel="thin_plate_spline",
                                         smoothing=SMOOTHING)
                return spline(REF)
            except np.linalg.LinAlgError:  # collinear points: no plane through them
                pass
        return np.broadcast_to(displacement.mean(axis=0), REF.shape)


def make(scenario: str) -> TpsEstimator:
    """The plugin's factory (entry point ``tps``)."""
    return TpsEstimator(scenario)
