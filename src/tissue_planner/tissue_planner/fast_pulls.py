"""The planner's other compiled kernels (``PlannerConfig.fast_scoring``; ``tissue_planner.fast``
has the exposure raster and the why): the nearest-vertex search of ``SampledPulls`` and the
relaxation of ``tissue_model.physics``, each bit for bit the numpy path it replaces. No rclpy here.
"""
from __future__ import annotations

import numpy as np

from tissue_contract.grid import COLS, DTYPE, ROWS
from tissue_model.physics import _INV_NEIGHBOURS

from .fast import AVAILABLE, jit


@jit
def _nearest_kernel(sampled, points, win, out):
    for k in range(win.shape[0]):
        x, y = points[k, 0], points[k, 1]
        for s in range(sampled.shape[0]):
            best = np.float32(0.0)
            arg = 0
            for w in range(win.shape[1]):
                v = win[k, w]
                dx = sampled[s, 0, v] - x
                dy = sampled[s, 1, v] - y
                d2 = dx * dx + dy * dy
                if w == 0 or d2 < best:
                    best, arg = d2, w
            out[k, s] = win[k, arg]
    return out


def nearest_patches(sampled: np.ndarray, points: np.ndarray, win: np.ndarray) -> np.ndarray:
    """(K, S) the vertex of each sample (sampled (S, 2, NUM_VERTICES) float32) nearest each
    grasp point (points (K, 2) float32) among its window's vertices (win (K, W)), the first of
    equals: ``SampledPulls``' search, the same float32 squared distances."""
    sampled = np.ascontiguousarray(sampled, dtype=DTYPE)
    points = np.ascontiguousarray(points, dtype=DTYPE)
    win = np.ascontiguousarray(win, dtype=np.int64)
    out = np.empty((win.shape[0], sampled.shape[0]), dtype=np.int64)
    if not AVAILABLE:
        pos = sampled[:, :, win]  # (S, 2, K, W)
        d2 = (pos[:, 0] - points[:, 0, None]) ** 2 + (pos[:, 1] - points[:, 1, None]) ** 2
        out[:] = np.take_along_axis(win, d2.argmin(-1).T, axis=1)
        return out
    return _nearest_kernel(sampled, points, win, out)


@jit
def _relax_kernel(fields, gain, keep, steps):
    """physics._relax_fields per field and coordinate, on a flat zero-padded double buffer (the
    numpy path's layout): each step ``u <- u * keep + (((up + down) + left) + right) * gain``,
    the same float32 operations in the same order; gain and keep are 0 on the padding, so it
    stays 0 (as there)."""
    batch, channels, rows, cols = fields.shape
    width = cols + 2
    size = (rows + 2) * width
    a = np.zeros(size, np.float32)
    b = np.zeros(size, np.float32)
    for f in range(batch):
        g = gain[f]
        k = keep[f]
        for c in range(channels):
            for i in range(rows):
                row, padded = fields[f, c, i], a[(i + 1) * width + 1:(i + 1) * width + 1 + cols]
                for j in range(cols):
                    padded[j] = row[j]
            for step in range(steps[f]):
                if step % 2 == 0:
                    _relax_step(a, b, g, k, width)
                else:
                    _relax_step(b, a, g, k, width)
            done = a if steps[f] % 2 == 0 else b
            for i in range(rows):
                row, padded = fields[f, c, i], done[(i + 1) * width + 1:(i + 1) * width + 1 + cols]
                for j in range(cols):
                    row[j] = padded[j]
    return fields


@jit
def _relax_step(src, dst, gain, keep, width):
    # Shifted views with one index (as the numpy path's slices): the loop vectorises.
    n = src.size - 2 * width
    up, down = src[0:n], src[2 * width:2 * width + n]
    left, right = src[width - 1:width - 1 + n], src[width + 1:width + 1 + n]
    centre, out = src[width:width + n], dst[width:width + n]
    g, k = gain[width:width + n], keep[width:width + n]
    for t in range(n):
        out[t] = centre[t] * k[t] + (((up[t] + down[t]) + left[t]) + right[t]) * g[t]


def relax_fields(fields: np.ndarray, free: np.ndarray, alpha: np.ndarray, steps: np.ndarray) -> None:
    """``physics._relax_fields`` (same contract: planar fields (B, C, ROWS, COLS) float32 relaxed
    in place, free (B, ROWS, COLS) float32, alpha (B,) float32, steps (B,) int), bit for bit: the
    per-field gain and keep are the numpy path's own float32 products."""
    if not AVAILABLE or fields.shape[0] == 0:
        from tissue_model.physics import _relax_fields
        _relax_fields(fields, free, alpha, steps)
        return
    batch = fields.shape[0]
    scaled = np.asarray(free, dtype=DTYPE) * np.asarray(alpha, dtype=DTYPE)[:, None, None]
    gain = np.zeros((batch, ROWS + 2, COLS + 2), dtype=DTYPE)
    keep = np.zeros_like(gain)
    gain[:, 1:-1, 1:-1] = scaled * _INV_NEIGHBOURS
    keep[:, 1:-1, 1:-1] = 1.0 - scaled
    gain, keep = gain.reshape(batch, -1), keep.reshape(batch, -1)
    target = fields if fields.flags.c_contiguous else np.ascontiguousarray(fields)
    _relax_kernel(target, np.ascontiguousarray(gain), np.ascontiguousarray(keep),
                  np.ascontiguousarray(steps, dtype=np.int64))
    if target is not fields:
        fields[...] = target
