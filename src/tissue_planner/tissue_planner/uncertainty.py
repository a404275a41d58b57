"""The planner's risk terms: missed grasps and coherent posterior samples. Pure numpy, no rclpy.

An estimate may come with each vertex's 2x2 covariance (``cov``, (ROWS, COLS, 3)) and r coherent
posterior modes (``modes``, (r, ROWS, COLS, 2): a sample is ``mesh + sum_j eps_j modes[j]``,
``eps ~ N(0, I_r)``); see docs/interfaces.md.

Missed grasp. The simulator's gripper closes on the TRUE vertex nearest the grasp point and on
nothing when that is farther than ``GRASP_TOLERANCE`` (``tissue_model.grasp.classify_pull``). The
planner grasps at the estimated position of the grasp vertex g, so in a posterior sample the pull
misses when no sampled vertex lies within the tolerance of that point. Vertices are searched in
a window of ``MISS_WINDOW`` grid steps around g, and a sample misses when the nearest of them is
farther than the tolerance AND a vertex of the sheet's boundary (off the sheet, the nearest
vertex is on its boundary; an inner vertex nearest means the point lies beyond the window but
over the sheet). This misjudges only a sheet folded over itself and shifts past the window.
A sample of the window is

- with modes: ``mesh + sum_j eps_j modes[j]`` plus a rigid shift of the window drawn from what the
  modes leave of g's covariance (``cov_g - sum_j m_jg m_jg^T``, clipped to PSD), so g's sampled
  marginal is its published covariance;
- with the covariance only: the mean window rigidly shifted by ``delta ~ N(0, cov_g)`` (a
  sheet's neighbouring vertices move together: a vertex inside the sheet then always has a
  neighbour in reach, one on the free edge does not).

The miss probability of a grasp vertex is the share of samples that miss.

Expected gain (``sample_gains``): each candidate pull predicted on each coherent sample, by
linearity from one relaxation of the mean and the modes per distinct grasp vertex; in a sample
the gripper may close on another vertex than the planned one (``nearest``), as the simulator's
does on the true sheet.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tissue_contract.grid import COLS, DTYPE, NUM_VERTICES, REFERENCE, ROWS
from tissue_contract.target import Target
from tissue_model.exposure import Raster, exposure_batch_planar
from tissue_model.physics import LinearPulls, Relaxation, patch_responses, relax_held_by

from . import fast, fast_pulls

MISS_WINDOW = 3
"""Grid steps around the grasp vertex searched for a vertex within the grasp tolerance."""

NEAREST_WINDOW = 6
"""Grid steps around the grasp vertex searched for a sample's vertex nearest the grasp point
(``sample_gains``); a fold brings another layer within reach a few rows away."""

_BOUNDARY = np.zeros((ROWS, COLS), dtype=bool)
_BOUNDARY[[0, -1]] = True
_BOUNDARY[:, [0, -1]] = True
_BOUNDARY = _BOUNDARY.reshape(-1)
_REFERENCE_PLANAR = np.ascontiguousarray(np.moveaxis(REFERENCE, -1, 0))


@dataclass(frozen=True)
class Samples:
    """Standard normal draws shared by every candidate of one plan (common random numbers)."""

    eps: np.ndarray | None
    """(S, r) mode weights, or None without modes."""
    shift: np.ndarray
    """(S, 2) standard normals for the rigid window shifts."""


def draw_samples(rng: np.random.Generator, count: int, rank: int) -> Samples:
    """Draw after the candidates (so the candidates do not depend on the uncertainty)."""
    eps = rng.standard_normal((count, rank)) if rank else None
    return Samples(eps=eps, shift=rng.standard_normal((count, 2)))


def window_indices(vertices: np.ndarray, half: int = MISS_WINDOW) -> np.ndarray:
    """(G, (2 half + 1)^2) vertex indices of the grid window around each vertex, clipped at the
    border (a clipped index repeats, which leaves a minimum distance unchanged)."""
    v = np.asarray(vertices, dtype=np.intp).reshape(-1)
    steps = np.arange(-half, half + 1)
    rows = np.clip(v[:, None] // COLS + steps, 0, ROWS - 1)
    cols = np.clip(v[:, None] % COLS + steps, 0, COLS - 1)
    return (rows[:, :, None] * COLS + cols[:, None, :]).reshape(v.size, -1)


def _psd_sqrt2(cov: np.ndarray) -> np.ndarray:
    """(G, 2, 2) lower Cholesky factors of (G, 3) (xx, xy, yy) covariances, clipped to PSD."""
    c = np.asarray(cov, dtype=np.float64)
    mat = np.stack([np.stack([c[:, 0], c[:, 1]], -1), np.stack([c[:, 1], c[:, 2]], -1)], -2)
    w, v = np.linalg.eigh(mat)
    return v * np.sqrt(np.maximum(w, 0.0))[:, None, :]  # (v sqrt(w)) (v sqrt(w))^T = cov


def miss_flags(mesh: np.ndarray, vertices: np.ndarray, samples: Samples, tolerance: float,
               covariance: np.ndarray | None, modes: np.ndarray | None) -> np.ndarray:
    """(G, S) bool: whether a grasp at each vertex's estimated position misses each sample."""
    v = np.asarray(vertices, dtype=np.intp).reshape(-1)
    flat = np.asarray(mesh, dtype=np.float32).reshape(NUM_VERTICES, 2)
    win = window_indices(v)  # (G, W)
    count = samples.shift.shape[0]
    # Offsets of the window's vertices from the grasp point (the grasp vertex's mean position),
    # coordinate axis first: (1, 2, G, W).
    rel = np.moveaxis(flat[win] - flat[v][:, None, :], -1, 0)[None]
    residual = None
    if covariance is not None:
        residual = np.asarray(covariance, dtype=np.float64).reshape(NUM_VERTICES, 3)[v].copy()
    if modes is not None and samples.eps is not None:
        m = np.asarray(modes, dtype=np.float32).reshape(-1, NUM_VERTICES, 2)
        mw = np.moveaxis(m, -1, 1)[:, :, win].reshape(m.shape[0], -1)  # (r, 2 * G * W)
        rel = rel + (samples.eps.astype(np.float32) @ mw).reshape(count, 2, *win.shape)
        if residual is not None:
            mg = m[:, v].astype(np.float64)  # (r, G, 2)
            residual -= np.stack([(mg[..., 0] ** 2).sum(0), (mg[..., 0] * mg[..., 1]).sum(0),
                                  (mg[..., 1] ** 2).sum(0)], axis=-1)
    else:
        rel = np.broadcast_to(rel, (count, *rel.shape[1:]))
    if residual is not None:
        shift = np.einsum("gij,sj->sig", _psd_sqrt2(residual), samples.shift).astype(np.float32)
        rel = rel + shift[..., None]  # (S, 2, G, W)
    d2 = rel[:, 0] ** 2 + rel[:, 1] ** 2  # (S, G, W)
    nearest = d2.argmin(-1)
    far = np.take_along_axis(d2, nearest[..., None], -1)[..., 0] > np.float32(tolerance) ** 2
    # Off the sheet, the nearest vertex is on the sheet's boundary; an inner vertex on the
    # window's border means the point lies beyond the window, still over the sheet.
    return (far & _BOUNDARY[win[np.arange(v.size), nearest]]).T


