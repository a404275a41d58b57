"""The sensor models: what the simulator shows of the sheet.

- The nominal one (``observe``, the paper's): ``num_observed`` vertices drawn uniformly from all
  900 each step, seen with Gaussian noise, wherever they are.
- The camera-like one (``observe_camera``, ``CameraView``): only vertices a camera above the
  sheet would see, inside its field of view, not under the instrument and not where the sheet
  covers itself, then up to ``num_observed`` of those, with the same noise (docs/sheet-world.md,
  "The camera sensor").

What both produce is the contract's ``tissue_contract.observation.Observation``; a vertex the
sensor cannot see is simply absent."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tissue_contract.grid import DTYPE, NUM_VERTICES, SPACING, TRIANGLES
from tissue_contract.observation import Observation

from .raster import inside_triangles  # the exposure raster's point-in-triangle predicate

NUM_OBSERVED = 40
NOISE_STD = 0.02


def observe(state: np.ndarray, rng: np.random.Generator, num_observed: int = NUM_OBSERVED,
            noise_std: float = NOISE_STD) -> Observation:
    """Sample ``num_observed`` distinct vertices of ``state`` and add N(0, noise_std^2) noise."""
    if not 1 <= num_observed <= NUM_VERTICES:
        raise ValueError(f"num_observed must be in 1..{NUM_VERTICES}, got {num_observed}")
    if noise_std < 0:
        raise ValueError("noise_std must be >= 0")
    indices = rng.choice(NUM_VERTICES, size=num_observed, replace=False).astype(np.uint32)
    flat = np.asarray(state, dtype=DTYPE).reshape(NUM_VERTICES, 2)
    noise = rng.normal(0.0, noise_std, size=(num_observed, 2))
    return Observation(indices=indices, points=(flat[indices] + noise).astype(DTYPE))


def observe_batch(states: np.ndarray, rng: np.random.Generator, num_observed: int = NUM_OBSERVED,
                  noise_std: float = NOISE_STD) -> tuple[np.ndarray, np.ndarray]:
    """Observations of many states at once (for training): indices (N, M), points (N, M, 2)."""
    n = states.shape[0]
    # argsort of uniforms gives N independent draws without replacement in one call.
    indices = np.argsort(rng.random((n, NUM_VERTICES)), axis=1)[:, :num_observed]
    flat = np.asarray(states, dtype=DTYPE).reshape(n, NUM_VERTICES, 2)
    exact = np.take_along_axis(flat, indices[..., None], axis=1)
    noisy = exact + rng.normal(0.0, noise_std, size=exact.shape)
    return indices.astype(np.int64), noisy.astype(DTYPE)


# --- the camera-like sensor --------------------------------------------------------------------
FIELD_OF_VIEW = (0.10, 0.90, 0.50, 1.50)
"""(x_min, x_max, y_min, y_max) the camera sees, in the sheet's frame: centred on the targets
(x in [0.35, 0.65], y from 0.96 to 1.16), the upper half of the sheet and what pulls push
beyond its free edge; the pinned half and the outer columns are out of view."""
INSTRUMENT_WIDTH = 0.08
"""Width of the instrument's band (its shaft seen from above), in sheet units (the sheet is
one unit wide)."""
ARM_BASE = (0.5, 2.5)
"""Where the instrument's shaft leaves the view toward the arm: beyond the free edge, the side
retraction pulls toward."""


@dataclass(frozen=True)
class CameraView:
    """A camera above the sheet, looking down (``observe_camera``). A vertex is visible when its
    true position lies in ``field_of_view`` (boundary included), not within
    ``instrument_width / 2`` of the instrument's band (the segment from its tip to
    ``arm_base``; no band before the episode's first pull) and not covered by the sheet itself
    (``covered_vertices``)."""

    field_of_view: tuple[float, float, float, float] = FIELD_OF_VIEW
    instrument_width: float = INSTRUMENT_WIDTH
    arm_base: tuple[float, float] = ARM_BASE

    def __post_init__(self) -> None:
        fov = tuple(float(v) for v in self.field_of_view)
        base = tuple(float(v) for v in self.arm_base)
        if len(fov) != 4 or not np.isfinite(fov).all() or not (fov[0] < fov[1] and
                                                                fov[2] < fov[3]):
            raise ValueError("the camera's field of view is [x_min, x_max, y_min, y_max], finite, "
                             f"with x_min < x_max and y_min < y_max; got {list(fov)}")
        if not (np.isfinite(self.instrument_width) and self.instrument_width >= 0):
            raise ValueError(f"instrument_width must be finite and >= 0, got "
                             f"{self.instrument_width}")
        if len(base) != 2 or not np.isfinite(base).all():
            raise ValueError(f"the arm's base is a finite [x, y], got {list(base)}")
        object.__setattr__(self, "field_of_view", fov)
        object.__setattr__(self, "arm_base", base)
        object.__setattr__(self, "instrument_width", float(self.instrument_width))


def in_field_of_view(points: np.ndarray, view: CameraView) -> np.ndarray:
    """Whether each point (..., 2) lies in the view's rectangle (boundary included)."""
    x_min, x_max, y_min, y_max = view.field_of_view
    p = np.asarray(points, dtype=np.float64)
    return (p[..., 0] >= x_min) & (p[..., 0] <= x_max) & (p[..., 1] >= y_min) & (p[..., 1] <= y_max)


