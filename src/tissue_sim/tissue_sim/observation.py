"""The sensor model: a random subset of vertices, seen with Gaussian noise."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .grid import DTYPE, NUM_VERTICES

NUM_OBSERVED = 40
NOISE_STD = 0.02


@dataclass(frozen=True)
class Observation:
    """Observed vertex indices (M,) uint32 and their noisy positions (M, 2) float32."""

    indices: np.ndarray
    points: np.ndarray

    def __post_init__(self) -> None:
        if self.indices.shape[0] != self.points.shape[0]:
            raise ValueError("indices and points differ in length")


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