def sample_meshes(mesh: np.ndarray, modes: np.ndarray, eps: np.ndarray) -> np.ndarray:
    """(S, 2, ROWS, COLS) float32 planar coherent samples ``mesh + eps @ modes``."""
    planar = np.moveaxis(np.asarray(mesh, dtype=np.float32), -1, 0)
    m = np.moveaxis(np.asarray(modes, dtype=np.float32), -1, 1).reshape(modes.shape[0], -1)
    out = (eps.astype(np.float32) @ m).reshape(eps.shape[0], 2, ROWS, COLS)
    out += planar
    return out


def sample_gains(mesh: np.ndarray, modes: np.ndarray, eps: np.ndarray, grasp: np.ndarray,
                 disp: np.ndarray, miss: np.ndarray, target: Target, relaxation: Relaxation,
                 raster: Raster, nearest: bool = False) -> np.ndarray:
    """(K, S) exposure gain of each pull (grasp (K,), disp (K, 2)) over the no-op in each
    coherent sample ``mesh + eps[s] @ modes`` (eps (S, r)); a pull that misses a sample (miss
    (K, S)) leaves it as it is (gain 0).

    The pull grasps at the mean's position of its grasp vertex g. In each sample it moves the
    patch of g (``nearest`` False) or, as the simulator's gripper does, of the sample's vertex u
    nearest the grasp point (``nearest``: near the free edge, or on a fold, that is another
    vertex), and relaxes holding g's patch: ``R_g(x_s - REF) + d R_u(w_u)``. Holding u's patch
    instead gave the same recovery, misses and no-ops in ``beyond_edge`` (4 planner seeds x 200
    episodes, BENCHMARKS.md) and costs a relaxation per distinct u. By linearity
    ``R_g(x_s - REF) = R_g(mesh - REF) + sum_j eps_sj R_g(mode_j)``, so each distinct grasp
    vertex relaxes the mean and the r modes once, whatever S."""
    return SampledPulls(mesh, modes, eps, target, relaxation, raster, nearest).gains(grasp, disp,
                                                                                   miss)