def under_instrument(points: np.ndarray, tips: np.ndarray, view: CameraView) -> np.ndarray:
    """Whether each point of (B, N, 2) lies within half the instrument's width of the segment
    from its state's tip (B, 2) to the arm's base; a NaN tip (no instrument) hides nothing."""
    p = np.asarray(points, dtype=np.float64)
    tip = np.asarray(tips, dtype=np.float64).reshape(-1, 1, 2)
    axis = np.asarray(view.arm_base, dtype=np.float64) - tip  # (B, 1, 2)
    length2 = (axis ** 2).sum(-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        t = np.clip(((p - tip) * axis).sum(-1, keepdims=True) / length2, 0.0, 1.0)
    t = np.where(length2 > 0, t, 0.0)
    distance2 = ((p - tip - t * axis) ** 2).sum(-1)
    return distance2 <= (view.instrument_width / 2) ** 2  # NaN compares False


_BIN = SPACING
"""Cell size of the vertex hash ``covered_vertices`` looks triangles' vertices up in."""


def covered_vertices(states: np.ndarray) -> np.ndarray:
    """The self-overlap rule: (B, ROWS, COLS, 2) -> (B, NUM_VERTICES) bool, True where a vertex
    lies in a sheet triangle it is not a corner of (boundary included, any winding, inside the
    triangle's bounding box, as ``exposure`` tests pixels). Where the sheet overlaps itself,
    which layer a camera above sees is ambiguous in 2-D, so the covered vertices of both layers
    are hidden: each layer's vertices lie in the other's triangles. A flat or smoothly
    stretched sheet hides none.

    Vectorised: vertices are hashed into square cells of one grid spacing; each triangle is
    tested only against the vertices of the cells its bounding box meets."""
    pts = np.asarray(states, dtype=np.float64).reshape(-1, NUM_VERTICES, 2)
    batch, triangles = pts.shape[0], TRIANGLES.shape[0]
    origin = pts.min(axis=1, keepdims=True)  # (B, 1, 2)
    cell = np.floor((pts - origin) * (1.0 / _BIN)).astype(np.int64)  # (B, V, 2)
    nbx, nby = int(cell[..., 0].max()) + 1, int(cell[..., 1].max()) + 1
    bin_of = ((np.arange(batch)[:, None] * nby + cell[..., 1]) * nbx + cell[..., 0]).ravel()
    by_bin = np.argsort(bin_of, kind="stable")
    counts = np.bincount(bin_of, minlength=batch * nbx * nby)
    starts = np.cumsum(counts) - counts
    # Triangles' corners as planar (B * T,) arrays, their bounding boxes in cells.
    x, y = pts[..., 0].ravel(), pts[..., 1].ravel()
    corner = (np.arange(batch)[:, None, None] * NUM_VERTICES + TRIANGLES).reshape(-1, 3)
    cx, cy = x[corner], y[corner]  # (B * T, 3)
    x_lo, x_hi = cx.min(axis=1), cx.max(axis=1)
    y_lo, y_hi = cy.min(axis=1), cy.max(axis=1)
    offset_x = np.repeat(origin[:, 0, 0], triangles)
    offset_y = np.repeat(origin[:, 0, 1], triangles)
    lo_x = np.floor((x_lo - offset_x) * (1.0 / _BIN)).astype(np.int64)
    lo_y = np.floor((y_lo - offset_y) * (1.0 / _BIN)).astype(np.int64)
    wide = np.minimum(np.floor((x_hi - offset_x) * (1.0 / _BIN)).astype(np.int64), nbx - 1) - lo_x + 1
    tall = np.minimum(np.floor((y_hi - offset_y) * (1.0 / _BIN)).astype(np.int64), nby - 1) - lo_y + 1
    # (triangle, cell) pairs, then (triangle, vertex) pairs, by repeat and offsets.
    cells = wide * tall
    pair = np.repeat(np.arange(cells.size), cells)
    nth = np.arange(pair.size) - np.repeat(np.cumsum(cells) - cells, cells)
    width = wide[pair]
    pair_bin = (((pair // triangles) * nby + lo_y[pair] + nth // width) * nbx
                + lo_x[pair] + nth % width)
    found = counts[pair_bin]
    tri = np.repeat(pair, found)  # flat (state, triangle)
    nth = np.arange(tri.size) - np.repeat(np.cumsum(found) - found, found)
    vertex = by_bin[np.repeat(starts[pair_bin], found) + nth]  # flat (state, vertex)
    own = corner[tri]
    keep = (own[:, 0] != vertex) & (own[:, 1] != vertex) & (own[:, 2] != vertex)
    # Within the triangle's bounding box too: the edge functions alone take a zero-area
    # triangle's whole line.
    px, py = x[vertex], y[vertex]
    keep &= (x_lo[tri] <= px) & (px <= x_hi[tri]) & (y_lo[tri] <= py) & (py <= y_hi[tri])
    tri, vertex, px, py = tri[keep], vertex[keep], px[keep], py[keep]
    inside = inside_triangles(np.stack([cx[tri], cy[tri]], axis=-1), px, py)
    covered = np.zeros(batch * NUM_VERTICES, dtype=bool)
    covered[vertex[inside]] = True
    return covered.reshape(batch, NUM_VERTICES)


def visible_vertices(states: np.ndarray, view: CameraView,
                     instrument_tips: np.ndarray | None = None) -> np.ndarray:
    """What the camera sees of each state: (B, ROWS, COLS, 2) and the instrument's tips (B, 2)
    (NaN rows or None: no instrument in view) -> (B, NUM_VERTICES) bool."""
    pts = np.asarray(states, dtype=np.float64).reshape(-1, NUM_VERTICES, 2)
    visible = in_field_of_view(pts, view) & ~covered_vertices(pts)
    if instrument_tips is not None:
        visible &= ~under_instrument(pts, instrument_tips, view)
    return visible


def observe_camera(state: np.ndarray, rng: np.random.Generator, view: CameraView,
                   instrument_tip: np.ndarray | None = None, num_observed: int = NUM_OBSERVED,
                   noise_std: float = NOISE_STD) -> Observation:
    """The camera-like sensor: up to ``num_observed`` distinct vertices drawn among those the
    camera sees (``visible_vertices``; all of them where fewer are visible), with N(0,
    noise_std^2) noise as ``observe``. Nothing visible: the contract's empty cloud (a blind
    frame). ``instrument_tip`` (2,): where the instrument holds the sheet (None: no
    instrument)."""
    if not 1 <= num_observed <= NUM_VERTICES:
        raise ValueError(f"num_observed must be in 1..{NUM_VERTICES}, got {num_observed}")
    if noise_std < 0:
        raise ValueError("noise_std must be >= 0")
    flat = np.asarray(state, dtype=DTYPE).reshape(NUM_VERTICES, 2)
    tips = None if instrument_tip is None else np.asarray(instrument_tip, dtype=np.float64)[None]
    seen = np.flatnonzero(visible_vertices(flat[None], view, tips)[0])
    count = min(num_observed, seen.size)
    indices = rng.choice(seen, size=count, replace=False).astype(np.uint32)
    noise = rng.normal(0.0, noise_std, size=(count, 2))
    return Observation(indices=indices, points=(flat[indices] + noise).astype(DTYPE))
