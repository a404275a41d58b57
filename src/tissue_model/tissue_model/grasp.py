"""The grasp rule: what a pull does to the true sheet (moved, no-op or missed grasp).

One rule for the simulator (``tissue_sim.world.SheetWorld.apply_pull``), the planner (which
avoids grasp points off the sheet) and the tools that judge recorded pulls (``classify_pull``).
"""
from __future__ import annotations

from enum import Enum

import numpy as np

from .physics import nearest_vertex

GRASP_TOLERANCE = 0.05
"""A grasp point farther than this from every vertex of the true sheet is off the sheet."""


class PullOutcome(str, Enum):
    """What an executable pull does to the sheet."""

    MOVED = "moved"
    NOOP = "noop"
    """Zero displacement: the planner's "nothing helps" answer; the gripper stays idle."""
    MISSED = "missed"
    """The grasp point is off the sheet: the gripper closes on nothing, the step is spent."""


def pull_outcome(distance: float, displacement: np.ndarray, tolerance: float) -> PullOutcome:
    """The simulator's rule, from the grasp point's distance to the nearest true vertex and the
    pull's displacement (release minus grasp)."""
    if distance > tolerance:
        return PullOutcome.MISSED
    return PullOutcome.MOVED if np.asarray(displacement).any() else PullOutcome.NOOP


def classify_pull(true_state: np.ndarray, grasp_point: np.ndarray, release_point: np.ndarray,
                  tolerance: float = GRASP_TOLERANCE) -> PullOutcome:
    """What ``SheetWorld.apply_pull`` does with this pull on ``true_state`` (a pull it accepts:
    finite, within the maximum displacement), for tools that judge recorded pulls."""
    grasp = np.asarray(grasp_point, dtype=np.float64)
    displacement = np.asarray(release_point, dtype=np.float64) - grasp
    return pull_outcome(nearest_vertex(true_state, grasp)[1], displacement, tolerance)
