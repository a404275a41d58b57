"""The sheet's deformation model: patch pulls followed by Laplacian (Jacobi) relaxation.

One model serves the simulator (one state, the episode's true relaxation parameters) and the
planner (a batch of candidate pulls, nominal parameters). All arrays are float32.

A pull grasps vertex ``g`` and moves it by ``d``. Every free vertex moves by ``w * d`` with
``w = exp(-r^2 / (2 * radius^2))``, ``r`` its distance to ``g`` in the *reference* grid (the
tissue's material coordinates). Then vertices with ``w > HOLD_WEIGHT`` (the gripper's patch)
and the pinned row are held while the others relax for ``steps`` Jacobi steps of
``u <- u + alpha * (mean of 4-neighbours of u - u)`` on the displacement ``u = x - REFERENCE``.
The pinned row never moves.

With the held set fixed by ``g``, relaxation is linear, so a pull's result is
``R_g(state - REFERENCE) + d * R_g(w_g)`` (``R_g`` the relaxation that holds g's patch).
``LinearPulls`` uses this for many pulls of one state: ``R_g(w_g)`` is precomputed once
per relaxation for every grasp vertex (``patch_responses``) and ``R_g(state)`` is relaxed once
per distinct grasp vertex, not per pull. It equals ``pull_batch`` within float32 rounding;
``pull_batch`` (what the simulator runs) keeps the direct computation.
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from tissue_contract.grid import (COLS, DTYPE, NEIGHBOUR_COUNT, NUM_VERTICES, PINNED_ROW,
                                  REFERENCE, ROWS)

PULL_RADIUS = 0.10
"""Falloff scale of a pull's patch, in reference units."""
HOLD_WEIGHT = 0.6
"""Vertices whose pull weight exceeds this are held by the gripper during relaxation."""
MAX_PULL_DISPLACEMENT = 0.30
"""Longest pull the simulator accepts; the planner's proposals stay below it."""


@dataclass(frozen=True)
class Relaxation:
    """Relaxation parameters: Jacobi step size and number of steps."""

    alpha: float
    steps: int


NOMINAL_RELAXATION = Relaxation(alpha=0.25, steps=10)
"""What a planner assumes: the middle of the simulator's alpha ~ U(0.15, 0.35), steps in 5..15."""

_NOT_PINNED = np.ones((ROWS, COLS), dtype=DTYPE)
_NOT_PINNED[PINNED_ROW, :] = 0.0
_INV_NEIGHBOURS = (1.0 / NEIGHBOUR_COUNT).astype(DTYPE)

# Relaxation runs on fields padded by one zero vertex on every side and flattened, so each
# neighbour of every vertex is one contiguous shifted slice of the same buffer (contiguous
# float32 loops, no per-axis bookkeeping), in chunks that keep a chunk's buffers in L2 cache.
_PADDED_COLS = COLS + 2
_PADDED_SIZE = (ROWS + 2) * _PADDED_COLS
_RELAX_CHUNK = 32
"""Fields relaxed together: 32 fields x 2 coordinates x 4 buffers is about 1 MB."""


def pull_weights(grasp_vertices: np.ndarray, radius: float | np.ndarray = PULL_RADIUS) -> np.ndarray:
    """Gaussian patch weights, shape (B, ROWS, COLS), zero on the pinned row.

    ``radius`` is a scalar or one value per grasp.
    """
    grasp = np.asarray(grasp_vertices, dtype=np.intp).reshape(-1)
    ref = REFERENCE.reshape(NUM_VERTICES, 2)
    centre = ref[grasp]  # (B, 2)
    r2 = ((REFERENCE[None] - centre[:, None, None, :]) ** 2).sum(-1)
    radius = np.asarray(radius, dtype=DTYPE).reshape(-1, 1, 1)
    return (np.exp(-r2 / (2.0 * radius**2)) * _NOT_PINNED).astype(DTYPE)


def held_mask(weights: np.ndarray) -> np.ndarray:
    """The vertices pulls hold, (B, ROWS, COLS) bool: each pull's patch (its weights
    ``> HOLD_WEIGHT``) and the pinned row."""
    held = weights > HOLD_WEIGHT
    held[:, PINNED_ROW, :] = True
    return held


