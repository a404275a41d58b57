"""The sampling planner: propose candidate pulls on the estimated mesh, predict the exposure of
each with the simulator's own sheet model, return the best. No rclpy here.

Prediction uses ``tissue_model.physics.LinearPulls`` (the batch pull by linearity, one relaxation
per distinct grasp vertex) with the *nominal* relaxation (the true alpha and steps of an episode
are unknown to the planner) and ``tissue_model.exposure.exposure_batch_planar``.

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

Uncertainty (``plan(mesh, covariance, modes)``; ``uncertainty`` has the risk terms). The
``num_candidates`` candidates are drawn and predicted on the mean as always; then

- the miss probability of a grasp vertex: the share of samples of its neighbourhood (coherent
  samples from the modes plus what they leave of the vertex's covariance, or a rigid shift by
  the covariance alone) in which the grasp point is farther than ``grasp_tolerance`` from every
  vertex; candidates above ``max_miss_probability`` are not chosen;
- ``objective = expected`` with modes: the ``top_k`` candidates best on the mean are predicted
  on ``num_samples`` coherent samples ``mesh + eps @ modes`` (a pull that misses a sample leaves
  it as it is; with ``grasp_nearest``, the default, it moves the patch of the sample's vertex
  nearest the grasp point, as the simulator's gripper does), and the one with the highest mean
  gain over the no-op in the same samples, less ``risk_aversion`` times its spread, is chosen
  if that is > 0 (the no-op rule on the samples); with ``refine`` (default) 6 displacements
  around the chosen one (turned by +-10 and +-20 degrees, 0.8 and 1.2 times as long) are scored
  on the same samples with the same grasp (no relaxation more) and the best of the 7 is taken;
- ``objective = expected`` without modes: the mean's objective, or with ``miss_discount`` the
  mean's gain times (1 - miss probability), since a missed grasp leaves the sheet as it is
  (measured worse than the mean in ``beyond_edge``, so off by default).

Without covariance and modes (a third-party estimator publishing x, y, z), or with
``objective = mean`` and no miss limit, the plan is exactly the mean's.

Objectives (``tissue_planner.objectives``, the registry; ``tissue_planner.scoring``, the
scoring). ``mean`` and ``expected`` are the two registered scoring functions
(``objectives.REGISTRY``; ``register_objective`` adds another); a ``Planner`` is refused for an
objective the registry lacks. ``plan`` draws and proposes the candidates, hands them to the one
``PlannerConfig.objective`` names in a ``Scoring`` (the candidates, the estimate, the prediction
on the mean, the samples drawn after the candidates) and makes the ``Plan`` of its ``Choice``.
``expected`` on an estimate without modes scores as ``mean`` does (above) and says so:
``Plan.objective_used`` is ``mean`` and ``Plan.note`` ``scoring.EXPECTED_WITHOUT_MODES``, which
the node logs.

Determinism: ``plan(mesh, ...)`` is a pure function of (config, target, its inputs): the
generator is seeded by ``config.seed`` and a digest of the float32 mesh; the candidates are its
first draws and the samples' normals the next, so the ROS graph and an in-process loop that see
the same estimate plan bit-identical pulls, whatever the call order.

Fast scoring (``fast_scoring``, on where numba is installed; node parameter ``fast_scoring``): the same
plans, bit for bit, from compiled kernels (``tissue_planner.fast``, numba): each predicted
state's exposure is computed from its parts (a relaxed base plus a displacement times a patch
response) without the state being made, relaxation and the nearest-vertex search are compiled
too, and the samples' bases are made one grasp vertex at a time while in cache (the speed:
BENCHMARKS.md, "Planning budgets"); tests/planner/test_planner_fast.py checks the plans against the
reference on 800 states at three budgets. Inputs that are not finite take the numpy path.
"""
from __future__ import annotations

import hashlib
import time

import numpy as np

from tissue_contract.grid import COLS, DTYPE, NUM_VERTICES, PINNED_ROW, REFERENCE, ROWS, vertex_index
from tissue_contract.runtime.blas import single_blas_thread
from tissue_contract.target import Target
from tissue_model.exposure import exposure_batch_planar
from tissue_model.physics import LinearPulls

from . import fast, fast_pulls
from .config import PROPOSALS, Plan, PlannerConfig, paper_budget
from .objectives import OBJECTIVES, get_objective
from .scoring import Scoring
from .uncertainty import sample_meshes

__all__ = ["NOOP_VERTEX", "OBJECTIVES", "PROPOSALS", "Plan", "Planner", "PlannerConfig",
           "paper_budget", "warm_up_kernels"]

