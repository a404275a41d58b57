"""States an estimator meets in the loop: initial states and the states after one and two pulls
the planner chose on an estimate, executed by the simulator's own rule (the true vertex nearest
the grasp point, a missed grasp beyond the tolerance, the episode's own relaxation). No ROS.

Training (the learned estimator sees step-2 observations), the process-noise measurement of
fusion and the benchmarks all draw their post-pull states here, so they agree on what "after a
pull" means.
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from tissue_contract.observation import Observation
from tissue_model.grasp import GRASP_TOLERANCE, PullOutcome, pull_outcome
from tissue_model.observation import NOISE_STD, NUM_OBSERVED, observe
from tissue_model.physics import nearest_vertex, pull
from tissue_model.scenarios import Scenario, sample_states
from tissue_planner.planner import Planner, PlannerConfig, paper_budget

MeshEstimator = Callable[[np.ndarray, np.ndarray], np.ndarray]
"""(indices (M,), points (M, 2)) -> estimated (ROWS, COLS, 2) mesh the planner plans on."""


@dataclass(frozen=True)
class Rollouts:
    """``states[s]`` (N, ROWS, COLS, 2) float32: the true states after ``s`` pulls (s = 0..steps),
    with the observations the pulls were planned from, the pulls as the planner sent them (grasp
    vertex on the estimate, grasp point, displacement) and whether the world missed the grasp."""

    states: list[np.ndarray]
    observations: list[list[Observation]]
    grasp_vertices: list[np.ndarray]
    grasp_points: list[np.ndarray]
    displacements: list[np.ndarray]
    missed: list[np.ndarray]


def rollouts(scenario: Scenario, rng: np.random.Generator, count: int, estimate: MeshEstimator,
             steps: int = 2, num_observed: int = NUM_OBSERVED, noise_std: float = NOISE_STD,
             planner_config: PlannerConfig | None = None,
             grasp_tolerance: float = GRASP_TOLERANCE) -> Rollouts:
    """``count`` random initial states and what ``steps`` planner pulls on ``estimate`` make of
    them. Observations are drawn from ``rng`` (so they differ from any episode's). The planner
    searches the paper's budget unless ``planner_config`` says otherwise (the shipped models
    were trained on such rollouts)."""
    drawn = sample_states(scenario, rng, count)
    planner = Planner(scenario.target, planner_config or paper_budget())
    states = [drawn.states.copy()]
    grasps, points, disps, missed = [], [], [], []
    seen: list[list[Observation]] = []
    for _ in range(steps):
        current = states[-1]
        after = current.copy()
        g = np.empty(count, dtype=np.int64)
        p = np.empty((count, 2))
        d = np.empty((count, 2))
        miss = np.zeros(count, dtype=bool)
        seen.append([])
        for k in range(count):
            obs = observe(current[k], rng, num_observed, noise_std)
            seen[-1].append(obs)
            plan = planner.plan(estimate(obs.indices, obs.points))
            g[k], p[k], d[k] = plan.grasp_vertex, plan.grasp_point, plan.displacement
            vertex, distance = nearest_vertex(current[k], plan.grasp_point)
            outcome = pull_outcome(distance, plan.displacement, grasp_tolerance)
            miss[k] = outcome is PullOutcome.MISSED
            if outcome is PullOutcome.MOVED:
                after[k] = pull(current[k], vertex, plan.displacement, drawn.relaxation(k))
        states.append(after)
        grasps.append(g)
        points.append(p)
        disps.append(d)
        missed.append(miss)
    return Rollouts(states, seen, grasps, points, disps, missed)
