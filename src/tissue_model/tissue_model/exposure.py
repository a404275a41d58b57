"""Target exposure: the share of the target's area that no sheet triangle covers.

The target is an axis-aligned rectangle. Exposure is computed on a raster of pixel centres
over it (``Raster``): a pixel is covered when its centre lies in any of the sheet's triangles
(boundary included, the union of the cells, so folds and overlaps count once).

Two implementations give the same numbers, bit for bit:

- ``exposure_batch_pixelwise`` (the reference, in ``tissue_model.raster`` with ``Raster``): every
  triangle whose bounding box meets the target is tested against every pixel centre of its
  bounding box with three edge functions.
- ``exposure_batch`` / ``exposure_batch_planar`` (the fast path, for rasters up to 64 rows):
  each triangle covers, in each pixel column it spans, one interval of pixel rows. A pixel
  column of the raster is one 64-bit word, so a triangle's coverage of a column is a bit mask
  and the union over triangles is their OR (computed as their sum, which is the OR where masks
  do not overlap, checked by population counts; overlapping columns are ORed exactly);
  exposure is one minus the population count. The interval ends come from the triangle's two
  edges that bound that column; where an end lies within ``_NEAR`` of a pixel centre (the only
  place where rounding could decide) the reference's edge-function predicate decides, so both
  implementations agree exactly. Only rows of cells that reach the target are looked at, so
  the cost scales with the covered area, not with the sheet.
"""
from __future__ import annotations

import itertools
from functools import lru_cache
from typing import TypeVar

import numpy as np

from tissue_contract.grid import COLS, DTYPE, ROWS, TRIANGLES
from tissue_contract.target import Target

from .raster import DEFAULT_RASTER, Raster, exposure_batch_pixelwise, inside_triangles, pixel_frame


# --- fast path -------------------------------------------------------------------------------
_WORD = 64
"""Raster rows per bit mask: one uint64 word per pixel column."""
_ALL_BITS = np.uint64(2**_WORD - 1)
_NEAR = 1e-6
"""Interval ends closer than this to a pixel centre are decided by the reference predicate.
The float64 interval ends are within ~1e-12 pixel of the exact ones, so this is very safe."""
_CHUNK = 256
"""States per pass: keeps a pass's arrays in cache."""
_SPAN = 12
"""Column passes per chunk; the columns of segments wider than this take one more pass."""

# Every triangle is one of two shapes relative to its cell's first vertex a = (i, j): the
# offsets of its corners (in reference vertex order) as rows (di) and columns (dj).
_SHAPES = np.unique(TRIANGLES - TRIANGLES.min(axis=1, keepdims=True), axis=0)
_SHAPE_DI, _SHAPE_DJ = _SHAPES // COLS, _SHAPES % COLS
assert _SHAPES.shape[0] * (ROWS - 1) * (COLS - 1) == TRIANGLES.shape[0]
assert set(_SHAPE_DI.ravel()) <= {0, 1} and set(_SHAPE_DJ.ravel()) <= {0, 1}
_CELL_COLS = COLS - 1
_CELL_CORNERS = ((0, 0), (0, 1), (1, 0), (1, 1))
"""A cell's corners as (row, column) offsets from its first vertex."""
_TRIANGLE_OFFSETS = _SHAPE_DI * COLS + _SHAPE_DJ
"""(shapes, 3): each triangle shape's corners as offsets from its cell's first vertex in a
two-row strip (rows of COLS vertices)."""


