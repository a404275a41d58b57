"""The nominal sensor model: a random subset of vertices, seen with Gaussian noise.

What it produces is the contract's ``tissue_contract.observation.Observation``."""
from __future__ import annotations

import numpy as np

from tissue_contract.grid import DTYPE, NUM_VERTICES
from tissue_contract.observation import Observation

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
