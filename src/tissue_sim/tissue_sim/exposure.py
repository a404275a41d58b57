"""Target exposure: the share of the target's area that no sheet triangle covers.

The target is an axis-aligned rectangle. Exposure is computed on a raster of pixel centres
over it (``Raster``): a pixel is covered when its centre lies in any of the sheet's triangles
(boundary included, the union of the cells, so folds and overlaps count once).

Two implementations give the same numbers, bit for bit:

- ``exposure_batch_pixelwise`` (the reference): every triangle whose bounding box meets the
  target is tested against every pixel centre of its bounding box with three edge functions.
- ``exposure_batch`` (the fast path, for rasters up to 64 rows): each triangle covers, in each
  pixel column it spans, one interval of pixel rows. A pixel column of the raster is one 64-bit
  word, so a triangle's coverage of a column is a bit mask and the union over triangles is a
  bitwise OR; exposure is one minus the population count. The interval ends come from the
  triangle's two edges that bound that column; where an end lies within ``_NEAR`` of a pixel
  centre (the only place where rounding could decide) the reference's edge-function predicate
  decides, so both implementations agree exactly. Only rows of cells that reach the target are
  looked at, so the cost scales with the covered area, not with the sheet.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .grid import COLS, DTYPE, NUM_VERTICES, ROWS, TRIANGLES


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


def _pixel_frame(target: Target, raster: Raster) -> tuple[np.ndarray, np.ndarray]:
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
    origin, scale = _pixel_frame(target, raster)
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


# --- fast path -------------------------------------------------------------------------------
_WORD = 64
"""Raster rows per bit mask: one uint64 word per pixel column."""
_ALL_BITS = np.uint64(2**_WORD - 1)
_NEAR = 1e-6
"""Interval ends closer than this to a pixel centre are decided by the reference predicate.
The float64 interval ends are within ~1e-12 pixel of the exact ones, so this is very safe."""
_CHUNK = 256
"""States per pass: keeps a pass's arrays in cache."""

# Every triangle is one of two shapes relative to its cell's first vertex a = (i, j): the
# offsets of its corners (in reference vertex order) as rows (di) and columns (dj).
_SHAPES = np.unique(TRIANGLES - TRIANGLES.min(axis=1, keepdims=True), axis=0)
_SHAPE_DI, _SHAPE_DJ = _SHAPES // COLS, _SHAPES % COLS
assert _SHAPES.shape[0] * (ROWS - 1) * (COLS - 1) == TRIANGLES.shape[0]
assert set(_SHAPE_DI.ravel()) <= {0, 1} and set(_SHAPE_DJ.ravel()) <= {0, 1}
_CELL_COLS = COLS - 1
_CELL_CORNERS = ((0, 0), (0, 1), (1, 0), (1, 1))
"""A cell's corners as (row, column) offsets from its first vertex."""
_TRIANGLE_SLOTS = 2 * _SHAPE_DI + _SHAPE_DJ
"""(shapes, 3): each triangle shape's corners as indices into _CELL_CORNERS."""