def exposure_batch(states: np.ndarray, target: Target, raster: Raster = DEFAULT_RASTER) -> np.ndarray:
    """Exposure of each state in a batch; states (B, ROWS, COLS, 2) -> (B,) float64 in [0, 1]."""
    states = np.asarray(states, dtype=DTYPE)
    if raster.rows > _WORD:
        return exposure_batch_pixelwise(states, target, raster)
    origin, scale = pixel_frame(target, raster)
    # Thresholds per coordinate so that one compare on the contiguous (x, y) array marks the
    # vertices with pixel y >= 0 (x never marks).
    reach = np.empty((ROWS, COLS, 2), dtype=DTYPE)
    reach[..., 0] = np.inf
    reach[..., 1] = _reach_threshold(origin[1], scale[1])
    out = np.empty(states.shape[0], dtype=np.float64)
    for start in range(0, states.shape[0], _CHUNK):
        chunk = states[start:start + _CHUNK]
        n = chunk.shape[0]
        # A uint32 view ORs the marks of two vertices at a time.
        marks = (chunk >= reach).view(np.uint8).reshape(n * ROWS, 2 * COLS).view(np.uint32)
        reaches = (np.bitwise_or.reduce(marks, axis=1) != 0).reshape(n, ROWS)
        out[start:start + n] = _exposure_chunk(chunk[..., 0], chunk[..., 1], reaches, origin,
                                               scale, raster)
    return out


def exposure_batch_planar(fields: np.ndarray, target: Target,
                          raster: Raster = DEFAULT_RASTER) -> np.ndarray:
    """``exposure_batch`` of states given as planar fields (B, 2, ROWS, COLS) (x then y), the
    layout ``physics.LinearPulls.states(..., planar=True)`` returns. Same results."""
    fields = np.asarray(fields, dtype=DTYPE)
    if raster.rows > _WORD:
        return exposure_batch_pixelwise(np.moveaxis(fields, 1, -1), target, raster)
    origin, scale = pixel_frame(target, raster)
    reach = _reach_threshold(origin[1], scale[1])
    out = np.empty(fields.shape[0], dtype=np.float64)
    for start in range(0, fields.shape[0], _CHUNK):
        chunk = fields[start:start + _CHUNK]
        n = chunk.shape[0]
        # A uint16 view ORs the marks of two vertices at a time (a row is 30 bytes).
        marks = (chunk[:, 1] >= reach).view(np.uint8).reshape(n * ROWS, COLS).view(np.uint16)
        reaches = (np.bitwise_or.reduce(marks, axis=1) != 0).reshape(n, ROWS)
        out[start:start + n] = _exposure_chunk(chunk[:, 0], chunk[:, 1], reaches, origin, scale,
                                               raster)
    return out


def exposure(state: np.ndarray, target: Target, raster: Raster = DEFAULT_RASTER) -> float:
    """Exposure of one (ROWS, COLS, 2) state."""
    return float(exposure_batch(np.asarray(state)[None], target, raster)[0])


_Value = TypeVar("_Value", np.floating, np.ndarray)


def _to_pixel(value: _Value, origin: np.floating, scale: np.floating) -> _Value:
    return (value - origin) * scale - np.float32(0.5)


def _reach_threshold(origin_y: np.float32, scale_y: np.float32) -> np.float32:
    """The smallest float32 y whose pixel y is >= 0. The float32 pixel transform is monotone,
    so ``y >= it`` is exactly ``pixel y >= 0``; bisection over the float32 values finds it
    (about 0.1 ms of Python, so once per target: float32 values round-trip through float)."""
    return _reach_threshold_of(float(origin_y), float(scale_y))


@lru_cache(maxsize=64)
def _reach_threshold_of(origin: float, scale: float) -> np.float32:
    origin_y, scale_y = np.float32(origin), np.float32(scale)
    estimate = float(origin_y) + 0.5 / float(scale_y)
    low = _ordered(np.float32(estimate - abs(estimate) - 1.0))  # pixel y < 0 here
    high = _ordered(np.float32(estimate + abs(estimate) + 1.0))  # and >= 0 here
    while high - low > 1:
        mid = (low + high) // 2
        if _to_pixel(_from_ordered(mid), origin_y, scale_y) >= 0:
            high = mid
        else:
            low = mid
    return _from_ordered(high)


def _ordered(value: np.float32) -> int:
    """float32 -> int with the same order (so bisection can walk float32 values)."""
    bits = int(np.array(value, dtype=np.float32).view(np.int32))
    return bits if bits >= 0 else -(bits & 0x7FFFFFFF)


def _from_ordered(key: int) -> np.float32:
    bits = key if key >= 0 else (-key) | -0x80000000
    return np.float32(np.array(bits, dtype=np.int32).view(np.float32)[()])


