"""Many episodes of the sheet world at once: what ``SheetWorld`` does to one state, for N states
in one call, on the project's batched kernels. ``vector.SheetVectorEnv`` steps on it.

Each function is ``SheetWorld``'s rule written for a batch, with the same float operations in
the same order, so N episodes here are N ``SheetWorld`` episodes bit for bit
(tests/gym/test_gym_vector.py proves it against N ``SheetEnv``):

- ``initial_states``: ``make_episode`` of many episodes, each episode's draws from its own
  ``episode_rng`` (as there), the meshes from one ``states_from_draws`` call (the scenario's
  batched generator; its relaxation does not depend on the batch).
- ``pull_states``: ``SheetWorld.apply_pull`` of one pull per state, each with its episode's
  relaxation: ``physics.pull``'s patch move, then the relaxation kernel
  (``tissue_planner.fast_pulls.relax_fields``, bit for bit ``physics._relax_fields``).
- ``exposures``: ``tissue_model.exposure.exposure`` of each state, through the planner's
  compiled raster (``tissue_planner.fast.exposures``, bit for bit ``exposure_batch_planar``);
  non-finite states take the numpy path.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tissue_contract.grid import DTYPE, NUM_VERTICES, REFERENCE
from tissue_contract.observation import Observation
from tissue_contract.target import Target
from tissue_model.exposure import DEFAULT_RASTER, exposure_batch
from tissue_model.grasp import GRASP_TOLERANCE
from tissue_model.observation import observe
from tissue_model.physics import PULL_RADIUS, held_mask, pull_weights
from tissue_model.scenarios import (InitialDraws, Scenario, draw_initial, episode_rng,
                                    observation_rng, states_from_draws)
from tissue_planner import fast
from tissue_planner.fast_pulls import relax_fields
from tissue_sim.faults import SensorFaults, corrupt, fault_rng


@dataclass(frozen=True)
class Episodes:
    """The initial states of many episodes and their (hidden) relaxation parameters."""

    states: np.ndarray  # (N, ROWS, COLS, 2) float32
    alpha: np.ndarray  # (N,) float32
    steps: np.ndarray  # (N,) int


def initial_states(scenario: Scenario, seeds: np.ndarray, episodes: np.ndarray) -> Episodes:
    """Episode ``episodes[k]`` of world seed ``seeds[k]`` for each k: ``make_episode``'s states."""
    draws = [draw_initial(scenario, episode_rng(int(s), int(e)), 1)
             for s, e in zip(seeds, episodes)]
    joined = InitialDraws(**{field: np.concatenate([getattr(d, field) for d in draws])
                             for field in InitialDraws.__dataclass_fields__})
    return Episodes(states_from_draws(scenario, joined, relax_fields), joined.alpha, joined.steps)


def nearest_vertices(states: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``physics.nearest_vertex`` of each state (N, ROWS, COLS, 2) and point (N, 2): vertex
    indices (N,) and distances (N,), float64 as there."""
    flat = np.asarray(states, dtype=np.float64).reshape(-1, NUM_VERTICES, 2)
    dist2 = ((flat - np.asarray(points, dtype=np.float64)[:, None, :]) ** 2).sum(-1)
    vertex = dist2.argmin(axis=1)
    return vertex, np.sqrt(dist2[np.arange(vertex.size), vertex])


def grasp_outcomes(states: np.ndarray, grasps: np.ndarray, releases: np.ndarray,
                   tolerance: float = GRASP_TOLERANCE
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``SheetWorld.check_pull`` and ``grasp.pull_outcome`` per pull: (grasped vertex, distance,
    displacement release - grasp (float64, as the world measures it), moved (bool), missed
    (bool)). Neither moved nor missed: a zero displacement, the sheet stays."""
    grasps = np.asarray(grasps, dtype=np.float64)
    displacement = np.asarray(releases, dtype=np.float64) - grasps
    vertex, distance = nearest_vertices(states, grasps)
    missed = distance > tolerance
    moved = ~missed & displacement.any(axis=1)
    return vertex, displacement, moved, missed


def pull_states(states: np.ndarray, vertices: np.ndarray, displacements: np.ndarray,
                alpha: np.ndarray, steps: np.ndarray, radius: float = PULL_RADIUS) -> np.ndarray:
    """One pull of each state (N, ROWS, COLS, 2): grasp vertex ``vertices[k]`` moved by
    ``displacements[k]``, relaxed with the episode's ``alpha[k]``, ``steps[k]``;
    ``physics.pull`` of each, bit for bit. Returns the new states (N, ROWS, COLS, 2) float32."""
    disp = np.asarray(displacements, dtype=DTYPE).reshape(-1, 2)
    weights = pull_weights(vertices, radius)
    offset = np.moveaxis(np.asarray(states, dtype=DTYPE) - REFERENCE, -1, 1)  # planar (N, 2, R, C)
    u = np.ascontiguousarray(offset + weights[:, None] * disp[:, :, None, None])
    relax_fields(u, (~held_mask(weights)).astype(DTYPE), np.asarray(alpha, dtype=DTYPE),
                 np.asarray(steps, dtype=np.intp))
    out = np.empty(np.shape(states), dtype=DTYPE)
    np.add(np.moveaxis(u, 1, -1), REFERENCE, out=out)
    return out


def state_exposures(states: np.ndarray, target: Target) -> np.ndarray:
    """``exposure.exposure`` of each state (N, ROWS, COLS, 2) -> (N,) float64."""
    states = np.asarray(states, dtype=DTYPE)
    if not fast.all_finite(states):
        return exposure_batch(states, target)
    planar = np.ascontiguousarray(np.moveaxis(states, -1, 1))
    return fast.exposures(planar, target, DEFAULT_RASTER)


def observe_states(states: np.ndarray, seeds: np.ndarray, episodes: np.ndarray, step: np.ndarray,
                 frame: int, num_observed: int, noise_std: float,
                 faults: SensorFaults) -> list[Observation]:
    """``SheetWorld``'s frame ``frame`` of each state: the sensor's draw from its own stream
    (seed, episode, step, frame), faults from theirs. One draw per state: each stream is its
    own generator, as in the graph."""
    out = []
    for k in range(states.shape[0]):
        s, e, t = int(seeds[k]), int(episodes[k]), int(step[k])
        obs = observe(states[k], observation_rng(s, e, t, frame), num_observed, noise_std)
        if not faults.clean:
            obs = corrupt(obs, faults, fault_rng(s, e, t, frame))
        out.append(obs)
    return out
