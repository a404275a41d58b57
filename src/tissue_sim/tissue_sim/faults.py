"""Sensor faults a real feature tracker shows and the nominal sensor model does not: far-off
points (specular highlights, instruments), points carrying another vertex's index (identity
swaps) and steps that see nothing. Plain numpy, no ROS.

The simulator (``SheetWorld``) applies them to each step's observation from a stream of its
own (``fault_rng``, keyed by seed, episode and step like every other draw), so a run without
faults draws exactly what it drew before, and the benchmarks and tests corrupt observations with
the same function (``corrupt_batch``).

- ``outlier_share``: ``round(share * M)`` of the M points, chosen at random, are moved to
  positions uniform in ``WORKSPACE``; their indices are kept.
- ``swap_share``: ``round(share * M)`` other points (disjoint from the outliers) carry the index
  of a random vertex that is not in the observation, their positions unchanged. Drawing the new
  index among the unobserved vertices keeps the cloud free of repeated indices, which the
  decoder would otherwise drop (the point would vanish instead of lying).
- ``blind_probability``: with this probability the step's observation has no points at all.
"""
from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from tissue_contract.grid import DTYPE, NUM_VERTICES
from tissue_contract.observation import Observation

WORKSPACE = ((-0.25, 1.25), (-0.25, 1.5))
"""(x range, y range) where outliers land: the reference sheet's unit square padded by 0.25,
and by 0.5 beyond the free edge (y = 1), where pulls push the sheet and the targets lie."""

_STREAM_FAULTS = 3
"""Seed stream of the faults (``scenarios`` uses 1 for episodes, 2 for observations)."""


@dataclass(frozen=True)
class SensorFaults:
    """How a simulated sensor misbehaves; all zero (the default) is the nominal sensor."""

    outlier_share: float = 0.0
    swap_share: float = 0.0
    blind_probability: float = 0.0

    def __post_init__(self) -> None:
        for name in ("outlier_share", "swap_share", "blind_probability"):
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {value}")
        if self.outlier_share + self.swap_share > 1.0:
            raise ValueError("outlier_share + swap_share must be <= 1 (they are disjoint points)")

    @property
    def clean(self) -> bool:
        return not (self.outlier_share or self.swap_share or self.blind_probability)


NO_FAULTS = SensorFaults()


def fault_rng(seed: int, episode: int, step: int, frame: int = 0) -> np.random.Generator:
    """The generator of the faults of frame ``frame`` of the observation after ``step`` pulls
    of an episode (frame 0: the stream there was before frames)."""
    key = [_STREAM_FAULTS, int(seed), int(episode), int(step)]
    return np.random.default_rng(key + [int(frame)] if frame else key)


def fault_counts(num_points: int, faults: SensorFaults) -> tuple[int, int]:
    """(outliers, swaps) among ``num_points`` points."""
    outliers = int(round(faults.outlier_share * num_points))
    swaps = min(int(round(faults.swap_share * num_points)), num_points - outliers)
    return outliers, swaps


def corrupt_batch(indices: np.ndarray, points: np.ndarray, faults: SensorFaults,
                  rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Outliers and swaps of N observations of M points each, vectorised: indices (N, M),
    points (N, M, 2) -> new indices, new points and ``kind`` (N, M) int8 (0 untouched,
    1 outlier, 2 swapped). Blind steps are not drawn here (``corrupt`` does)."""
    idx = np.array(indices, dtype=np.int64, copy=True)
    pts = np.array(points, dtype=DTYPE, copy=True)
    n, m = idx.shape
    kind = np.zeros((n, m), dtype=np.int8)
    outliers, swaps = fault_counts(m, faults)
    if outliers + swaps == 0:
        return idx, pts, kind
    order = np.argsort(rng.random((n, m)), axis=1)  # a random permutation of the points per row
    rows = np.arange(n)[:, None]
    bad_out, bad_swap = order[:, :outliers], order[:, outliers:outliers + swaps]
    (x0, x1), (y0, y1) = WORKSPACE
    far = np.stack([rng.uniform(x0, x1, (n, outliers)), rng.uniform(y0, y1, (n, outliers))], -1)
    pts[rows, bad_out] = far.astype(DTYPE)
    kind[rows, bad_out] = 1
    if swaps:
        # Random unobserved vertices: observed ones sort last.
        keys = rng.random((n, NUM_VERTICES))
        keys[rows, idx] = 2.0
        idx[rows, bad_swap] = np.argsort(keys, axis=1)[:, :swaps]
        kind[rows, bad_swap] = 2
    return idx, pts, kind


def corrupt(observation: Observation, faults: SensorFaults,
            rng: np.random.Generator) -> Observation:
    """One observation as the faulty sensor publishes it (``observation`` itself if clean)."""
    if faults.clean:
        return observation
    if rng.random() < faults.blind_probability:
        return Observation(indices=np.zeros(0, dtype=np.uint32),
                           points=np.zeros((0, 2), dtype=DTYPE))
    idx, pts, _ = corrupt_batch(observation.indices[None], observation.points[None], faults, rng)
    return Observation(indices=idx[0].astype(np.uint32), points=pts[0])


FAULT_PARAMETERS = tuple(f.name for f in fields(SensorFaults))
"""The faults' names: the simulator's parameters, which change at run time (from the next reset)."""