NOOP_VERTEX = vertex_index(ROWS // 2, COLS // 2)
"""The grasp vertex of a no-op pull: the sheet's centre, whose estimate lies well inside the
true sheet, so the simulator finds a vertex within its grasp tolerance."""

_CHUNK = 256
"""Candidates predicted together: keeps one chunk's states (1.8 MB) in cache."""

_FREE_VERTICES = np.flatnonzero(np.arange(NUM_VERTICES) // COLS != PINNED_ROW)
"""Vertices a pull can move: every row but the pinned one."""


class Planner:
    """Sampling planner for one target; ``plan`` is a pure function of the mesh."""

    def __init__(self, target: Target, config: PlannerConfig = PlannerConfig()) -> None:
        """ValueError naming the known objectives if ``config.objective`` is not registered
        (``objectives.get_objective``; ``plan`` looks it up again, the registry being live)."""
        get_objective(config.objective)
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

    def candidates(self, mesh: np.ndarray,
                   rng: np.random.Generator | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Grasp vertices (N,) and displacements (N, 2) float64 (float32-exact, so the pull the
        simulator executes is the one predicted). ``rng``: the mesh's generator (default)."""
        mesh = _as_mesh(mesh)
        rng = self._rng(mesh) if rng is None else rng
        return self._from_draws(rng.random((self.config.num_candidates, 3)), mesh)

    def _from_draws(self, draws: np.ndarray, mesh: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Candidates from uniform draws (n, 3) (row k: candidate k), grasps proposed on mesh."""
        cfg = self.config
        group = cfg.displacements_per_grasp
        grasp_draw = draws[(np.arange(draws.shape[0]) // group) * group, 0]
        cdf = np.cumsum(self.grasp_probabilities(mesh))
        slot = np.searchsorted(cdf, grasp_draw * cdf[-1], side="right")
        grasp = _FREE_VERTICES[np.minimum(slot, _FREE_VERTICES.size - 1)]
        length = cfg.min_displacement + (cfg.max_displacement - cfg.min_displacement) * draws[:, 1]
        angle = 2.0 * np.pi * draws[:, 2]
        disp = length[:, None] * np.stack([np.cos(angle), np.sin(angle)], axis=1)
        return grasp, disp.astype(DTYPE).astype(np.float64)

    @single_blas_thread
    def predict(self, mesh: np.ndarray, grasp_vertices: np.ndarray,
                displacements: np.ndarray) -> np.ndarray:
        """Predicted exposure after each candidate pull (N,) float64, nominal relaxation."""
        return self._predict(_as_mesh(mesh), grasp_vertices, displacements)[1][1:]

    def _predict(self, mesh: np.ndarray, grasp_vertices: np.ndarray, displacements: np.ndarray,
                 extra: np.ndarray | None = None) -> tuple[LinearPulls, np.ndarray]:
        """The candidates' ``LinearPulls`` and the exposures of the mesh as it is, then of each
        candidate, then of the ``extra`` planar states (E, 2, ROWS, COLS) if given: (N + 1 + E,).
        The mesh and the extra states ride in the candidates' chunks, which saves separate
        calls' fixed cost (a state's exposure does not depend on its batch)."""
        quick = self._fast(mesh, extra)
        pulls = LinearPulls(mesh, grasp_vertices, self.config.relaxation,
                            relax=fast_pulls.relax_fields if quick else None)
        disp = np.asarray(displacements, dtype=DTYPE).reshape(-1, 2)
        n = disp.shape[0]
        if quick:
            return pulls, self._fast_predict(mesh, pulls, disp, extra)
        # slot 0: the mesh, slot k: candidate k - 1, then the extra states
        slots = n + 1 + (0 if extra is None else extra.shape[0])
        out = np.empty(slots, dtype=np.float64)
        for start in range(0, slots, _CHUNK):
            stop = min(start + _CHUNK, slots)
            fields = np.empty((stop - start, 2, ROWS, COLS), dtype=DTYPE)
            if start == 0:
                fields[0] = np.moveaxis(mesh, -1, 0)
            first, last = max(start, 1), min(stop, n + 1)
            if first < last:
                chunk = slice(first - 1, last - 1)
                pulls.states(disp[chunk], chunk, planar=True,
                             out=fields[first - start:last - start])
            if extra is not None and stop > n + 1:
                begin = max(start, n + 1)
                fields[begin - start:] = extra[begin - n - 1:stop - n - 1]
            out[start:stop] = exposure_batch_planar(fields, self.target, self.config.raster)
        return pulls, out

    def _fast(self, *arrays: np.ndarray | None) -> bool:
        """Whether to score with the compiled kernels: configured, and finite inputs (their
        domain; anything else takes the numpy path)."""
        return self.config.fast_scoring and fast.all_finite(*arrays)

    def _fast_predict(self, mesh: np.ndarray, pulls: LinearPulls, disp: np.ndarray,
                      extra: np.ndarray | None) -> np.ndarray:
        """``_predict``'s exposures by ``fast.exposures``: the candidates' states from their
        parts (never made), the mesh and the extra states as they are. The same numbers."""
        bases, which, responses = pulls.parts()
        n = disp.shape[0]
        out = np.empty(n + 1 + (0 if extra is None else extra.shape[0]), dtype=np.float64)
        plain = np.moveaxis(mesh, -1, 0)[None]
        if extra is not None:
            plain = np.concatenate([plain, np.asarray(extra, dtype=DTYPE)])
        as_is = fast.exposures(plain, self.target, self.config.raster)
        out[0], out[n + 1:] = as_is[0], as_is[1:]
        out[1:n + 1] = fast.exposures(bases, self.target, self.config.raster, which, responses,
                                      pulls.grasp_vertices, disp)
        return out

    @single_blas_thread
    def plan(self, mesh: np.ndarray, covariance: np.ndarray | None = None,
             modes: np.ndarray | None = None) -> Plan:
        """The candidate pull ``config.objective`` scores best, or the no-op if none beats the
        mesh as it is.

        ``covariance`` (ROWS, COLS, 3) and ``modes`` (r, ROWS, COLS, 2): the estimate's
        uncertainty, when it has one (module docstring, "Uncertainty"). Without them, or with
        ``objective = mean`` and no miss limit, the plan is the mean's; ``expected`` without
        modes scores on the mean and says so (``Plan.objective_used``, ``Plan.note``)."""
        mesh = _as_mesh(mesh)
        cfg = self.config
        objective = get_objective(cfg.objective)
        rng = self._rng(mesh)
        draws = rng.random((cfg.num_candidates, 3))
        modes = _as_modes(modes)
        if covariance is not None:
            covariance = np.asarray(covariance, dtype=DTYPE).reshape(ROWS, COLS, 3)
        grasp, disp = self._from_draws(draws, mesh)
        # sample_meshes as this module holds it (tests/contract/test_blas.py watches it here)
        scoring = Scoring(cfg, self.target, mesh, covariance, modes, grasp, disp, rng,
                          self._predict, sample_meshes)
        choice = objective.score(scoring)
        flat = mesh.reshape(NUM_VERTICES, 2).astype(np.float64)
        current = scoring.mean.current
        used = objective.name if choice.objective_used is None else choice.objective_used
        if choice.index is None:
            point = flat[NOOP_VERTEX]
            return Plan(NOOP_VERTEX, point, point.copy(), current, current,
                        objective_used=used, note=choice.note)
        index = int(choice.index)
        vertex = int(grasp[index])
        point = flat[vertex]
        step = disp[index] if choice.displacement is None else np.asarray(choice.displacement,
                                                                          dtype=np.float64)
        predicted = (float(scoring.mean.predicted[index]) if choice.predicted_exposure is None
                     else choice.predicted_exposure)
        return Plan(vertex, point, point + step, predicted, current,
                    miss_probability=choice.miss_probability,
                    expected_gain=choice.expected_gain, objective_used=used, note=choice.note)


def warm_up_kernels(config: PlannerConfig) -> float:
    """Load ``fast_scoring``'s compiled kernels (or compile them, the first time on a machine)
    by one plan with every kernel of ``config``'s path on the reference sheet, so that the first
    real plan does not pay for it; the seconds it took (0 without ``fast_scoring``)."""
    if not config.fast_scoring:
        return 0.0
    started = time.perf_counter()
    modes = np.zeros((1, ROWS, COLS, 2), dtype=DTYPE)
    modes[0, ..., 1] = 0.01
    covariance = np.zeros((ROWS, COLS, 3), dtype=DTYPE)
    covariance[..., 0] = covariance[..., 2] = 1e-4
    # Any target near the sheet's free edge: the kernels do not depend on it.
    Planner(Target(0.35, 0.65, 0.96, 1.11), config).plan(REFERENCE, covariance, modes)
    return time.perf_counter() - started


def _as_modes(modes: np.ndarray | None) -> np.ndarray | None:
    if modes is None:
        return None
    modes = np.ascontiguousarray(modes, dtype=DTYPE)
    if modes.ndim != 4 or modes.shape[1:] != (ROWS, COLS, 2):
        raise ValueError(f"modes are (r, {ROWS}, {COLS}, 2), got {modes.shape}")
    return modes if modes.shape[0] else None


def _as_mesh(mesh: np.ndarray) -> np.ndarray:
    mesh = np.ascontiguousarray(mesh, dtype=DTYPE)
    if mesh.shape != (ROWS, COLS, 2):
        raise ValueError(f"a mesh is ({ROWS}, {COLS}, 2), got {mesh.shape}")
    return mesh
