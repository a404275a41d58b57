"""Estimation error and calibration per observation of the episodes, from a condition's bag.

Calibration: the share of true vertices inside the 95% ellipse of the covariance the estimator
published with its estimate (``tissue_contract.codecs.decode_mesh_covariance``), judged with the
estimator package's own rule (``tissue_estimator.calibration.inside_ellipse``, numpy only).
"""
from __future__ import annotations

import numpy as np

from tissue_estimator.calibration import inside_ellipse

from .load import LoadedCondition
from .schema import StepAccuracy
from .stats import observation_rmse


def step_accuracy(cond: LoadedCondition) -> list[StepAccuracy]:
    """One entry per observation index of the completed episodes (0 before the first pull);
    [] without a readable bag. Observation k of an episode is ``record.stamps[k]``."""
    log = cond.log
    if log is None:
        return []
    pairs = [(k, stamp) for record in cond.completed for k, stamp in enumerate(record.stamps)
             if stamp in log.estimates and stamp in log.true]
    rmse = observation_rmse([log.estimates[s] for _, s in pairs], [log.true[s] for _, s in pairs])
    errors: dict[int, list[float]] = {}
    for (k, _), value in zip(pairs, rmse):
        errors.setdefault(k, []).append(value)
    with_cov = [(k, s) for k, s in pairs if s in log.covariances]
    inside: dict[int, list[int]] = {}
    vertices: dict[int, int] = {}
    if with_cov:
        error = (np.stack([log.estimates[s] for _, s in with_cov]).astype(np.float64)
                 - np.stack([log.true[s] for _, s in with_cov]).astype(np.float64))
        hits = inside_ellipse(error, np.stack([log.covariances[s] for _, s in with_cov]))
        per_observation = hits.reshape(len(with_cov), -1).sum(axis=1)
        for (k, _), count in zip(with_cov, per_observation):
            inside.setdefault(k, []).append(int(count))
            vertices[k] = vertices.get(k, 0) + int(error.shape[1] * error.shape[2])
    out = []
    for k in sorted(errors):
        counts = inside.get(k, [])
        calibration = sum(counts) / vertices[k] if counts else None
        out.append(StepAccuracy(k, len(errors[k]), float(np.mean(errors[k])), len(counts),
                                calibration))
    return out


def pooled_calibration(steps: list[StepAccuracy]) -> float | None:
    """Share inside the 95% ellipse over every observation of ``steps`` with a covariance
    (weighted by the estimates that carry one); None without any."""
    weighted = [(a.calibration, a.with_covariance) for a in steps
                if a.calibration is not None and a.with_covariance]
    total = sum(n for _, n in weighted)
    return sum(c * n for c, n in weighted) / total if total else None
