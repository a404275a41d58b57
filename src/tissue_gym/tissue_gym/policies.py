"""Policies for ``SheetEnv``: the project's sampling planner, and the baseline a user tries first.

Each maps one observation to one action ``(grasp x, grasp y, dx, dy)`` (``SheetEnv``'s action
space) and keeps what it decided last (``last``), so a caller can log it.

- ``PlannerPolicy`` (``belief`` observations): ``tissue_planner.planner.Planner`` on the
  belief's mean, covariance and modes, the action its plan's grasp point and release minus
  grasp. The world then gets the very pull the study's in-process loop hands it.
- ``HeuristicPolicy`` (``points`` observations): ``heuristic_pull``, the observed vertex nearest
  the target pulled straight away from it by the largest displacement.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from tissue_contract.target import Target
from tissue_model.physics import MAX_PULL_DISPLACEMENT
from tissue_planner.config import Plan, PlannerConfig, paper_budget
from tissue_planner.planner import Planner

AWAY_FROM_TARGET = np.array([0.0, -1.0])
"""Straight away from the target: both scenarios' targets lie at or beyond the sheet's free
edge (y = 1), over the sheet's +y side, so away is -y (toward the pinned row)."""


def distance_to_target(points: np.ndarray, target: Target) -> np.ndarray:
    """(N,) distance of each point (N, 2) to the target rectangle (0 inside)."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    dx = np.maximum(np.maximum(target.x_min - pts[:, 0], pts[:, 0] - target.x_max), 0.0)
    dy = np.maximum(np.maximum(target.y_min - pts[:, 1], pts[:, 1] - target.y_max), 0.0)
    return np.hypot(dx, dy)


def heuristic_pull(points: np.ndarray, target: Target,
                   length: float = MAX_PULL_DISPLACEMENT) -> tuple[np.ndarray, np.ndarray]:
    """(grasp point, displacement): the point (N, 2) nearest the target rectangle (among those
    inside it, the one nearest its centre) moved ``length`` away from the target. No points (a
    blind frame): a zero displacement at the target's centre, a pull that moves nothing."""
    centre = np.array([(target.x_min + target.x_max) / 2, (target.y_min + target.y_max) / 2])
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    if pts.shape[0] == 0:
        return centre, np.zeros(2)
    to_centre = np.hypot(*(pts - centre).T)
    best = int(np.lexsort((to_centre, distance_to_target(pts, target)))[0])
    return pts[best].copy(), AWAY_FROM_TARGET * float(length)


class HeuristicPolicy:
    """``heuristic_pull`` on the observed points of a ``points`` observation."""

    def __init__(self, target: Target, length: float = MAX_PULL_DISPLACEMENT) -> None:
        self.target = target
        self.length = float(length)
        self.last: tuple[np.ndarray, np.ndarray] | None = None

    def __call__(self, observation: dict[str, np.ndarray]) -> np.ndarray:
        seen = np.asarray(observation["points"])[np.asarray(observation["mask"]).astype(bool)]
        self.last = heuristic_pull(seen, self.target, self.length)
        return np.concatenate(self.last)


class PlannerPolicy:
    """The sampling planner on a ``belief`` observation (default: the paper's search size)."""

    def __init__(self, target: Target, config: PlannerConfig | None = None) -> None:
        self.planner = Planner(target, paper_budget() if config is None else config)
        self.last: Plan | None = None

    def __call__(self, observation: dict[str, Any]) -> np.ndarray:
        self.last = self.planner.plan(observation["mean"], observation.get("covariance"),
                                      observation.get("modes"))
        grasp = np.asarray(self.last.grasp_point, dtype=np.float64)
        return np.concatenate([grasp, np.asarray(self.last.release_point) - grasp])