def _relax_fields(fields: np.ndarray, free: np.ndarray, alpha: np.ndarray, steps: np.ndarray) -> None:
    """Relax planar fields in place: fields (B, C, ROWS, COLS) float32 (C coordinates sharing one
    held set), free (B, ROWS, COLS) float32 (1 = free), alpha (B,) float32, steps (B,) int.

    Element for element the same float32 operations, in the same order, as the textbook step
    ``u <- (1 - a) u + (a / n) * (((up + down) + left) + right)`` (a = alpha on free vertices
    that still step, else 0): results do not depend on the batch or its chunking.
    """
    batch, channels = fields.shape[:2]
    for start in range(0, batch, _RELAX_CHUNK):
        chunk = slice(start, min(start + _RELAX_CHUNK, batch))
        n = chunk.stop - chunk.start
        chunk_steps = steps[chunk]
        total = int(chunk_steps.max(initial=0))
        if total == 0:
            continue
        padded = np.zeros((n, channels, ROWS + 2, _PADDED_COLS), dtype=DTYPE)
        padded[:, :, 1:-1, 1:-1] = fields[chunk]
        flat = padded.reshape(-1)
        sums = np.zeros_like(padded)
        inner = sums.reshape(-1)[_PADDED_COLS:-_PADDED_COLS]
        up, down = flat[:-2 * _PADDED_COLS], flat[2 * _PADDED_COLS:]
        left = flat[_PADDED_COLS - 1:-_PADDED_COLS - 1]
        right = flat[_PADDED_COLS + 1:flat.size - _PADDED_COLS + 1]
        # gain and keep are 0 on the padding, so it stays 0 (its neighbour sums are discarded).
        gain = np.zeros((n, 1, ROWS + 2, _PADDED_COLS), dtype=DTYPE)
        keep = np.zeros_like(gain)
        for k in range(total):
            if k == 0 or (chunk_steps == k).any():  # the set of fields still stepping changed
                scaled = free[chunk] * (alpha[chunk] * (chunk_steps > k)).astype(DTYPE)[:, None, None]
                gain[:, 0, 1:-1, 1:-1] = scaled * _INV_NEIGHBOURS
                keep[:, 0, 1:-1, 1:-1] = 1.0 - scaled
            np.add(up, down, out=inner)
            inner += left
            inner += right
            sums *= gain
            padded *= keep
            padded += sums
        fields[chunk] = padded[:, :, 1:-1, 1:-1]


RelaxFields = Callable[[np.ndarray, np.ndarray, np.ndarray, np.ndarray], None]
"""A relaxation kernel with ``_relax_fields``' contract (fields, free, alpha, steps), in place:
``_relax_fields`` itself, or one proven bit-identical to it (the planner's compiled one,
``tissue_planner.fast_pulls.relax_fields``)."""


def relax(displacement: np.ndarray, held: np.ndarray, alpha: np.ndarray | float,
          steps: np.ndarray | int, kernel: RelaxFields | None = None) -> np.ndarray:
    """Relax a batch of displacement fields in place and return it.

    displacement: (B, ROWS, COLS, 2) float32, modified in place.
    held: (B, ROWS, COLS) bool, vertices that keep their displacement (pinned row included by
        the caller).
    alpha, steps: scalars or one value per batch element; element b takes ``steps[b]`` steps.
    kernel: the relaxation kernel (default ``_relax_fields``; see ``RelaxFields``).
    """
    batch = displacement.shape[0]
    alpha = np.broadcast_to(np.asarray(alpha, dtype=DTYPE), (batch,))
    steps = np.broadcast_to(np.asarray(steps, dtype=np.intp), (batch,))
    free = (~held).astype(DTYPE)
    (kernel or _relax_fields)(np.moveaxis(displacement, -1, 1), free, alpha, steps)
    return displacement


