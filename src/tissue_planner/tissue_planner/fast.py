"""The planner's fast scoring (``PlannerConfig.fast_scoring``): compiled kernels (numba) that
give the same numbers, bit for bit, as the numpy path they replace. No rclpy here.

Where the numpy path spends its time at large budgets (1,000 candidates, 64 samples, top 64):
materialising every predicted state (64 x 64 sample states of 7.2 kB, 29 MB, then the same again
for the nearest-vertex search), and the exposure of each (about 8 us a state with one thread).
Here nothing is materialised: a predicted state is ``base + response * d`` (``LinearPulls`` and
``SampledPulls``' form: a relaxed base of the grasp vertex, plus the displacement times a
patch's relaxed response), and the kernel forms each vertex's position on the fly, with the
same float32 operations in the same order (one multiply, then one add: numba emits no fused
multiply-add without ``fastmath``), and rasterises it at once.

- ``exposures`` is ``tissue_model.exposure.exposure_batch_planar`` (the 64-bit-column fast path,
  itself bit-identical to ``exposure_batch_pixelwise``, the reference) written out per triangle:
  the same cell and triangle screens, the same float64 interval ends per pixel column (the same
  running sums over the first ``_SPAN`` columns, the same direct ends beyond), the same
  reference predicate where an end lies within ``_NEAR`` of a pixel centre. A column's coverage
  is the OR of its triangles' masks, which is what the numpy path's sum-then-fix-overlaps
  computes. Rasters of more than 64 rows take the numpy reference.
- ``tissue_planner.fast_pulls`` holds the two other kernels: ``SampledPulls``' nearest-vertex
  search (float32 squared distances, the first minimum) and the relaxation
  (``physics._relax_fields``, the same float32 operations in the same order).

The samples' mode sums (``eps @ R_g(modes)``, a BLAS product) and the miss flags stay
the numpy path's own calls, so their bits are the same by construction. The tests check the
kernels against the numpy path and the reference on adversarial states, and whole plans against
the reference planner on 800 benchmark states at three budgets (tests/planner/test_planner_fast.py).
Non-finite states are not the kernels' business: ``finite`` lets the caller keep those on the
numpy path.

numba compiles the kernels on their first call (a few seconds once; ``cache=True`` keeps the
machine code beside this file, so later processes load it in well under a second).
"""
from __future__ import annotations

from functools import lru_cache
from typing import Any

import numpy as np

from tissue_contract.grid import COLS, DTYPE, ROWS
from tissue_contract.target import Target
from tissue_model import exposure as _exposure
from tissue_model.raster import Raster, pixel_frame

try:
    import numba
except ImportError:  # pragma: no cover - numba is pinned in requirements.txt
    numba = None

AVAILABLE = numba is not None
"""Whether numba is importable (``PlannerConfig(fast_scoring=True)`` needs it)."""

_WORD = 64
_SPAN = _exposure._SPAN
_NEAR = _exposure._NEAR
_ORDER = np.ascontiguousarray(_exposure._ORDER_OF_CODE, dtype=np.int64)
assert _exposure._WORD == _WORD and _ORDER.shape == (3, 8)
# The two triangle shapes of a cell, corners in reference vertex order as (row, column) offsets
# from the cell's first vertex: what exposure.py's _SHAPES says (checked here, so a change of
# the triangulation cannot leave the kernel behind).
_SHAPE_DI = np.ascontiguousarray(_exposure._SHAPE_DI, dtype=np.int64)
_SHAPE_DJ = np.ascontiguousarray(_exposure._SHAPE_DJ, dtype=np.int64)
assert _SHAPE_DI.shape == (2, 3) and _SHAPE_DJ.shape == (2, 3)


def jit(fn: Any) -> Any:
    if numba is None:
        return fn
    return numba.njit(cache=True, nogil=True, boundscheck=False, error_model="numpy")(fn)


_ALL = np.uint64(0xFFFFFFFFFFFFFFFF)
_M1 = np.uint64(0x5555555555555555)
_M2 = np.uint64(0x3333333333333333)
_M4 = np.uint64(0x0F0F0F0F0F0F0F0F)
_H01 = np.uint64(0x0101010101010101)
_U1, _U2, _U4, _U56, _U64 = (np.uint64(k) for k in (1, 2, 4, 56, 64))


