"""A top-down picture of the sheet over its target, uint8 RGB, on the CPU (numpy and a numba kernel; no GL).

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
from tissue_contract.target import Target
from tissue_planner.fast import AVAILABLE, jit
from tissue_sim.faults import WORKSPACE

BACKGROUND = np.array([24, 24, 32], dtype=np.uint8)
TISSUE = np.array([222, 140, 130], dtype=np.uint8)
TARGET_EXPOSED = np.array([40, 200, 80], dtype=np.uint8)
TARGET_COVERED = np.array([150, 40, 40], dtype=np.uint8)
MAX_STRETCH = 2.0
"""Stretch of a cell (current over reference length) up to which the splat leaves no holes."""


@lru_cache(maxsize=8)
def _upsampling(size: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                                    np.ndarray, np.ndarray]:
    """Bilinear taps for a ``size`` px view: per upsampled row its lower mesh row and the two
    weights (float32), then the same per upsampled column."""
    extent = min(WORKSPACE[0][1] - WORKSPACE[0][0], WORKSPACE[1][1] - WORKSPACE[1][0])
    spacing_px = size / extent / (COLS - 1)
    k = max(1, int(np.ceil(MAX_STRETCH * spacing_px / 0.7)))

    def taps(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        t = np.linspace(0.0, n - 1.0, (n - 1) * k + 1)
        low = np.minimum(np.floor(t).astype(np.int64), n - 2)
        frac = t - low
        return low, (1.0 - frac).astype(np.float32), frac.astype(np.float32)

    return (*taps(ROWS), *taps(COLS))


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


def sheet_masks_reference(states: np.ndarray, size: int) -> np.ndarray:
    """(N, size, size) bool: the pixels each sheet of ``states`` (N, ROWS, COLS, 2) covers: the
    mesh upsampled bilinearly (rows, then columns: two taps each, float32) and every sample's
    pixel marked. The numpy reference of ``sheet_masks``' compiled kernel."""
    low_r, w0_r, w1_r, low_c, w0_c, w1_c = _upsampling(size)
    states = np.asarray(states, dtype=np.float32)
    n = states.shape[0]
    (x0, x1), (y0, y1) = WORKSPACE
    coords = []
    for c in range(2):
        field = states[..., c]
        along = field[:, low_r] * w0_r[:, None] + field[:, low_r + 1] * w1_r[:, None]
        coords.append(along[:, :, low_c] * w0_c + along[:, :, low_c + 1] * w1_c)
    col = np.floor((coords[0] - np.float32(x0)) * np.float32(size / (x1 - x0))).astype(np.intp)
    row = np.floor((np.float32(y1) - coords[1]) * np.float32(size / (y1 - y0))).astype(np.intp)
    col, row = col.reshape(n, -1), row.reshape(n, -1)
    keep = (col >= 0) & (col < size) & (row >= 0) & (row < size)
    which = np.broadcast_to(np.arange(n)[:, None], keep.shape)
    mask = np.zeros(n * size * size, dtype=bool)
    mask[(which[keep] * size + row[keep]) * size + col[keep]] = True
    return mask.reshape(n, size, size)


@jit
def _splat_kernel(states, low_r, w0_r, w1_r, low_c, w0_c, w1_c, x0, y1, sx, sy, size, mask):
    """``sheet_masks_reference`` per state, sample by sample: the same float32 operations."""
    along = np.empty((2, low_r.size, states.shape[2]), np.float32)
    for s in range(states.shape[0]):
        for c in range(2):
            for m in range(low_r.size):
                lo = low_r[m]
                for j in range(states.shape[2]):
                    along[c, m, j] = states[s, lo, j, c] * w0_r[m] + states[s, lo + 1, j, c] * w1_r[m]
        for m in range(low_r.size):
            for q in range(low_c.size):
                lo = low_c[q]
                x = along[0, m, lo] * w0_c[q] + along[0, m, lo + 1] * w1_c[q]
                y = along[1, m, lo] * w0_c[q] + along[1, m, lo + 1] * w1_c[q]
                col = np.floor((x - x0) * sx)
                row = np.floor((y1 - y) * sy)
                if col >= 0 and col < size and row >= 0 and row < size:
                    mask[s, int(row), int(col)] = True
    return mask


def sheet_masks(states: np.ndarray, size: int) -> np.ndarray:
    """(N, size, size) bool: ``sheet_masks_reference``, bit for bit, by a compiled kernel (no
    intermediate arrays: about 4x the pixels in samples per state); non-finite states and a
    machine without numba take the reference."""
    states = np.ascontiguousarray(states, dtype=np.float32)
    if not AVAILABLE or not np.isfinite(states).all():
        return sheet_masks_reference(states, size)
    (x0, x1), (y0, y1) = WORKSPACE
    mask = np.zeros((states.shape[0], size, size), dtype=np.bool_)
    return _splat_kernel(states, *_upsampling(size), np.float32(x0), np.float32(y1),
                         np.float32(size / (x1 - x0)), np.float32(size / (y1 - y0)), size, mask)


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
    image = np.empty((*code.shape, 3), dtype=np.uint8)
    for channel in range(3):  # a gather per channel: a third of one (N, size, size, 3) gather
        image[..., channel] = _PALETTE[:, channel][code]
    return image


_PALETTE = np.stack([BACKGROUND, TISSUE, TARGET_EXPOSED, TARGET_COVERED])
"""Pixel colour by code: 0 background, 1 sheet, 2 target exposed, 3 target covered."""


def render_sheet(state: np.ndarray, target: Target, size: int = 84) -> np.ndarray:
    """(size, size, 3) uint8: the sheet over the target, seen from above."""
    return render_sheets(np.asarray(state)[None], target, size)[0]
