"""What both plugins share: the observation's displacements from the reference, squared
distances on the grid, and the calibrated covariance (``Calibration``).

Covariance model (both methods): isotropic, ``var * I`` per vertex, ``var`` looked up in a
table by the vertex's row band (``ROWS_PER_BAND`` rows) and its distance to the nearest observed
vertex (``DISTANCE_EDGES``, in grid spacings); a blind step (no point) by row band alone. The
tables (``_calibration``) are fitted by ``calibrate.py`` next to setup.py: per cell, the 95%
quantile of the squared vertex error over 2,000 sampled states divided by 5.991 (chi-square, 2
dof), so 95% of true vertices lie inside the 95% ellipse. Fitted for the default sensor (40
vertices, sigma 0.02); see the README for what was measured on held-out states.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tissue_contract.grid import COLS, DTYPE, NUM_VERTICES, REFERENCE, ROWS, SPACING
from tissue_contract.observation import Observation

from tissue_estimator.interface import Estimate

from . import _calibration

REF = REFERENCE.reshape(NUM_VERTICES, 2).astype(np.float64)
"""The undeformed vertex positions, flat (NUM_VERTICES, 2) float64."""
REF_GRID = REF / SPACING
"""The same in grid spacings: (j, i), so squared distances between vertices are integers."""
ROW_OF = np.repeat(np.arange(ROWS), COLS)
ROWS_PER_BAND = _calibration.ROWS_PER_BAND
DISTANCE_EDGES = np.asarray(_calibration.DISTANCE_EDGES, dtype=np.float64)
"""Inner bin edges of the distance to the nearest observed vertex, in grid spacings."""
BAND_OF = ROW_OF // ROWS_PER_BAND
NUM_BANDS = int(BAND_OF.max()) + 1


def observed(observation: Observation) -> tuple[np.ndarray, np.ndarray]:
    """The observed vertex indices (M,) intp and their displacements from the reference (M, 2)
    float64; ValueError for an index outside the grid."""
    idx = np.asarray(observation.indices, dtype=np.intp).reshape(-1)
    if idx.size and (idx.min() < 0 or idx.max() >= NUM_VERTICES):
        raise ValueError(f"vertex indices must be in 0..{NUM_VERTICES - 1}")
    points = np.asarray(observation.points, dtype=np.float64).reshape(-1, 2)
    return idx, points - REF[idx]


def squared_distances(idx: np.ndarray) -> np.ndarray:
    """(NUM_VERTICES, M) squared reference distances, in grid spacings, from every vertex to
    each observed one."""
    dx = REF_GRID[:, 0, None] - REF_GRID[idx, 0]
    dy = REF_GRID[:, 1, None] - REF_GRID[idx, 1]
    return np.rint(dx * dx + dy * dy)  # integers: exact zeros at the observed vertices


def as_mesh(flat: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(flat, dtype=DTYPE).reshape(ROWS, COLS, 2)


def reference_mesh() -> np.ndarray:
    return REFERENCE.copy()


@dataclass(frozen=True)
class Calibration:
    """The covariance tables of one method in one scenario."""

    variance: np.ndarray
    """(NUM_BANDS, len(DISTANCE_EDGES) + 1) per-axis variance by row band and distance bin."""
    blind: np.ndarray
    """(NUM_BANDS,) per-axis variance of a blind step (the estimate is the reference)."""

    @classmethod
    def of(cls, method: str, scenario: str) -> Calibration:
        tables = _calibration.VARIANCE[method]
        if scenario not in tables:
            raise ValueError(f"{method}: no calibration for scenario {scenario!r}; "
                             f"calibrated: {', '.join(tables)}")
        return cls(np.asarray(tables[scenario], dtype=np.float64),
                   np.asarray(_calibration.BLIND[scenario], dtype=np.float64))

    def covariance(self, r2: np.ndarray | None) -> np.ndarray:
        """(ROWS, COLS, 3) float32 (xx, xy, yy): from ``squared_distances`` of the observed set,
        or None for a blind step."""
        if r2 is None or r2.shape[1] == 0:
            var = self.blind[BAND_OF]
        else:
            nearest = np.sqrt(r2.min(axis=1))
            var = self.variance[BAND_OF, np.searchsorted(DISTANCE_EDGES, nearest)]
        cov = np.zeros((NUM_VERTICES, 3), dtype=DTYPE)
        cov[:, 0] = var
        cov[:, 2] = var
        return cov.reshape(ROWS, COLS, 3)


class Interpolator:
    """An estimator that interpolates the observed displacements (the plugin protocol:
    ``estimate`` and ``estimate_full``). A subclass provides ``method`` and ``interpolate``."""

    method = ""
    needs_true_mesh = False
    fuses = False

    def __init__(self, scenario: str, calibration: Calibration | None = None) -> None:
        self.scenario = scenario
        self.calibration = (Calibration.of(self.method, scenario) if calibration is None
                            else calibration)

    def interpolate(self, idx: np.ndarray, displacement: np.ndarray,
                    r2: np.ndarray) -> np.ndarray:
        """(NUM_VERTICES, 2) float64 displacement of every vertex from M >= 1 observed ones."""
        raise NotImplementedError

    def _mesh(self, observation: Observation) -> tuple[np.ndarray, np.ndarray | None]:
        idx, displacement = observed(observation)
        if idx.size == 0:  # a blind step: the prior guess, the undeformed sheet
            return reference_mesh(), None
        r2 = squared_distances(idx)
        return as_mesh(REF + self.interpolate(idx, displacement, r2)), r2

    def estimate(self, observation: Observation,
                 true_mesh: np.ndarray | None = None) -> np.ndarray:
        """The mesh (ROWS, COLS, 2) float32."""
        return self._mesh(observation)[0]

    def estimate_full(self, observation: Observation, true_mesh: np.ndarray | None = None,
                      prior: object = None) -> Estimate:
        """The mesh and its calibrated covariance (``Calibration``); ``true_mesh`` and ``prior``
        are not used (it needs no true mesh and fuses no pulls)."""
        mesh, r2 = self._mesh(observation)
        return Estimate(mesh, self.calibration.covariance(r2))