@jit
def _popcount(x):
    x = x - ((x >> _U1) & _M1)
    x = (x & _M2) + ((x >> _U2) & _M2)
    x = (x + (x >> _U4)) & _M4
    return (x * _H01) >> _U56


@jit
def _min(a, b):
    return a if a <= b else b


@jit
def _max(a, b):
    return a if a >= b else b


@jit
def _inside(ax, ay, bx, by, cx, cy, px, py):
    """raster.inside_triangles for one triangle (corners in reference order) and point."""
    e0 = (bx - ax) * (py - ay) - (by - ay) * (px - ax)
    e1 = (cx - bx) * (py - by) - (cy - by) * (px - bx)
    e2 = (ax - cx) * (py - cy) - (ay - cy) * (px - cx)
    nonneg = (e0 >= 0) & (e1 >= 0) & (e2 >= 0)
    nonpos = (e0 <= 0) & (e1 <= 0) & (e2 <= 0)
    return nonneg | nonpos


@jit
def _exact_end(centre, step, ax, ay, bx, by, cx, cy, col, row_lo, row_hi):
    """exposure._exact_end: the pixel centre next to an interval end if the reference predicate
    (and the triangle's row range) has it inside, else the next one inward (``step``)."""
    if _inside(ax, ay, bx, by, cx, cy, col, centre) and centre >= row_lo and centre <= row_hi:
        return centre
    return centre + step


@jit
def _triangle(ax, ay, bx, by, cx, cy, nx, ny, words, near, order, span):
    """OR one triangle's column masks into ``words`` (exposure._exposure_chunk, steps 2-4);
    corners (a, b, c) in reference vertex order, float64 pixel coordinates."""
    col_lo = _max(np.ceil(_min(_min(ax, bx), cx)), 0.0)
    col_hi = _min(np.floor(_max(_max(ax, bx), cx)), nx - 1.0)
    row_lo = _max(np.ceil(_min(_min(ay, by), cy)), 0.0)
    row_hi = _min(np.floor(_max(_max(ay, by), cy)), ny - 1.0)
    if not (col_lo <= col_hi and row_lo <= row_hi):
        return
    code = int(ax > bx) + 2 * int(bx > cx) + 4 * int(ax > cx)
    # corners sorted by x (ties as exposure._sorted_by_x has them)
    x0, x1, x2 = ax, bx, cx
    y0, y1, y2 = ay, by, cy
    for rank in range(3):
        corner = order[rank, code]
        x = ax if corner == 0 else (bx if corner == 1 else cx)
        y = ay if corner == 0 else (by if corner == 1 else cy)
        if rank == 0:
            x0, y0 = x, y
        elif rank == 1:
            x1, y1 = x, y
        else:
            x2, y2 = x, y
    slope02 = (y2 - y0) / (x2 - x0) if x2 - x0 != 0 else 0.0
    slope01 = (y1 - y0) / (x1 - x0) if x1 - x0 != 0 else 0.0
    slope12 = (y2 - y1) / (x2 - x1) if x2 - x1 != 0 else 0.0
    if x2 == x0:  # zero width: its one column over its whole height
        y0 = _min(_min(ay, by), cy)
        y1 = _max(_max(ay, by), cy)
    low_clip, high_clip = -0.5, ny - 0.5
    for segment in range(2):
        if segment == 0:  # columns left of v1: edges v0-v2 and v0-v1
            first = _max(np.ceil(x0), 0.0)
            width = _min(np.ceil(x1) - 1.0, nx - 1.0) - first + 1.0
            short_slope, short_y = slope01, y0 + slope01 * (first - x0)
        else:  # the others: v0-v2 and v1-v2
            first = _max(np.ceil(x1), 0.0)
            width = _min(np.floor(x2), nx - 1.0) - first + 1.0
            short_slope, short_y = slope12, y1 + slope12 * (first - x1)
        if not width > 0:
            continue
        long_y = y0 + slope02 * (first - x0)
        steps = _max(width - 1.0, 1.0)
        long_last = long_y + slope02 * steps
        short_last = short_y + short_slope * steps
        lower = _min(long_y, short_y)
        upper = _max(long_y, short_y)
        lower_slope = (_min(long_last, short_last) - lower) / steps
        upper_slope = (_max(long_last, short_last) - upper) / steps
        lo_run, hi_run = lower, upper
        for offset in range(int(width)):
            if offset < span:
                if offset:
                    lo_run += lower_slope
                    hi_run += upper_slope
                lo_end, hi_end = lo_run, hi_run
            else:
                lo_end = lo_run + lower_slope * (offset - (span - 1))
                hi_end = hi_run + upper_slope * (offset - (span - 1))
            col = first + offset
            lo_end = _min(_max(lo_end, low_clip), high_clip)
            hi_end = _min(_max(hi_end, low_clip), high_clip)
            # an end within `near` of a pixel centre: the reference predicate decides
            lo = np.ceil(lo_end)
            centre = np.rint(lo_end)
            if abs(lo_end - centre) < near:
                lo = _exact_end(centre, 1.0, ax, ay, bx, by, cx, cy, col, row_lo, row_hi)
            hi = np.floor(hi_end)
            centre = np.rint(hi_end)
            if abs(hi_end - centre) < near:
                hi = _exact_end(centre, -1.0, ax, ay, bx, by, cx, cy, col, row_lo, row_hi)
            # rows lo..hi: all ones shifted right by 63 - hi and left by lo (>= 64 gives 0;
            # the numpy path's shifts are uint64 views of int64: a negative one is >= 64 too)
            right = np.int64(63.0 - hi)
            left = np.int64(lo)
            mask = (_ALL >> np.uint64(right)) if 0 <= right < 64 else np.uint64(0)
            mask &= (_ALL << np.uint64(left)) if 0 <= left < 64 else np.uint64(0)
            words[int(col)] |= mask


