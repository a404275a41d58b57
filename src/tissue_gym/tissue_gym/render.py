"""A top-down picture of the sheet over its target, uint8 RGB, in plain numpy (no GL).

The sheet is drawn as its mesh upsampled bilinearly in the material coordinates (each cell
split into ``k x k`` sub-cells, ``k`` chosen so neighbouring samples lie well under a pixel
apart even where a pull stretched the sheet 2x) and splatted on the pixel grid: covered pixels
are tissue-coloured, the target's exposed pixels green, its covered pixels dark red. The view is
the sensor faults' ``WORKSPACE`` (where the sheet, its pulls and outliers lie), y up.
"""
from __future__ import annotations

from functools import lru_cache

import numpy as np

from tissue_contract.grid import COLS, ROWS
from tissue_contract.kernels import single_blas_thread
from tissue_contract.target import Target
from tissue_sim.faults import WORKSPACE

BACKGROUND = np.array([24, 24, 32], dtype=np.uint8)
TISSUE = np.array([222, 140, 130], dtype=np.uint8)
TARGET_EXPOSED = np.array([40, 200, 80], dtype=np.uint8)
TARGET_COVERED = np.array([150, 40, 40], dtype=np.uint8)
MAX_STRETCH = 2.0
"""Stretch of a cell (current over reference length) up to which the splat leaves no holes."""


@lru_cache(maxsize=8)
def _upsampling(size: int) -> tuple[np.ndarray, np.ndarray]:
    """Bilinear interpolation matrices (rows', ROWS) and (COLS, cols') for a ``size`` px view."""
    extent = min(WORKSPACE[0][1] - WORKSPACE[0][0], WORKSPACE[1][1] - WORKSPACE[1][0])
    spacing_px = size / extent / (COLS - 1)
    k = max(1, int(np.ceil(MAX_STRETCH * spacing_px / 0.7)))

    def matrix(n: int) -> np.ndarray:
        t = np.linspace(0.0, n - 1.0, (n - 1) * k + 1)
        low = np.minimum(np.floor(t).astype(int), n - 2)
        frac = t - low
        out = np.zeros((t.size, n))
        out[np.arange(t.size), low] = 1.0 - frac
        out[np.arange(t.size), low + 1] = frac
        return out.astype(np.float32)

    return matrix(ROWS), matrix(COLS).T.copy()


@lru_cache(maxsize=16)
def _target_mask(target: Target, size: int) -> np.ndarray:
    """(size, size) bool: the pixels whose centre lies in the target (row 0 is the top)."""
    xs, ys = _pixel_centres(size)
    inside_x = (xs >= target.x_min) & (xs <= target.x_max)
    inside_y = (ys >= target.y_min) & (ys <= target.y_max)
    mask = inside_y[:, None] & inside_x[None, :]
    mask.setflags(write=False)
    return mask


def _pixel_centres(size: int) -> tuple[np.ndarray, np.ndarray]:
    (x0, x1), (y0, y1) = WORKSPACE
    xs = x0 + (np.arange(size) + 0.5) * (x1 - x0) / size
    ys = y1 - (np.arange(size) + 0.5) * (y1 - y0) / size  # row 0 at the top: y up
    return xs, ys


@single_blas_thread
def sheet_masks(states: np.ndarray, size: int) -> np.ndarray:
    """(N, size, size) bool: the pixels each sheet of ``states`` (N, ROWS, COLS, 2) covers, in one
    batch (one product per state and coordinate, one scatter for all)."""
    left, right = _upsampling(size)
    states = np.asarray(states, dtype=np.float32)
    n = states.shape[0]
    # Planar copies so every product is a BLAS one (strided coordinates are not): (N, rows', cols').
    planar = np.ascontiguousarray(np.moveaxis(states, -1, 0))
    x, y = (((left @ planar[c]).reshape(-1, COLS) @ right).reshape(n, left.shape[0], -1)
            for c in range(2))
    (x0, x1), (y0, y1) = WORKSPACE
    col = np.floor((x - x0) * (size / (x1 - x0))).astype(np.intp).reshape(n, -1)
    row = np.floor((y1 - y) * (size / (y1 - y0))).astype(np.intp).reshape(n, -1)
    keep = (col >= 0) & (col < size) & (row >= 0) & (row < size)
    which = np.broadcast_to(np.arange(n)[:, None], keep.shape)
    mask = np.zeros(n * size * size, dtype=bool)
    mask[(which[keep] * size + row[keep]) * size + col[keep]] = True
    return mask.reshape(n, size, size)


def sheet_mask(state: np.ndarray, size: int) -> np.ndarray:
    """(size, size) bool: the pixels the sheet ``state`` (ROWS, COLS, 2) covers."""
    return sheet_masks(np.asarray(state)[None], size)[0]


def render_sheets(states: np.ndarray, target: Target, size: int = 84) -> np.ndarray:
    """(N, size, size, 3) uint8: each sheet of ``states`` (N, ROWS, COLS, 2) over the target."""
    if size < 8:
        raise ValueError(f"an image is at least 8 px wide, got {size}")
    sheet = sheet_masks(states, size)
    on_target = _target_mask(target, size)
    # Colour by a 2-bit code per pixel (sheet, target) through a palette: one gather.
    code = sheet.view(np.uint8) + 2 * on_target.view(np.uint8)
    return _PALETTE[code]


_PALETTE = np.stack([BACKGROUND, TISSUE, TARGET_EXPOSED, TARGET_COVERED])
"""Pixel colour by code: 0 background, 1 sheet, 2 target exposed, 3 target covered."""


def render_sheet(state: np.ndarray, target: Target, size: int = 84) -> np.ndarray:
    """(size, size, 3) uint8: the sheet over the target, seen from above."""
    return render_sheets(np.asarray(state)[None], target, size)[0]
