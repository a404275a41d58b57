"""The episode loop in one process, calling the same modules as the ROS graph.

For long sweeps: no DDS, no bags. A test asserts that it gives the same exposures as the graph,
episode for episode: the data take the same float32 path (states, observations and estimates
are float32 on the wire and here), and the planner is a pure function of the mesh.
"""
from __future__ import annotations

from tqdm import tqdm

from tissue_estimator.estimators import Estimator
from tissue_planner.planner import Planner
from tissue_sim.exposure import exposure
from tissue_sim.observation import NOISE_STD, NUM_OBSERVED
from tissue_sim.scenarios import get_scenario
from tissue_sim.world import SheetWorld

from .metrics import EpisodeRecord


def run_inprocess(scenario: str, seed: int, episodes: int, steps: int, estimator: Estimator,
                  planner: Planner, num_observed: int = NUM_OBSERVED, noise_std: float = NOISE_STD,
                  first_episode: int = 0, progress: bool = False) -> list[EpisodeRecord]:
    """Run ``episodes`` episodes of ``steps`` pulls; exposures as the graph's runner measures them."""
    world = SheetWorld(get_scenario(scenario), seed, num_observed=num_observed, noise_std=noise_std,
                       pulls_per_episode=steps, first_episode=first_episode)
    target = planner.target
    records = []
    for _ in tqdm(range(episodes), disable=not progress, desc=f"{estimator.method} in-process"):
        step = world.reset()
        record = EpisodeRecord(index=step.episode, exposures=[exposure(step.state, target)])
        for _ in range(steps):
            estimate = estimator.estimate(step.observation, step.state)
            plan = planner.plan(estimate)
            step = world.apply_pull(plan.grasp_point, plan.release_point)
            record.exposures.append(exposure(step.state, target))
        records.append(record)
    return records
