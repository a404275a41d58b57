"""Target exposure: the share of the target's area that no sheet triangle covers.

The target is an axis-aligned rectangle. Exposure is computed on a raster of pixel centres
over it (``Raster``): a pixel is covered when its centre lies in any of the sheet's triangles
(the union of the cells, so folds and overlaps count once). Only triangles whose bounding box
meets the target are tested, and each only against the pixels of its own bounding box, so the
cost scales with the covered area rather than with triangles x pixels. Batches of states are
handled in one vectorised pass.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .grid import DTYPE, NUM_VERTICES, TRIANGLES


@dataclass(frozen=True)
class Target:
    """Axis-aligned target rectangle in the sheet's frame."""

    x_min: float
    x_max: float
    y_min: float
    y_max: float

    def __post_init__(self) -> None:
        # Corners travel as float32 (geometry_msgs/Point32): keep only float32-exact values so a
        # target decoded from the wire equals the one it was encoded from.
        for name in ("x_min", "x_max", "y_min", "y_max"):
            object.__setattr__(self, name, float(np.float32(getattr(self, name))))

    def corners(self) -> np.ndarray:
        """Counter-clockwise corners, shape (4, 2)."""
        return np.array([[self.x_min, self.y_min], [self.x_max, self.y_min],
                         [self.x_max, self.y_max], [self.x_min, self.y_max]], dtype=np.float64)

    @property
    def area(self) -> float:
        return (self.x_max - self.x_min) * (self.y_max - self.y_min)

    @classmethod
    def from_corners(cls, points: np.ndarray) -> "Target":
        """The rectangle spanned by a polygon's points (the wire form of a target)."""
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        if pts.shape[0] < 3 or not np.isfinite(pts).all():
            raise ValueError("a target needs at least 3 finite corners")
        x0, y0 = pts.min(0)
        x1, y1 = pts.max(0)
        if not (x1 > x0 and y1 > y0):
            raise ValueError("a target must have positive area")
        return cls(float(x0), float(x1), float(y0), float(y1))


@dataclass(frozen=True)
class Raster:
    """Pixel-centre sampling of a target: ``columns`` x ``rows`` pixels."""

    columns: int = 64
    rows: int = 64


DEFAULT_RASTER = Raster()


def exposure_batch(states: np.ndarray, target: Target, raster: Raster = DEFAULT_RASTER) -> np.ndarray:
    """Exposure of each state in a batch; states (B, ROWS, COLS, 2) -> (B,) float64 in [0, 1]."""
    states = np.asarray(states, dtype=DTYPE)
    batch = states.shape[0]
    nx, ny = raster.columns, raster.rows
    # Triangle corners in continuous pixel coordinates: pixel (ix, iy) has its centre at (ix, iy).
    scale = np.array([nx / (target.x_max - target.x_min), ny / (target.y_max - target.y_min)],
                     dtype=DTYPE)
    origin = np.array([target.x_min, target.y_min], dtype=DTYPE)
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
        inside = _inside_triangles(tri[pair], px, py)
        flat = (hit_b[pair] * (nx * ny) + py * nx + px)[inside]
        covered[flat] = True
    return 1.0 - covered.reshape(batch, nx * ny).mean(axis=1)


def _inside_triangles(tri: np.ndarray, px: np.ndarray, py: np.ndarray) -> np.ndarray:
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


def exposure(state: np.ndarray, target: Target, raster: Raster = DEFAULT_RASTER) -> float:
    """Exposure of one (ROWS, COLS, 2) state."""
    return float(exposure_batch(np.asarray(state)[None], target, raster)[0])
