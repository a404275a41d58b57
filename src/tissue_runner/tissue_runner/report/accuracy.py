"""Estimation error and calibration per observation of the episodes, from a condition's bag.

Calibration: the share of true vertices inside the 95% ellipse of the covariance the estimator
published with its estimate (``tissue_contract.codecs.decode_mesh_covariance``), judged with the
estimator package's own rule (``tissue_estimator.gaussian_model.inside_ellipse``, numpy only).
"""
from __future__ import annotations

import math

import numpy as np

from tissue_estimator.gaussian_model import inside_ellipse

from .load import LoadedCondition
from .schema import StepAccuracy


def step_accuracy(cond: LoadedCondition) -> list[StepAccuracy]:
    """One entry per observation index of the completed episodes (0 before the first pull);
    [] without a readable bag. Observation k of an episode is ``record.stamps[k]``."""
    log = cond.log
    if log is None:
        return []
    errors: dict[int, list[float]] = {}
    inside: dict[int, list[int]] = {}
    vertices: dict[int, int] = {}
    for record in cond.completed:
        for k, stamp in enumerate(record.stamps):
            estimate, true = log.estimates.get(stamp), log.true.get(stamp)
            if estimate is None or true is None:
                continue
            error = estimate.astype(np.float64) - true.astype(np.float64)
            errors.setdefault(k, []).append(math.sqrt(float((error ** 2).sum(axis=-1).mean())))
            cov = log.covariances.get(stamp)
            if cov is not None:
                inside.setdefault(k, []).append(int(inside_ellipse(error, cov).sum()))
                vertices[k] = vertices.get(k, 0) + int(error.shape[0] * error.shape[1])
    out = []
    for k in sorted(errors):
        counts = inside.get(k, [])
        calibration = sum(counts) / vertices[k] if counts else None
        out.append(StepAccuracy(k, len(errors[k]), float(np.mean(errors[k])), len(counts),
                                calibration))
    return out
