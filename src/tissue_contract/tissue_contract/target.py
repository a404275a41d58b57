"""The target rectangle: where the tissue must be exposed, as the wire carries it (a polygon of
float32 corners, ``codecs.encode_target``). How much of it is exposed is the model's business
(``tissue_model.exposure``)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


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
    def from_corners(cls, points: np.ndarray) -> Target:
        """The rectangle spanned by a polygon's points (the wire form of a target)."""
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        if pts.shape[0] < 3 or not np.isfinite(pts).all():
            raise ValueError("a target needs at least 3 finite corners")
        x0, y0 = pts.min(0)
        x1, y1 = pts.max(0)
        if not (x1 > x0 and y1 > y0):
            raise ValueError("a target must have positive area")
        return cls(float(x0), float(x1), float(y0), float(y1))
