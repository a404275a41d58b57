"""``idw``: inverse-distance weighting of the observed displacements.

Every vertex v gets ``REFERENCE[v] + sum_k w_vk d_k / sum_k w_vk`` with ``d_k`` the observed
point minus the reference of observed vertex k and ``w_vk = 1 / |ref_v - ref_k|^POWER``; an
observed vertex keeps its own observation (the mean of them, should one vertex be listed twice).
A blind step gets the reference. Covariance: ``_common.Calibration``.
"""
from __future__ import annotations

import numpy as np

from ._common import Interpolator

POWER = 2.0


class IdwEstimator(Interpolator):
    method = "idw"

    def interpolate(self, idx: np.ndarray, displacement: np.ndarray,
                    r2: np.ndarray) -> np.ndarray:
        hit = r2 == 0.0
        with np.errstate(divide="ignore"):
            w = 1.0 / r2 if POWER == 2.0 else r2 ** (-POWER / 2.0)
        seen = hit.any(axis=1)
        w[seen] = hit[seen]
        return (w @ displacement) / w.sum(axis=1, keepdims=True)


def make(scenario: str) -> IdwEstimator:
    """The plugin's factory (entry point ``idw``)."""
    return IdwEstimator(scenario)