@jit
def _exposures_kernel(bases, responses, base_index, response_index, disp, origin_x, origin_y,
                      scale_x, scale_y, reach, nx, ny, near, order, shape_di, shape_dj, span,
                      out):
    rows, cols = bases.shape[2], bases.shape[3]
    half = np.float32(0.5)
    ys = np.empty((rows, cols), np.float32)
    px = np.empty((rows, cols), np.float32)
    py = np.empty((rows, cols), np.float32)
    reaches = np.empty(rows, np.bool_)
    converted = np.empty(rows, np.bool_)
    words = np.empty(nx, np.uint64)
    total = nx * ny
    for item in range(base_index.shape[0]):
        b = base_index[item]
        r = response_index[item]
        dx, dy = disp[item, 0], disp[item, 1]
        base_x, base_y = bases[b, 0], bases[b, 1]
        response = responses[max(r, 0)]
        # y of every vertex (which rows reach the raster), x only of the rows that matter
        for i in range(rows):
            if r >= 0:
                for j in range(cols):
                    ys[i, j] = base_y[i, j] + response[i, j] * dy
            else:
                for j in range(cols):
                    ys[i, j] = base_y[i, j]
            top = ys[i, 0]
            for j in range(1, cols):
                top = max(top, ys[i, j])
            reaches[i] = top >= reach
            converted[i] = False
        words[:] = 0
        for i in range(rows - 1):
            if not (reaches[i] or reaches[i + 1]):
                continue
            for k in range(i, i + 2):
                if not converted[k]:
                    if r >= 0:
                        for j in range(cols):
                            px[k, j] = (base_x[k, j] + response[k, j] * dx - origin_x) * scale_x - half
                    else:
                        for j in range(cols):
                            px[k, j] = (base_x[k, j] - origin_x) * scale_x - half
                    for j in range(cols):
                        py[k, j] = (ys[k, j] - origin_y) * scale_y - half
                    converted[k] = True
            for j in range(cols - 1):
                # the cell's bounding box must meet the raster (float32, as the numpy path)
                a, b2, c, d = px[i, j], px[i, j + 1], px[i + 1, j], px[i + 1, j + 1]
                x_lo = min(min(a, b2), min(c, d))
                x_hi = max(max(a, b2), max(c, d))
                a, b2, c, d = py[i, j], py[i, j + 1], py[i + 1, j], py[i + 1, j + 1]
                y_lo = min(min(a, b2), min(c, d))
                y_hi = max(max(a, b2), max(c, d))
                if not (x_hi >= 0 and x_lo <= nx - 1 and y_hi >= 0 and y_lo <= ny - 1):
                    continue
                for shape in range(2):
                    i0, j0 = i + shape_di[shape, 0], j + shape_dj[shape, 0]
                    i1, j1 = i + shape_di[shape, 1], j + shape_dj[shape, 1]
                    i2, j2 = i + shape_di[shape, 2], j + shape_dj[shape, 2]
                    _triangle(np.float64(px[i0, j0]), np.float64(py[i0, j0]),
                              np.float64(px[i1, j1]), np.float64(py[i1, j1]),
                              np.float64(px[i2, j2]), np.float64(py[i2, j2]),
                              nx, ny, words, near, order, span)
        count = 0
        for col in range(nx):
            count += np.int64(_popcount(words[col]))
        out[item] = 1.0 - count / total
    return out


