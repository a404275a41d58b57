"""The exposure raster and its reference: pixel-centre sampling of the target (``Raster``), the
pixel frame both exposure paths share, the point-in-triangle predicate (also the camera
sensor's overlap rule), and ``exposure_batch_pixelwise``, the reference ``tissue_model.exposure``'s
fast path is proven equal to, bit for bit (tests/model/test_sheet_model.py).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tissue_contract.grid import DTYPE, NUM_VERTICES, TRIANGLES
from tissue_contract.target import Target


@dataclass(frozen=True)
class Raster:
    """Pixel-centre sampling of a target: ``columns`` x ``rows`` pixels."""

    columns: int = 64
    rows: int = 64


DEFAULT_RASTER = Raster()


def pixel_frame(target: Target, raster: Raster) -> tuple[np.ndarray, np.ndarray]:
    """(origin, scale), float32: pixel coordinates are ``(p - origin) * scale - 0.5``, so pixel
    (ix, iy) has its centre at integer coordinates (ix, iy)."""
    scale = np.array([raster.columns / (target.x_max - target.x_min),
                      raster.rows / (target.y_max - target.y_min)], dtype=DTYPE)
    origin = np.array([target.x_min, target.y_min], dtype=DTYPE)
    return origin, scale


def exposure_batch_pixelwise(states: np.ndarray, target: Target,
                             raster: Raster = DEFAULT_RASTER) -> np.ndarray:
    """Reference implementation of ``exposure_batch``: one edge-function test per pixel of each
    triangle's bounding box. Same contract and results; slower, any raster size."""
    states = np.asarray(states, dtype=DTYPE)
    batch = states.shape[0]
    nx, ny = raster.columns, raster.rows
    origin, scale = pixel_frame(target, raster)
    pix = (states.reshape(batch, NUM_VERTICES, 2) - origin) * scale - 0.5
    corners = pix[:, TRIANGLES]  # (B, T, 3, 2)
    lo = np.ceil(corners.min(axis=2)).astype(np.int32)
    hi = np.floor(corners.max(axis=2)).astype(np.int32)
    np.maximum(lo, 0, out=lo)
    np.minimum(hi, [nx - 1, ny - 1], out=hi)
    hit_b, hit_t = np.nonzero((lo <= hi).all(axis=2))
    covered = np.zeros(batch * nx * ny, dtype=bool)
    if hit_b.size:
        lo = lo[hit_b, hit_t]
        extent = hi[hit_b, hit_t] - lo + 1
        width = extent[:, 0]
        count = width * extent[:, 1]
        tri = corners[hit_b, hit_t].astype(np.float64)  # (K, 3, 2)
        pair = np.repeat(np.arange(count.size), count)
        offset = np.arange(pair.size) - np.repeat(np.cumsum(count) - count, count)
        w = width[pair]
        px = lo[pair, 0] + offset % w
        py = lo[pair, 1] + offset // w
        inside = inside_triangles(tri[pair], px, py)
        flat = (hit_b[pair] * (nx * ny) + py * nx + px)[inside]
        covered[flat] = True
    return 1.0 - covered.reshape(batch, nx * ny).mean(axis=1)


def inside_triangles(tri: np.ndarray, px: np.ndarray, py: np.ndarray) -> np.ndarray:
    """Whether point (px[k], py[k]) lies in triangle tri[k] (boundary included, any winding)."""
    ax, ay = tri[:, 0, 0], tri[:, 0, 1]
    bx, by = tri[:, 1, 0], tri[:, 1, 1]
    cx, cy = tri[:, 2, 0], tri[:, 2, 1]
    e0 = (bx - ax) * (py - ay) - (by - ay) * (px - ax)
    e1 = (cx - bx) * (py - by) - (cy - by) * (px - bx)
    e2 = (ax - cx) * (py - cy) - (ay - cy) * (px - cx)
    nonneg = (e0 >= 0) & (e1 >= 0) & (e2 >= 0)
    nonpos = (e0 <= 0) & (e1 <= 0) & (e2 <= 0)
    return nonneg | nonpos
