"""The sheet's deformation model: patch pulls followed by Laplacian (Jacobi) relaxation.

One model serves the simulator (one state, the episode's true relaxation parameters) and the
planner (a batch of candidate pulls, nominal parameters). All arrays are float32.

A pull grasps vertex ``g`` and moves it by ``d``. Every free vertex moves by ``w * d`` with
``w = exp(-r^2 / (2 * radius^2))``, ``r`` its distance to ``g`` in the *reference* grid (the
tissue's material coordinates). Then vertices with ``w > HOLD_WEIGHT`` (the gripper's patch)
and the pinned row are held while the others relax for ``steps`` Jacobi steps of
``u <- u + alpha * (mean of 4-neighbours of u - u)`` on the displacement ``u = x - REFERENCE``.
The pinned row never moves.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .grid import COLS, DTYPE, NEIGHBOUR_COUNT, NUM_VERTICES, PINNED_ROW, REFERENCE, ROWS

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
_INV_NEIGHBOURS = (1.0 / NEIGHBOUR_COUNT)[..., None].astype(DTYPE)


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


def relax(displacement: np.ndarray, held: np.ndarray, alpha: np.ndarray | float,
          steps: np.ndarray | int) -> np.ndarray:
    """Relax a batch of displacement fields in place and return it.

    displacement: (B, ROWS, COLS, 2) float32, modified in place.
    held: (B, ROWS, COLS) bool, vertices that keep their displacement (pinned row included by
        the caller).
    alpha, steps: scalars or one value per batch element; element b takes ``steps[b]`` steps.
    """
    u = displacement
    batch = u.shape[0]
    alpha = np.broadcast_to(np.asarray(alpha, dtype=DTYPE), (batch,))
    steps = np.broadcast_to(np.asarray(steps, dtype=np.intp), (batch,))
    free = (~held).astype(DTYPE)[..., None]
    total_steps = int(steps.max(initial=0))
    uniform_steps = bool((steps == total_steps).all())
    neighbour_sum = np.empty_like(u)
    for k in range(total_steps):
        if k == 0 or not uniform_steps:
            # u <- keep * u + gain * neighbour_sum, the Jacobi step with free/active folded in.
            scaled = free * (alpha * (steps > k)).astype(DTYPE)[:, None, None, None]
            gain = scaled * _INV_NEIGHBOURS
            keep = 1.0 - scaled
        neighbour_sum[:, 1:] = u[:, :-1]
        neighbour_sum[:, 0] = 0.0
        neighbour_sum[:, :-1] += u[:, 1:]
        neighbour_sum[:, :, 1:] += u[:, :, :-1]
        neighbour_sum[:, :, :-1] += u[:, :, 1:]
        neighbour_sum *= gain
        u *= keep
        u += neighbour_sum
    return u


def pull_batch(state: np.ndarray, grasp_vertices: np.ndarray, displacements: np.ndarray,
               relaxation: Relaxation, radius: float = PULL_RADIUS) -> np.ndarray:
    """Apply B candidate pulls to one state; returns the B resulting states (B, ROWS, COLS, 2).

    grasp_vertices: (B,) flat vertex indices; displacements: (B, 2).
    """
    state = np.asarray(state, dtype=DTYPE)
    disp = np.asarray(displacements, dtype=DTYPE).reshape(-1, 2)
    weights = pull_weights(grasp_vertices, radius)
    u = (state - REFERENCE)[None] + weights[..., None] * disp[:, None, None, :]
    held = weights > HOLD_WEIGHT
    held[:, PINNED_ROW, :] = True
    relax(u, held, relaxation.alpha, relaxation.steps)
    u += REFERENCE
    return u


def pull(state: np.ndarray, grasp_vertex: int, displacement: np.ndarray, relaxation: Relaxation,
         radius: float = PULL_RADIUS) -> np.ndarray:
    """Apply one pull to one state; returns the new (ROWS, COLS, 2) state."""
    return pull_batch(state, np.array([grasp_vertex]), np.asarray(displacement)[None], relaxation,
                      radius)[0]


def nearest_vertex(state: np.ndarray, point: np.ndarray) -> tuple[int, float]:
    """The vertex of ``state`` nearest to a world point, and its distance."""
    flat = np.asarray(state, dtype=np.float64).reshape(NUM_VERTICES, 2)
    dist2 = ((flat - np.asarray(point, dtype=np.float64)) ** 2).sum(-1)
    k = int(np.argmin(dist2))
    return k, float(np.sqrt(dist2[k]))
