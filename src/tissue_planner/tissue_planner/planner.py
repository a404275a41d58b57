"""The sampling planner: propose candidate pulls on the estimated mesh, predict the exposure of
each with the simulator's own sheet model, return the best. No rclpy here.

Prediction uses ``tissue_sim.physics.LinearPulls`` (the batch pull by linearity, one relaxation
per distinct grasp vertex) with the *nominal* relaxation (the true alpha and steps of an episode
are unknown to the planner) and ``tissue_sim.exposure.exposure_batch_planar``.

Proposals (``PlannerConfig.proposal``). Every candidate k is a grasp vertex and a displacement,
drawn from one ``rng.random((N, 3))`` block by inverse CDF: candidate k's displacement from row
k, its grasp vertex from row ``m * (k // m)``, ``m = displacements_per_grasp``, so candidates
come in groups of m pulls of one grasp vertex. The first 200 of 2,000 candidates are the 200
candidates (nested sets). Grouping makes prediction 2-3x cheaper (one relaxation per distinct
grasp vertex, ``LinearPulls``); with ``target_weighted`` it measurably costs nothing in
improvement, with ``uniform`` it does (BENCHMARKS.md).

- ``uniform``: grasp vertex uniform over the 870 free vertices (the pinned row cannot move).
- ``target_weighted``: grasp vertex v with probability proportional to
  ``uniform_share / 870 + (1 - uniform_share) * exp(-dist(x_v, target)^2 / (2 grasp_spread^2)) / Z``,
  ``dist`` the distance from the vertex's *current* (estimated) position to the target
  rectangle (0 inside), so grasps concentrate on the sheet over and around the target, where
  pulls can uncover it; the uniform share keeps every free vertex possible.

Both draw the displacement length uniform in [min_displacement, max_displacement] and its
direction uniform on the circle.

Determinism: ``plan(mesh)`` is a pure function of (config, target, mesh bytes): the generator is
seeded by ``config.seed`` and a digest of the float32 mesh, so the ROS graph and an in-process
loop that see the same estimate plan bit-identical pulls, whatever the call order.
"""
from __future__ import annotations

import hashlib
from dataclasses import dataclass

import numpy as np

from tissue_sim.exposure import DEFAULT_RASTER, Raster, Target, exposure_batch_planar
from tissue_sim.grid import COLS, DTYPE, NUM_VERTICES, PINNED_ROW, ROWS, vertex_index
from tissue_sim.physics import MAX_PULL_DISPLACEMENT, NOMINAL_RELAXATION, LinearPulls, Relaxation

PROPOSALS = ("uniform", "target_weighted")
"""The candidate distributions ``PlannerConfig.proposal`` can name (module docstring)."""