def exposure_batch(states: np.ndarray, target: Target, raster: Raster = DEFAULT_RASTER) -> np.ndarray:
    """Exposure of each state in a batch; states (B, ROWS, COLS, 2) -> (B,) float64 in [0, 1]."""
    states = np.asarray(states, dtype=DTYPE)
    if raster.rows > _WORD:
        return exposure_batch_pixelwise(states, target, raster)
    origin, scale = _pixel_frame(target, raster)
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
    layout ``physics.pull_batch_linear(..., planar=True)`` returns. Same results."""
    fields = np.asarray(fields, dtype=DTYPE)
    if raster.rows > _WORD:
        return exposure_batch_pixelwise(np.moveaxis(fields, 1, -1), target, raster)
    origin, scale = _pixel_frame(target, raster)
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


def _to_pixel(value: np.floating, origin: np.floating, scale: np.floating) -> np.floating:
    return (value - origin) * scale - np.float32(0.5)


def _reach_threshold(origin_y: np.float32, scale_y: np.float32) -> np.float32:
    """The smallest float32 y whose pixel y is >= 0. The float32 pixel transform is monotone,
    so ``y >= it`` is exactly ``pixel y >= 0``; a few ulp steps from the estimate find it."""
    y = np.float32(origin_y + np.float32(0.5) / scale_y)
    while _to_pixel(y, origin_y, scale_y) < 0:
        y = np.nextafter(y, np.float32(np.inf))
    while _to_pixel(np.nextafter(y, np.float32(-np.inf)), origin_y, scale_y) >= 0:
        y = np.nextafter(y, np.float32(-np.inf))
    return y


def _exposure_chunk(xs: np.ndarray, ys: np.ndarray, reaches: np.ndarray, origin: np.ndarray,
                    scale: np.ndarray, raster: Raster) -> np.ndarray:
    """Exposure of states given by their x and y (n, ROWS, COLS) (any strides); ``reaches``
    (n, ROWS) marks the rows with a vertex at or above the raster's first pixel row."""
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
    base = cell_s * (2 * COLS) + cell_j
    flat_x, flat_y = px.reshape(-1), py.reshape(-1)
    cell_x = np.stack([flat_x[base + di * COLS + dj] for di, dj in _CELL_CORNERS], axis=1)
    cell_y = np.stack([flat_y[base + di * COLS + dj] for di, dj in _CELL_CORNERS], axis=1)
    # Corners of the cells' triangles in reference vertex order, float64 (as the reference).
    tx = cell_x.astype(np.float64)[:, _TRIANGLE_SLOTS].reshape(-1, 3)
    ty = cell_y.astype(np.float64)[:, _TRIANGLE_SLOTS].reshape(-1, 3)
    col_lo, col_hi = _pixel_range(tx, nx)
    row_lo, row_hi = _pixel_range(ty, ny)
    hit = np.flatnonzero((col_lo <= col_hi) & (row_lo <= row_hi))
    if hit.size == 0:
        return np.ones(batch)
    tx, ty = tx[hit], ty[hit]
    tri_b = strip_b[cell_s[hit // _SHAPES.shape[0]]]
    tri_rows = (row_lo[hit], row_hi[hit])

    # 3. Column segments: sorted by x the corners are v0, v1, v2; columns left of v1 are bounded
    # by the edges v0-v2 and v0-v1, the others by v0-v2 and v1-v2. Left segments are [0, K),
    # right ones [K, 2K).
    x0, x1, x2, y0, y1, y2 = _sort_by_x(tx, ty)
    with np.errstate(divide="ignore", invalid="ignore"):
        slope02 = np.where(x2 > x0, (y2 - y0) / (x2 - x0), 0.0)
        slope01 = np.where(x1 > x0, (y1 - y0) / (x1 - x0), 0.0)
        slope12 = np.where(x2 > x1, (y2 - y1) / (x2 - x1), 0.0)
    # A triangle of zero width covers its one column over its whole height.
    thin = x2 == x0
    y0 = np.where(thin, np.minimum(np.minimum(y0, y1), y2), y0)
    y1 = np.where(thin, np.maximum(np.maximum(ty[:, 0], ty[:, 1]), ty[:, 2]), y1)
    num_tri = tri_b.size
    first = np.maximum(np.ceil(np.concatenate([x0, x1])), 0.0)
    width = np.minimum(np.concatenate([np.ceil(x1) - 1.0, np.floor(x2)]), nx - 1.0) - first + 1.0
    # Widest segments first, so the segments still active at column offset o are a prefix.
    nonempty = np.flatnonzero(width > 0)
    order = nonempty[np.argsort(-width[nonempty].astype(np.int16), kind="stable")]
    first, width = first[order], width[order].astype(np.intp)
    segment_tri = order % num_tri
    right = order >= num_tri
    start_x = np.where(right, x1[segment_tri], x0[segment_tri])
    short_slope = np.where(right, slope12[segment_tri], slope01[segment_tri])
    short_y = np.where(right, y1[segment_tri], y0[segment_tri]) + short_slope * (first - start_x)
    long_slope = slope02[segment_tri]
    long_y = y0[segment_tri] + long_slope * (first - x0[segment_tri])  # at the first column
    key = tri_b[segment_tri] * nx + first.astype(np.intp)

    # 4. One pass per column offset (a handful), all segments still active at once: interval
    # ends (clipped to just outside the raster: -0.5 and ny - 0.5 are never near a centre),
    # exact fix-ups, bit masks. Masks of one column are summed (ufunc.at is fast for add); where
    # a column's masks overlapped (folds, shared edges), the population count of the sum falls
    # short of the sum of counts, and those columns are ORed exactly instead.
    active = _segments_wider_than(width)
    total = np.zeros(batch * nx, dtype=np.uint64)
    bits = np.zeros(batch * nx, dtype=np.uint32)
    pair_keys = np.empty(int(width.sum()), dtype=np.intp)
    pair_masks = np.empty(pair_keys.size, dtype=np.uint64)
    ends = np.empty((2, width.size))
    done = 0
    for offset, n in enumerate(active):
        if offset:
            long_y[:n] += long_slope[:n]
            short_y[:n] += short_slope[:n]
            key[:n] += 1
        lo_hi = ends[:, :n]
        np.minimum(long_y[:n], short_y[:n], out=lo_hi[0])
        np.maximum(long_y[:n], short_y[:n], out=lo_hi[1])
        np.maximum(lo_hi, -0.5, out=lo_hi)
        np.minimum(lo_hi, ny - 0.5, out=lo_hi)
        lo = np.ceil(lo_hi[0])
        hi = np.floor(lo_hi[1])
        centre = np.rint(lo_hi)
        near = np.flatnonzero(np.abs(lo_hi - centre) < _NEAR)
        if near.size:
            end, seg = np.divmod(near, n)
            fixed = _exact_end(tx, ty, tri_rows, segment_tri[seg], first[seg] + offset,
                               centre[end, seg], np.where(end == 0, 1.0, -1.0))
            lo[seg[end == 0]] = fixed[end == 0]
            hi[seg[end == 1]] = fixed[end == 1]
        # Rows lo..hi: all-ones shifted right by 63 - hi, and left by lo (shifts >= 64 give 0).
        np.subtract(63.0, hi, out=hi)
        mask = np.right_shift(_ALL_BITS, hi.astype(np.uint64))
        mask &= np.left_shift(_ALL_BITS, lo.astype(np.uint64))
        np.add.at(total, key[:n], mask)
        np.add.at(bits, key[:n], np.bitwise_count(mask).astype(np.uint32))
        pair_keys[done:done + n] = key[:n]
        pair_masks[done:done + n] = mask
        done += n
    overlapped = np.bitwise_count(total) != bits
    if overlapped.any():
        redo = np.flatnonzero(overlapped[pair_keys])
        exact = np.zeros_like(total)
        np.bitwise_or.at(exact, pair_keys[redo], pair_masks[redo])
        total[overlapped] = exact[overlapped]
    count = np.bitwise_count(total).reshape(batch, nx).sum(axis=1)
    return 1.0 - count / (nx * ny)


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


def _sort_by_x(tx: np.ndarray, ty: np.ndarray) -> tuple[np.ndarray, ...]:
    """Corners sorted by x (a three-element sorting network), with their y."""
    xs, ys = [tx[:, k] for k in range(3)], [ty[:, k] for k in range(3)]
    for i, j in ((0, 1), (1, 2), (0, 1)):
        swap = xs[i] > xs[j]
        xs[i], xs[j] = np.where(swap, xs[j], xs[i]), np.where(swap, xs[i], xs[j])
        ys[i], ys[j] = np.where(swap, ys[j], ys[i]), np.where(swap, ys[i], ys[j])
    return (*xs, *ys)


def _exact_end(tx: np.ndarray, ty: np.ndarray, tri_rows: tuple[np.ndarray, np.ndarray],
               tri: np.ndarray, col: np.ndarray, centre: np.ndarray, step: np.ndarray) -> np.ndarray:
    """An interval end that lies next to pixel centre ``centre``: that pixel if the reference's
    predicate (and bounding box) has it inside, else the next one inward (``step``)."""
    corners = np.stack([tx[tri], ty[tri]], axis=-1)
    inside = _inside_triangles(corners, col, centre)
    inside &= (centre >= tri_rows[0][tri]) & (centre <= tri_rows[1][tri])
    return np.where(inside, centre, centre + step)