def _exposure_chunk(xs: np.ndarray, ys: np.ndarray, reaches: np.ndarray, origin: np.ndarray,
                    scale: np.ndarray, raster: Raster) -> np.ndarray:
    """Exposure of states given by their x and y (n, ROWS, COLS) (any strides); ``reaches``
    (n, ROWS) marks the rows with a vertex at or above the raster's first pixel row.

    (numpy notes: ``np.where`` on random masks is slow, so selections are gathers or min/max;
    arrays updated in place are never views of one shared table, which would make numpy copy.)
    """
    nx, ny = raster.columns, raster.rows
    batch = xs.shape[0]
    # 1. Rows of cells that reach the raster: only their triangles can cover a pixel.
    strip_b, strip_i = np.nonzero(reaches[:, :-1] | reaches[:, 1:])
    if strip_b.size == 0:
        return np.ones(batch)
    rows = strip_i[:, None] + np.arange(2)
    px = _to_pixel(xs[strip_b[:, None], rows], origin[0], scale[0])  # (S, 2, COLS), as the reference
    py = _to_pixel(ys[strip_b[:, None], rows], origin[1], scale[1])

    # 2. Cells of those strips whose bounding box meets the raster, then their triangles whose
    # bounding box does (as in the reference: an integer pixel in both ranges).
    def span(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        c = [values[:, di, dj:dj + _CELL_COLS] for di, dj in _CELL_CORNERS]
        return (np.minimum(np.minimum(c[0], c[1]), np.minimum(c[2], c[3])),
                np.maximum(np.maximum(c[0], c[1]), np.maximum(c[2], c[3])))

    (x_lo, x_hi), (y_lo, y_hi) = span(px), span(py)
    cell_s, cell_j = np.nonzero((x_hi >= 0) & (x_lo <= nx - 1) & (y_hi >= 0) & (y_lo <= ny - 1))
    if cell_s.size == 0:
        return np.ones(batch)
    # Corners of the cells' triangles in reference vertex order, float64 (as the reference).
    corner_index = (cell_s * (2 * COLS) + cell_j)[:, None, None] + _TRIANGLE_OFFSETS
    tx = px.reshape(-1)[corner_index].reshape(-1, 3).astype(np.float64)  # (T, 3), 2 per cell
    ty = py.reshape(-1)[corner_index].reshape(-1, 3).astype(np.float64)
    col_lo, col_hi = _pixel_range(tx, nx)
    row_lo, row_hi = _pixel_range(ty, ny)
    hit = np.flatnonzero((col_lo <= col_hi) & (row_lo <= row_hi))
    if hit.size == 0:
        return np.ones(batch)
    tri_b = strip_b[cell_s[hit // _SHAPES.shape[0]]]

    # 3. Column segments. Sorted by x the corners are v0, v1, v2; columns left of v1 are
    # bounded by the edges v0-v2 and v0-v1 (both leave v0), the others by v0-v2 and v1-v2
    # (both reach v2). Arrays (2, K): left segments in row 0, right ones in row 1.
    x0, x1, x2, y0, y1, y2 = _sorted_by_x(tx, ty, hit)
    with np.errstate(divide="ignore", invalid="ignore"):
        slope02 = (y2 - y0) / (x2 - x0)
        slope01 = (y1 - y0) / (x1 - x0)
        slope12 = (y2 - y1) / (x2 - x1)
    # A vertical edge bounds at most its one column (the other edge decides there): slope 0.
    for slope, dx in ((slope02, x2 - x0), (slope01, x1 - x0), (slope12, x2 - x1)):
        slope[dx == 0] = 0.0
    # A triangle of zero width covers its one column over its whole height.
    thin = np.flatnonzero(x2 == x0)
    if thin.size:
        y0[thin] = ty[hit[thin]].min(axis=1)
        y1[thin] = ty[hit[thin]].max(axis=1)
    first = np.maximum(np.ceil(np.stack([x0, x1])), 0.0)
    width = np.minimum(np.stack([np.ceil(x1) - 1.0, np.floor(x2)]), nx - 1.0) - first + 1.0
    short_slope = np.stack([slope01, slope12])
    long_y = y0 + slope02 * (first - x0)  # at the segment's first column
    short_y = np.stack([y0, y1]) + short_slope * (first - np.stack([x0, x1]))
    # The edges meet only at a segment's end, so the lower one at its first column and at its
    # last are the same edge: min/max there give the lower and upper edge.
    steps = np.maximum(width - 1.0, 1.0)
    long_last = long_y + slope02 * steps
    short_last = short_y + short_slope * steps
    lower = np.minimum(long_y, short_y).ravel()
    upper = np.maximum(long_y, short_y).ravel()
    lower_slope = ((np.minimum(long_last, short_last) - lower.reshape(2, -1)) / steps).ravel()
    upper_slope = ((np.maximum(long_last, short_last) - upper.reshape(2, -1)) / steps).ravel()
    width, first = width.ravel(), first.ravel()
    # Widest segments first, so the segments still active at column offset o are a prefix.
    used = np.flatnonzero(width > 0)
    order = used[np.argsort(-width[used].astype(np.int16), kind="stable")]  # radix sort
    width = width[order].astype(np.intp)
    tri = order % tri_b.size
    first = first[order]
    ends = np.stack([lower[order], upper[order]])  # running along the columns
    slopes = np.stack([lower_slope[order], upper_slope[order]])
    key = tri_b[tri] * nx + first.astype(np.intp)

    # 4. Bit masks of rows lo..hi per (segment, column). One pass per column offset up to
    # _SPAN, all segments still active at once; the few wider segments' remaining columns
    # in one more pass. Masks of one column are then summed (ufunc.at is fast for add); where
    # they overlapped (folds, shared edges) the population count of the sum falls short of
    # the sum of the counts, and those columns are ORed exactly instead.
    fixup = (tx, ty, hit, row_lo, row_hi)
    pair_keys = np.empty(int(width.sum()), dtype=np.intp)
    pair_masks = np.empty(pair_keys.size, dtype=np.uint64)
    done = 0
    for offset, n in enumerate(_segments_wider_than(np.minimum(width, _SPAN))):
        if offset:
            ends[:, :n] += slopes[:, :n]
        _column_masks(ends[:, :n], tri[:n], first[:n] + offset, ny, fixup, pair_masks[done:done + n])
        np.add(key[:n], offset, out=pair_keys[done:done + n])
        done += n
    wide = int(np.count_nonzero(width > _SPAN))
    if wide:
        extra = width[:wide] - _SPAN  # the widest segments come first
        seg = np.repeat(np.arange(wide), extra)
        offset = _SPAN + np.arange(seg.size) - np.repeat(np.cumsum(extra) - extra, extra)
        # ends hold the values at column offset _SPAN - 1 of these segments now.
        tail = ends[:, seg] + slopes[:, seg] * (offset - (_SPAN - 1))
        _column_masks(tail, tri[seg], first[seg] + offset, ny, fixup, pair_masks[done:])
        np.add(key[seg], offset, out=pair_keys[done:])
    total = np.zeros(batch * nx, dtype=np.uint64)
    np.add.at(total, pair_keys, pair_masks)
    bits = np.zeros(batch * nx, dtype=np.uint32)
    np.add.at(bits, pair_keys, np.bitwise_count(pair_masks).astype(np.uint32))
    overlapped = np.bitwise_count(total) != bits
    if overlapped.any():
        redo = np.flatnonzero(overlapped[pair_keys])
        exact = np.zeros_like(total)
        np.bitwise_or.at(exact, pair_keys[redo], pair_masks[redo])
        total[overlapped] = exact[overlapped]
    count = np.bitwise_count(total).reshape(batch, nx).sum(axis=1)
    return 1.0 - count / (nx * ny)


def _column_masks(ends: np.ndarray, tri: np.ndarray, col: np.ndarray, ny: int,
                  fixup: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray],
                  out: np.ndarray) -> None:
    """Bit masks (into ``out``) of the pixel rows from ends[0] up to ends[1] in column ``col``
    of triangle ``tri``. Ends are clipped to just outside the raster (-0.5 and ny - 0.5 are
    never near a pixel centre); an end within _NEAR of a pixel centre is decided by the
    reference's predicate."""
    lo_hi = np.maximum(ends, -0.5)
    np.minimum(lo_hi, ny - 0.5, out=lo_hi)
    bounds = np.empty_like(lo_hi)
    np.ceil(lo_hi[0], out=bounds[0])
    np.floor(lo_hi[1], out=bounds[1])
    centre = np.rint(lo_hi)
    near = np.flatnonzero(np.abs(lo_hi - centre) < _NEAR)
    if near.size:
        end, seg = np.divmod(near, lo_hi.shape[1])
        bounds[end, seg] = _exact_end(*fixup, tri[seg], col[seg], centre[end, seg],
                                      1.0 - 2.0 * end)
    # Rows lo..hi: all-ones shifted right by 63 - hi, and left by lo (shifts >= 64 give 0).
    np.subtract(63.0, bounds[1], out=bounds[1])
    shifts = bounds.astype(np.int64).view(np.uint64)  # (int64 converts faster than uint64)
    np.right_shift(_ALL_BITS, shifts[1], out=out)
    out &= np.left_shift(_ALL_BITS, shifts[0])


def _pixel_range(corners: np.ndarray, size: int) -> tuple[np.ndarray, np.ndarray]:
    """First and last pixel index (clipped to the raster) within each triangle's extent."""
    lo = np.minimum(np.minimum(corners[:, 0], corners[:, 1]), corners[:, 2])
    hi = np.maximum(np.maximum(corners[:, 0], corners[:, 1]), corners[:, 2])
    return np.maximum(np.ceil(lo), 0.0), np.minimum(np.floor(hi), size - 1.0)


def _segments_wider_than(width: np.ndarray) -> list[int]:
    """For a width-descending array: how many segments are wider than 0, 1, 2, ..."""
    if width.size == 0:
        return []
    return [int(n) for n in np.searchsorted(-width, -np.arange(int(width[0])), side="left")]


def _sorted_by_x(tx: np.ndarray, ty: np.ndarray, rows: np.ndarray) -> tuple[np.ndarray, ...]:
    """Corners of triangles ``rows`` sorted by x, with their y: (x0, x1, x2, y0, y1, y2)."""
    a, b, c = tx[rows, 0], tx[rows, 1], tx[rows, 2]
    code = (a > b).view(np.uint8) + 2 * (b > c).view(np.uint8) + 4 * (a > c).view(np.uint8)
    base = 3 * rows
    flat_x, flat_y = tx.reshape(-1), ty.reshape(-1)
    out_x, out_y = [], []
    for rank in range(3):
        index = base + _ORDER_OF_CODE[rank].take(code)
        out_x.append(flat_x.take(index))
        out_y.append(flat_y.take(index))
    return (*out_x, *out_y)


def _order_of_code() -> np.ndarray:
    """(3, 8): for code = (x0 > x1) + 2 (x1 > x2) + 4 (x0 > x2), row r holds the corner of
    rank r in an order that sorts the three x (ties included; two codes are impossible)."""
    table = np.tile(np.arange(3)[:, None], (1, 8))
    for perm in itertools.permutations(range(3)):
        x = np.empty(3)
        x[list(perm)] = range(3)  # corner perm[r] has rank r
        table[:, int(x[0] > x[1]) + 2 * int(x[1] > x[2]) + 4 * int(x[0] > x[2])] = perm
    return table


_ORDER_OF_CODE = _order_of_code()


def _exact_end(tx: np.ndarray, ty: np.ndarray, hit: np.ndarray, row_lo: np.ndarray,
               row_hi: np.ndarray, tri: np.ndarray, col: np.ndarray, centre: np.ndarray,
               step: np.ndarray) -> np.ndarray:
    """An interval end next to pixel centre ``centre`` of hit triangle ``tri``: that pixel if
    the reference's predicate (and bounding box) has it inside, else the next one inward
    (``step``)."""
    t = hit[tri]
    inside = inside_triangles(np.stack([tx[t], ty[t]], axis=-1), col, centre)
    inside &= (centre >= row_lo[t]) & (centre <= row_hi[t])
    return np.where(inside, centre, centre + step)