@lru_cache(maxsize=64)
def _frame(target: Target, raster: Raster) -> tuple[np.float32, np.float32, np.float32,
                                                     np.float32, np.float32]:
    """The pixel frame (origin, scale) and reach threshold, float32, as exposure.py has them."""
    origin, scale = pixel_frame(target, raster)
    reach = _exposure._reach_threshold(origin[1], scale[1])
    return origin[0], origin[1], scale[0], scale[1], np.float32(reach)


def exposures(bases: np.ndarray, target: Target, raster: Raster,
              base_index: np.ndarray | None = None, responses: np.ndarray | None = None,
              response_index: np.ndarray | None = None,
              disp: np.ndarray | None = None) -> np.ndarray:
    """Exposure (n,) float64 of the states ``bases[base_index] + responses[response_index] *
    disp`` (planar (B, 2, ROWS, COLS) float32 bases, (V, ROWS, COLS) float32 responses, (n, 2)
    float32 displacements; ``response_index`` -1: the base alone). Without ``responses``:
    ``exposure_batch_planar(bases[base_index])``. Equal to ``exposure_batch_planar`` of the
    materialised states (``base + (response * d)``, float32), bit for bit."""
    bases = np.ascontiguousarray(bases, dtype=DTYPE)
    if bases.ndim != 4 or bases.shape[1:] != (2, ROWS, COLS):
        raise ValueError(f"bases are (B, 2, {ROWS}, {COLS}), got {bases.shape}")
    n = bases.shape[0] if base_index is None else int(np.size(base_index))
    index = (np.arange(n, dtype=np.int64) if base_index is None
             else np.ascontiguousarray(base_index, dtype=np.int64).reshape(n))
    if responses is None:
        responses = np.zeros((1, ROWS, COLS), dtype=DTYPE)
        which = np.full(n, -1, dtype=np.int64)
        moves = np.zeros((n, 2), dtype=DTYPE)
    else:
        responses = np.ascontiguousarray(responses, dtype=DTYPE)
        which = np.ascontiguousarray(response_index, dtype=np.int64).reshape(n)
        moves = np.ascontiguousarray(disp, dtype=DTYPE).reshape(n, 2)
    if raster.rows > _WORD or not AVAILABLE:  # the numpy path, materialised
        states = bases[index].copy()
        moved = which >= 0
        states[moved] += responses[which[moved]][:, None] * moves[moved][:, :, None, None]
        return _exposure.exposure_batch_planar(states, target, raster)
    out = np.empty(n, dtype=np.float64)
    if n == 0:
        return out
    ox, oy, sx, sy, reach = _frame(target, raster)
    return _exposures_kernel(bases, responses, index, which, moves, ox, oy, sx, sy, reach,
                             raster.columns, raster.rows, _NEAR, _ORDER, _SHAPE_DI, _SHAPE_DJ,
                             _SPAN, out)


def all_finite(*arrays: np.ndarray | None) -> bool:
    """Whether every given array is finite (the kernels' domain)."""
    return all(a is None or bool(np.isfinite(a).all()) for a in arrays)