class SampledPulls:
    """``sample_gains`` for several batches of pulls on the same samples: the samples' exposures
    and each grasp vertex's relaxed mean and modes are computed once.

    ``linear``: the planner's ``LinearPulls`` of the same mesh, whose relaxed mean per grasp
    vertex (``R_g(mesh - REF) + REF``, the same float32 operations) is reused here, so only the
    modes are relaxed; ``current``: the samples' exposures, if already computed (the planner
    scores them in the same call as its candidates on the mean)."""

    def __init__(self, mesh: np.ndarray, modes: np.ndarray, eps: np.ndarray, target: Target,
                 relaxation: Relaxation, raster: Raster, nearest: bool = False,
                 linear: LinearPulls | None = None, current: np.ndarray | None = None,
                 fast_scoring: bool = False) -> None:
        self.mesh, self.modes = mesh, modes
        self.eps = np.asarray(eps, dtype=DTYPE)
        self.target, self.relaxation, self.raster, self.nearest = target, relaxation, raster, nearest
        self.fast_scoring = fast_scoring
        """Score with ``tissue_planner.fast``'s kernels (the same numbers, no states made)."""
        self.sampled = sample_meshes(mesh, modes, self.eps)  # (S, 2, ROWS, COLS)
        if current is not None:
            self.current = np.asarray(current, dtype=np.float64)
        elif fast_scoring:
            self.current = fast.exposures(self.sampled, target, raster)
        else:
            self.current = exposure_batch_planar(self.sampled, target, raster)
        self._linear = linear
        self._bases: dict[int, np.ndarray] = {}
        self._parts: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        """fast_scoring: per vertex its relaxed modes (r, 2, ROWS, COLS) and relaxed mean, of
        which ``_block`` makes its bases when they are scored (so they stay in cache)."""

    def _relaxed(self, vertices: np.ndarray) -> None:
        """Cache ``R_g(x_s - REF) + REF`` (S, 2, ROWS, COLS) for the vertices not seen yet (with
        ``fast_scoring`` their parts: ``_block`` makes them with the same operations)."""
        known = self._parts if self.fast_scoring else self._bases
        new = np.array([v for v in vertices if int(v) not in known], dtype=np.intp)
        if new.size == 0:
            return
        rank, count = self.modes.shape[0], self.eps.shape[0]
        means = None if self._linear is None else self._linear.bases(new)
        # One relaxation call for all: per distinct vertex the mean's offset (unless the
        # planner's LinearPulls has it), then the r modes.
        first = 0 if means is not None else 1
        fields = np.empty((new.size, rank + first, 2, ROWS, COLS), dtype=DTYPE)
        if means is None:
            fields[:, 0] = np.moveaxis(self.mesh, -1, 0) - _REFERENCE_PLANAR
        fields[:, first:] = np.moveaxis(self.modes, -1, 1)
        relax_held_by(fields.reshape(-1, 2, ROWS, COLS), np.repeat(new, rank + first),
                      self.relaxation, relax=fast_pulls.relax_fields if self.fast_scoring else None)
        mean = fields[:, 0] + _REFERENCE_PLANAR if means is None else means
        if self.fast_scoring:
            for slot, v in enumerate(new):
                self._parts[int(v)] = (fields[slot, first:], mean[slot])
            return
        bases = np.matmul(self.eps, fields[:, first:].reshape(new.size, rank, -1))  # (G, S, 2RC)
        bases = bases.reshape(new.size, count, 2, ROWS, COLS)
        bases += mean[:, None]
        for v, b in zip(new, bases):
            self._bases[int(v)] = b

    def _block(self, vertex: int) -> np.ndarray:
        """fast_scoring: vertex's bases (S, 2, ROWS, COLS), as ``_relaxed`` makes them: the
        same matrix product (one vertex's slice of the batched one) and the same sum."""
        modes, mean = self._parts[vertex]
        block = np.matmul(self.eps, modes.reshape(modes.shape[0], -1))
        block = block.reshape(self.eps.shape[0], 2, ROWS, COLS)
        block += mean
        return block

    def gains(self, grasp: np.ndarray, disp: np.ndarray, miss: np.ndarray) -> np.ndarray:
        """(K, S): see ``sample_gains``."""
        return self.gains_and_exposures(grasp, disp, miss)[0]

    def gains_and_exposures(self, grasp: np.ndarray, disp: np.ndarray, miss: np.ndarray,
                            extra: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """``gains``, and the exposures of ``extra`` planar states (E, 2, ROWS, COLS), scored
        in the same call (an exposure call has a fixed cost); (0,) without them."""
        grasp = np.asarray(grasp, dtype=np.intp)
        count = self.eps.shape[0]
        self._relaxed(np.unique(grasp))
        if self.fast_scoring:
            return self._fast_gains_and_exposures(grasp, disp, miss, extra)
        more = 0 if extra is None else extra.shape[0]
        everything = np.empty((grasp.size * count + more, 2, ROWS, COLS), dtype=DTYPE)
        states = everything[:grasp.size * count].reshape(grasp.size, count, 2, ROWS, COLS)
        for k, v in enumerate(grasp):
            states[k] = self._bases[int(v)]
        if extra is not None:
            everything[grasp.size * count:] = extra
        response = patch_responses(self.relaxation)
        d = np.asarray(disp, dtype=DTYPE)[:, :, None, None]  # (K, 2, 1, 1)
        if self.nearest:  # the (pull, sample) pairs whose gripper closes on another vertex
            point = np.asarray(self.mesh, dtype=DTYPE).reshape(NUM_VERTICES, 2)[grasp]  # (K, 2)
            win = window_indices(grasp, NEAREST_WINDOW)  # (K, W)
            pos = self.sampled.reshape(count, 2, NUM_VERTICES)[:, :, win]  # (S, 2, K, W)
            d2 = (pos[:, 0] - point[:, 0, None]) ** 2 + (pos[:, 1] - point[:, 1, None]) ** 2
            patch = np.take_along_axis(win, d2.argmin(-1).T, axis=1)  # (K, S)
            k, j = np.nonzero(patch != grasp[:, None])
            other = states[k, j] + response[patch[k, j]][:, None] * d[k]
        states += response[grasp][:, None, None] * d[:, None]
        if self.nearest:
            states[k, j] = other
        exposures = exposure_batch_planar(everything, self.target, self.raster)
        predicted = exposures[:grasp.size * count].reshape(grasp.size, count)
        return (np.where(miss, 0.0, predicted - self.current[None, :]),
                exposures[grasp.size * count:])

    def _fast_gains_and_exposures(self, grasp: np.ndarray, disp: np.ndarray, miss: np.ndarray,
                                  extra: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        """``gains_and_exposures`` by ``tissue_planner.fast``: each (pull, sample) state is
        ``base + response[u] * d`` (u the grasp vertex, or with ``nearest`` the sample's vertex
        nearest the grasp point: for u = g that is the grasp's own response), its exposure
        computed from those parts without the state being made. The same numbers, bit for bit."""
        count = self.eps.shape[0]
        if self.nearest:
            point = np.asarray(self.mesh, dtype=DTYPE).reshape(NUM_VERTICES, 2)[grasp]  # (K, 2)
            patch = fast_pulls.nearest_patches(self.sampled.reshape(count, 2, NUM_VERTICES), point,
                                         window_indices(grasp, NEAREST_WINDOW))  # (K, S)
        else:
            patch = np.broadcast_to(grasp[:, None], (grasp.size, count))
        d = np.asarray(disp, dtype=DTYPE).reshape(-1, 2)
        response = patch_responses(self.relaxation)
        predicted = np.empty((grasp.size, count))
        # One grasp vertex at a time: its bases (S states, 460 kB at 64 samples) are made and
        # scored while in cache.
        for v in np.unique(grasp):
            rows = np.flatnonzero(grasp == v)
            predicted[rows] = fast.exposures(
                self._block(int(v)), self.target, self.raster, np.tile(np.arange(count), rows.size),
                response, patch[rows].reshape(-1), np.repeat(d[rows], count, axis=0)
            ).reshape(rows.size, count)
        extra_exposures = (np.empty(0) if extra is None
                           else fast.exposures(extra, self.target, self.raster))
        return np.where(miss, 0.0, predicted - self.current[None, :]), extra_exposures