NOOP_VERTEX = vertex_index(ROWS // 2, COLS // 2)
"""The grasp vertex of a no-op pull: the sheet's centre, whose estimate lies well inside the
true sheet, so the simulator finds a vertex within its grasp tolerance."""

_CHUNK = 256
"""Candidates predicted together: keeps one chunk's states (1.8 MB) in cache."""

_FREE_VERTICES = np.flatnonzero(np.arange(NUM_VERTICES) // COLS != PINNED_ROW)
"""Vertices a pull can move: every row but the pinned one."""


@dataclass(frozen=True)
class PlannerConfig:
    """How the planner samples and predicts; see the module docstring for the proposals."""

    num_candidates: int = 200
    seed: int = 0
    proposal: str = "target_weighted"
    min_displacement: float = 0.05
    max_displacement: float = 0.25
    relaxation: Relaxation = NOMINAL_RELAXATION
    displacements_per_grasp: int = 4
    """Candidates per grasp draw: each drawn grasp vertex is tried with this many displacements."""
    grasp_spread: float = 0.10
    """target_weighted: scale of the falloff of grasp weight with distance to the target."""
    uniform_share: float = 0.10
    """target_weighted: probability mass spread uniformly over all free vertices."""
    raster: Raster = DEFAULT_RASTER

    def __post_init__(self) -> None:
        if self.num_candidates < 1:
            raise ValueError(f"num_candidates must be >= 1, got {self.num_candidates}")
        if self.proposal not in PROPOSALS:
            raise ValueError(f"unknown proposal {self.proposal!r}; known: {', '.join(PROPOSALS)}")
        if not 0.0 < self.min_displacement <= self.max_displacement <= MAX_PULL_DISPLACEMENT:
            raise ValueError("need 0 < min_displacement <= max_displacement <= "
                             f"{MAX_PULL_DISPLACEMENT} (the simulator's limit)")
        if self.displacements_per_grasp < 1:
            raise ValueError("displacements_per_grasp must be >= 1")
        if not self.grasp_spread > 0.0:
            raise ValueError("grasp_spread must be > 0")
        if not 0.0 <= self.uniform_share <= 1.0:
            raise ValueError("uniform_share must be in [0, 1]")


@dataclass(frozen=True)
class Plan:
    """One planning step's answer."""

    grasp_vertex: int
    grasp_point: np.ndarray
    """(2,) float64, the grasp vertex's position in the planned-on mesh."""
    release_point: np.ndarray
    """(2,) float64, grasp_point + displacement."""
    predicted_exposure: float
    current_exposure: float
    """Exposure of the mesh as it is: what the no-op pull leaves."""

    @property
    def is_noop(self) -> bool:
        return bool(np.array_equal(self.grasp_point, self.release_point))

    @property
    def displacement(self) -> np.ndarray:
        return self.release_point - self.grasp_point


class Planner:
    """Sampling planner for one target; ``plan`` is a pure function of the mesh."""

    def __init__(self, target: Target, config: PlannerConfig = PlannerConfig()) -> None:
        self.target = target
        self.config = config

    def _rng(self, mesh: np.ndarray) -> np.random.Generator:
        digest = hashlib.blake2b(mesh.tobytes(), digest_size=8).digest()
        return np.random.default_rng([self.config.seed, int.from_bytes(digest, "little")])

    def grasp_probabilities(self, mesh: np.ndarray) -> np.ndarray:
        """The proposal's distribution over the free vertices (``_FREE_VERTICES`` order)."""
        mesh = _as_mesh(mesh)
        count = _FREE_VERTICES.size
        if self.config.proposal == "uniform":
            return np.full(count, 1.0 / count)
        t = self.target
        pos = mesh.reshape(NUM_VERTICES, 2)[_FREE_VERTICES].astype(np.float64)
        dx = np.maximum(np.maximum(t.x_min - pos[:, 0], pos[:, 0] - t.x_max), 0.0)
        dy = np.maximum(np.maximum(t.y_min - pos[:, 1], pos[:, 1] - t.y_max), 0.0)
        near = np.exp(-(dx**2 + dy**2) / (2.0 * self.config.grasp_spread**2))
        total = near.sum()
        if not total > 0.0:  # the whole sheet far from the target: nothing to prefer
            return np.full(count, 1.0 / count)
        share = self.config.uniform_share
        return share / count + (1.0 - share) * near / total

    def candidates(self, mesh: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Grasp vertices (N,) and displacements (N, 2) float64 (float32-exact, so the pull the
        simulator executes is the one predicted)."""
        mesh = _as_mesh(mesh)
        cfg = self.config
        draws = self._rng(mesh).random((cfg.num_candidates, 3))  # row k: candidate k
        group = cfg.displacements_per_grasp
        grasp_draw = draws[(np.arange(cfg.num_candidates) // group) * group, 0]
        cdf = np.cumsum(self.grasp_probabilities(mesh))
        slot = np.searchsorted(cdf, grasp_draw * cdf[-1], side="right")
        grasp = _FREE_VERTICES[np.minimum(slot, _FREE_VERTICES.size - 1)]
        length = cfg.min_displacement + (cfg.max_displacement - cfg.min_displacement) * draws[:, 1]
        angle = 2.0 * np.pi * draws[:, 2]
        disp = length[:, None] * np.stack([np.cos(angle), np.sin(angle)], axis=1)
        return grasp, disp.astype(DTYPE).astype(np.float64)

    def predict(self, mesh: np.ndarray, grasp_vertices: np.ndarray,
                displacements: np.ndarray) -> np.ndarray:
        """Predicted exposure after each candidate pull (N,) float64, nominal relaxation."""
        return self._predict(_as_mesh(mesh), grasp_vertices, displacements)[1:]

    def _predict(self, mesh: np.ndarray, grasp_vertices: np.ndarray,
                 displacements: np.ndarray) -> np.ndarray:
        """Exposure of the mesh as it is, then of each candidate: (N + 1,). The mesh rides in
        the first chunk, which saves a separate call's fixed cost."""
        pulls = LinearPulls(mesh, grasp_vertices, self.config.relaxation)
        disp = np.asarray(displacements, dtype=DTYPE).reshape(-1, 2)
        slots = disp.shape[0] + 1  # slot 0: the mesh, slot k: candidate k - 1
        out = np.empty(slots, dtype=np.float64)
        for start in range(0, slots, _CHUNK):
            stop = min(start + _CHUNK, slots)
            fields = np.empty((stop - start, 2, ROWS, COLS), dtype=DTYPE)
            if start == 0:
                fields[0] = np.moveaxis(mesh, -1, 0)
            first = max(start, 1)
            chunk = slice(first - 1, stop - 1)
            pulls.states(disp[chunk], chunk, planar=True, out=fields[first - start:])
            out[start:stop] = exposure_batch_planar(fields, self.target, self.config.raster)
        return out

    def plan(self, mesh: np.ndarray) -> Plan:
        """The best candidate pull, or the no-op if no candidate beats the mesh as it is."""
        mesh = _as_mesh(mesh)
        grasp, disp = self.candidates(mesh)
        exposures = self._predict(mesh, grasp, disp)
        current, predicted = float(exposures[0]), exposures[1:]
        best = int(np.argmax(predicted))
        flat = mesh.reshape(NUM_VERTICES, 2).astype(np.float64)
        if predicted[best] > current:
            point = flat[grasp[best]]
            return Plan(int(grasp[best]), point, point + disp[best], float(predicted[best]), current)
        point = flat[NOOP_VERTEX]
        return Plan(NOOP_VERTEX, point, point.copy(), current, current)


def _as_mesh(mesh: np.ndarray) -> np.ndarray:
    mesh = np.ascontiguousarray(mesh, dtype=DTYPE)
    if mesh.shape != (ROWS, COLS, 2):
        raise ValueError(f"a mesh is ({ROWS}, {COLS}, 2), got {mesh.shape}")
    return mesh