def pull_batch(state: np.ndarray, grasp_vertices: np.ndarray, displacements: np.ndarray,
               relaxation: Relaxation, radius: float = PULL_RADIUS) -> np.ndarray:
    """Apply B candidate pulls to one state; returns the B resulting states (B, ROWS, COLS, 2).

    grasp_vertices: (B,) flat vertex indices; displacements: (B, 2).
    """
    state = np.asarray(state, dtype=DTYPE)
    disp = np.asarray(displacements, dtype=DTYPE).reshape(-1, 2)
    weights = pull_weights(grasp_vertices, radius)
    batch = weights.shape[0]
    # Planar (B, 2, ROWS, COLS) so every loop runs over whole contiguous fields.
    offset = np.moveaxis(state - REFERENCE, -1, 0)
    u = offset[None] + weights[:, None] * disp[:, :, None, None]
    _relax_fields(u, (~held_mask(weights)).astype(DTYPE),
                  np.full(batch, relaxation.alpha, dtype=DTYPE), np.full(batch, relaxation.steps))
    out = np.empty((batch, ROWS, COLS, 2), dtype=DTYPE)
    np.add(np.moveaxis(u, 1, -1), REFERENCE, out=out)
    return out


def pull(state: np.ndarray, grasp_vertex: int, displacement: np.ndarray, relaxation: Relaxation,
         radius: float = PULL_RADIUS) -> np.ndarray:
    """Apply one pull to one state; returns the new (ROWS, COLS, 2) state."""
    return pull_batch(state, np.array([grasp_vertex]), np.asarray(displacement)[None], relaxation,
                      radius)[0]


@lru_cache(maxsize=8)
def _free_masks(radius: float) -> np.ndarray:
    """(NUM_VERTICES, ROWS, COLS) float32: 1 where a pull grasping that vertex lets go."""
    free = (~held_mask(pull_weights(np.arange(NUM_VERTICES), radius))).astype(DTYPE)
    free.setflags(write=False)
    return free


@lru_cache(maxsize=8)
def patch_responses(relaxation: Relaxation, radius: float = PULL_RADIUS) -> np.ndarray:
    """``R_g(w_g)`` for every grasp vertex g: (NUM_VERTICES, ROWS, COLS) float32, read-only.

    A pull (g, d) of any state adds ``d * patch_responses(...)[g]`` to ``R_g(state - REFERENCE)``.
    Cached per (relaxation, radius): about 20 ms once.
    """
    weights = pull_weights(np.arange(NUM_VERTICES), radius)
    fields = weights[:, None].copy()
    _relax_fields(fields, _free_masks(radius), np.full(NUM_VERTICES, relaxation.alpha, dtype=DTYPE),
                  np.full(NUM_VERTICES, relaxation.steps))
    response = fields[:, 0]
    response.setflags(write=False)
    return response


def relaxed_offsets(state: np.ndarray, grasp_vertices: np.ndarray, relaxation: Relaxation,
                    radius: float = PULL_RADIUS, relax: RelaxFields | None = None) -> np.ndarray:
    """``R_g(state - REFERENCE)`` for each grasp vertex g: (G, 2, ROWS, COLS) float32, planar.

    The part of a pull's result that does not depend on its displacement. ``relax``: the kernel
    (default ``_relax_fields``).
    """
    grasp = np.asarray(grasp_vertices, dtype=np.intp).reshape(-1)
    offset = np.moveaxis(np.asarray(state, dtype=DTYPE) - REFERENCE, -1, 0)
    fields = np.broadcast_to(offset, (grasp.size, *offset.shape)).copy()
    (relax or _relax_fields)(fields, _free_masks(radius)[grasp],
                             np.full(grasp.size, relaxation.alpha, dtype=DTYPE),
                             np.full(grasp.size, relaxation.steps))
    return fields


_REFERENCE_PLANAR = np.ascontiguousarray(np.moveaxis(REFERENCE, -1, 0))


