"""Grid geometry of the sheet: the one source of truth for vertex layout and triangulation.

The sheet is a ROWS x COLS grid of vertices over the unit square. Vertex (row i, column j)
has flat index ``k = COLS * i + j`` and reference position ``(x, y) = (j, i) * SPACING``.
Row 0 (y = 0) is attached to the underlying tissue (pinned); the top row (y = 1) is the
free edge. A state is a ``(ROWS, COLS, 2)`` float32 array of positions.
"""
from __future__ import annotations

import numpy as np

ROWS = 30
COLS = 30
NUM_VERTICES = ROWS * COLS
STATE_DIM = 2 * NUM_VERTICES
"""Coordinates of a flat state (x0, y0, x1, y1, ...)."""
SPACING = 1.0 / (COLS - 1)
PINNED_ROW = 0

DTYPE = np.float32


def vertex_index(row: int, col: int) -> int:
    """Flat index of vertex (row, col)."""
    return COLS * row + col


def _reference() -> np.ndarray:
    rows, cols = np.meshgrid(np.arange(ROWS), np.arange(COLS), indexing="ij")
    ref = np.stack([cols * SPACING, rows * SPACING], axis=-1).astype(DTYPE)
    ref.setflags(write=False)
    return ref


REFERENCE: np.ndarray = _reference()
"""Undeformed positions, shape (ROWS, COLS, 2), read-only."""


def _triangles() -> np.ndarray:
    # Two triangles per cell, split along the (i, j)-(i+1, j+1) diagonal.
    i, j = np.meshgrid(np.arange(ROWS - 1), np.arange(COLS - 1), indexing="ij")
    a = (COLS * i + j).ravel()
    b, c, d = a + 1, a + COLS, a + COLS + 1
    tris = np.concatenate([np.stack([a, b, d], 1), np.stack([a, d, c], 1)]).astype(np.intp)
    tris.setflags(write=False)
    return tris


TRIANGLES: np.ndarray = _triangles()
"""Vertex indices of the sheet's triangles, shape (2 * (ROWS-1) * (COLS-1), 3)."""


def _neighbour_count() -> np.ndarray:
    count = np.full((ROWS, COLS), 4.0, dtype=DTYPE)
    count[0, :] -= 1
    count[-1, :] -= 1
    count[:, 0] -= 1
    count[:, -1] -= 1
    count.setflags(write=False)
    return count


NEIGHBOUR_COUNT: np.ndarray = _neighbour_count()
"""Number of 4-neighbours of each vertex (2 at corners, 3 on edges, 4 inside)."""
