"""An observation as the wire carries it (``codecs.encode_observation``): observed vertex
indices and their positions. How observations are drawn is the model's sensor model
(``tissue_model.observation``)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Observation:
    """Observed vertex indices (M,) uint32 and their noisy positions (M, 2) float32."""

    indices: np.ndarray
    points: np.ndarray

    def __post_init__(self) -> None:
        if self.indices.shape[0] != self.points.shape[0]:
            raise ValueError("indices and points differ in length")