class LinearPulls:
    """Many pulls of one state, by linearity: ``R_g(state - REFERENCE)`` is relaxed once per
    distinct grasp vertex here, and each pull's result is that plus ``d * R_g(w_g)``
    (``patch_responses``). Equal to ``pull_batch`` within float32 rounding.
    """

    def __init__(self, state: np.ndarray, grasp_vertices: np.ndarray, relaxation: Relaxation,
                 radius: float = PULL_RADIUS, relax: RelaxFields | None = None) -> None:
        self.grasp_vertices = np.asarray(grasp_vertices, dtype=np.intp).reshape(-1)
        self._distinct, self._which = np.unique(self.grasp_vertices, return_inverse=True)
        # Positions without the displacement's part, once per distinct grasp vertex.
        self._bases = relaxed_offsets(state, self._distinct, relaxation, radius, relax)
        self._bases += _REFERENCE_PLANAR
        self._responses = patch_responses(relaxation, radius)

    def bases(self, vertices: np.ndarray) -> np.ndarray | None:
        """``R_g(state - REFERENCE) + REFERENCE`` (G, 2, ROWS, COLS) planar for grasp vertices
        g of this batch (what every pull of g adds its displacement's part to); None if one
        of ``vertices`` is not a grasp vertex here."""
        v = np.asarray(vertices, dtype=np.intp).reshape(-1)
        slot = np.minimum(np.searchsorted(self._distinct, v), self._distinct.size - 1)
        if not np.array_equal(self._distinct[slot], v):
            return None
        return self._bases[slot]

    def parts(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """What every state is made of: the bases ``R_g(state - REFERENCE) + REFERENCE``
        (G, 2, ROWS, COLS) of the distinct grasp vertices, each pull's base (N,) and the patch
        responses (NUM_VERTICES, ROWS, COLS): pull k's state is ``bases[which[k]] +
        responses[grasp_vertices[k]] * d_k`` (float32), what ``states`` computes. Read-only
        views (for a consumer that scores states without making them)."""
        bases, which = self._bases.view(), self._which.view()
        bases.setflags(write=False)
        which.setflags(write=False)
        return bases, which, self._responses

    def states(self, displacements: np.ndarray, index: slice | np.ndarray = slice(None),
               planar: bool = False, out: np.ndarray | None = None) -> np.ndarray:
        """States after the pulls ``grasp_vertices[index]`` (a slice or pull indices) with
        ``displacements`` (one per pull of ``index``): (n, ROWS, COLS, 2), or with ``planar``
        (n, 2, ROWS, COLS), written to ``out`` if given (planar only)."""
        disp = np.asarray(displacements, dtype=DTYPE).reshape(-1, 2)
        out = np.multiply(self._responses[self.grasp_vertices[index]][:, None],
                          disp[:, :, None, None], out=out)
        out += self._bases[self._which[index]]
        return out if planar else np.ascontiguousarray(np.moveaxis(out, 1, -1))


def nearest_vertex(state: np.ndarray, point: np.ndarray) -> tuple[int, float]:
    """The vertex of ``state`` nearest to a world point, and its distance."""
    flat = np.asarray(state, dtype=np.float64).reshape(NUM_VERTICES, 2)
    dist2 = ((flat - np.asarray(point, dtype=np.float64)) ** 2).sum(-1)
    k = int(np.argmin(dist2))
    return k, float(np.sqrt(dist2[k]))


def relax_held_by(fields: np.ndarray, grasp_vertex: int | np.ndarray, relaxation: Relaxation,
                  radius: float = PULL_RADIUS, relax: RelaxFields | None = None) -> np.ndarray:
    """Relax planar displacement fields (B, 2, ROWS, COLS) float32 in place, holding what a pull
    of ``grasp_vertex`` holds: the linear map ``R_g`` of every pull of that vertex (estimators
    push a state's mean and covariance factor through it). ``grasp_vertex``: one vertex for all
    fields, or (B,) one per field; ``relax``: the kernel (default ``_relax_fields``). Returns
    ``fields``."""
    batch = fields.shape[0]
    if np.ndim(grasp_vertex) == 0:
        free = np.broadcast_to(_free_masks(radius)[int(grasp_vertex)], (batch, ROWS, COLS))
    else:
        free = _free_masks(radius)[np.asarray(grasp_vertex, dtype=np.intp).reshape(batch)]
    (relax or _relax_fields)(fields, free, np.full(batch, relaxation.alpha, dtype=DTYPE),
                             np.full(batch, relaxation.steps))
    return fields
