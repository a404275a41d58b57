"""Named scenarios: where the target lies and how random initial states are drawn.

``paper`` reproduces the paper's setting: the target straddles the flat sheet's free edge
(the flat sheet covers about 27% of it), initial states are a small rigid shift plus 2-5
random pulls anywhere. Good pulls there hardly depend on the exact state.

``beyond_edge`` puts the target just beyond the flat sheet's free edge; it is covered only
where random pulls on the upper half of the sheet pushed the sheet over it, so which vertices
moved decides the right pull and estimation quality decides the outcome.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tissue_contract.target import Target
from tissue_contract.grid import COLS, DTYPE, NUM_VERTICES, REFERENCE, ROWS
from .physics import Relaxation, RelaxFields, held_mask, pull_weights, relax


@dataclass(frozen=True)
class Scenario:
    """A target placement and the random initial-state generator that goes with it."""

    name: str
    target: Target
    shift_x: tuple[float, float]
    """Range of the initial rigid shift in x."""
    shift_y: tuple[float, float]
    """Range of the initial rigid shift in y."""
    init_pulls: tuple[int, int]
    """Inclusive range of the number of random initial pulls."""
    init_min_grasp_row: int
    """Initial pulls grasp rows >= this."""
    init_patch_radius: float
    init_max_displacement: float
    """Initial pull displacements are uniform in a disc of this radius."""
    alpha_range: tuple[float, float] = (0.15, 0.35)
    steps_range: tuple[int, int] = (5, 15)


SCENARIOS: dict[str, Scenario] = {
    "paper": Scenario(
        name="paper",
        target=Target(0.35, 0.65, 0.96, 1.11),
        shift_x=(-0.05, 0.05), shift_y=(-0.15, 0.05),
        init_pulls=(2, 5), init_min_grasp_row=0,
        init_patch_radius=0.10, init_max_displacement=0.25),
    "beyond_edge": Scenario(
        name="beyond_edge",
        target=Target(0.35, 0.65, 1.005, 1.155),
        shift_x=(0.0, 0.0), shift_y=(0.0, 0.0),
        init_pulls=(2, 5), init_min_grasp_row=17,
        init_patch_radius=0.115, init_max_displacement=0.25),
}

DEFAULT_SCENARIO = "paper"
"""The scenario every node, trainer and environment runs unless told otherwise (the paper's)."""


def get_scenario(name: str) -> Scenario:
    """Look a scenario up by name, with an error that lists the known ones."""
    try:
        return SCENARIOS[name]
    except KeyError:
        raise ValueError(f"unknown scenario {name!r}; known: {', '.join(SCENARIOS)}") from None


@dataclass(frozen=True)
class RandomStates:
    """A batch of random initial states with the relaxation parameters of their episodes."""

    states: np.ndarray  # (N, ROWS, COLS, 2) float32
    alpha: np.ndarray  # (N,)
    steps: np.ndarray  # (N,)

    def relaxation(self, k: int) -> Relaxation:
        return Relaxation(alpha=float(self.alpha[k]), steps=int(self.steps[k]))


@dataclass(frozen=True)
class InitialDraws:
    """The random draws behind a batch of initial states: what ``sample_states`` turns into
    meshes. Benchmarks use them to ask what an estimator could do knowing part of them."""

    alpha: np.ndarray  # (N,) float32
    steps: np.ndarray  # (N,) int
    shift: np.ndarray  # (N, 2) float64
    num_pulls: np.ndarray  # (N,) int
    grasps: np.ndarray  # (N, P) flat vertex indices, P = the scenario's most initial pulls
    displacements: np.ndarray  # (N, P, 2) float32, zero for pulls past num_pulls


def draw_initial(scenario: Scenario, rng: np.random.Generator, count: int) -> InitialDraws:
    """Draw the random parameters of ``count`` initial states (the stream ``sample_states`` uses)."""
    n = int(count)
    alpha = rng.uniform(*scenario.alpha_range, size=n).astype(DTYPE)
    steps = rng.integers(scenario.steps_range[0], scenario.steps_range[1] + 1, size=n)
    shift = np.stack([rng.uniform(*scenario.shift_x, size=n), rng.uniform(*scenario.shift_y, size=n)], 1)
    num_pulls = rng.integers(scenario.init_pulls[0], scenario.init_pulls[1] + 1, size=n)
    first_vertex = scenario.init_min_grasp_row * COLS
    grasps, displacements = [], []
    for p in range(scenario.init_pulls[1]):
        grasps.append(rng.integers(first_vertex, NUM_VERTICES, size=n))
        radius = scenario.init_max_displacement * np.sqrt(rng.uniform(size=n))
        angle = rng.uniform(0.0, 2.0 * np.pi, size=n)
        disp = (radius[:, None] * np.stack([np.cos(angle), np.sin(angle)], 1)).astype(DTYPE)
        disp[p >= num_pulls] = 0.0
        displacements.append(disp)
    return InitialDraws(alpha=alpha, steps=steps, shift=shift, num_pulls=num_pulls,
                        grasps=np.stack(grasps, 1), displacements=np.stack(displacements, 1))


def states_from_draws(scenario: Scenario, draws: InitialDraws,
                      kernel: RelaxFields | None = None) -> np.ndarray:
    """The initial states (N, ROWS, COLS, 2) float32 the draws describe: a rigid shift, then each
    active pull's patch moved and the sheet relaxed with the episode's alpha and steps
    (``kernel``: the relaxation kernel, ``physics.relax``'s)."""
    n = draws.alpha.shape[0]
    u = np.broadcast_to(draws.shift.astype(DTYPE)[:, None, None, :], (n, ROWS, COLS, 2)).copy()
    for p in range(draws.grasps.shape[1]):
        weights = pull_weights(draws.grasps[:, p], scenario.init_patch_radius)
        u += weights[..., None] * draws.displacements[:, p, None, None, :]
        active = p < draws.num_pulls
        relax(u, held_mask(weights), draws.alpha, np.where(active, draws.steps, 0), kernel)
    return (u + REFERENCE).astype(DTYPE)


def sample_states(scenario: Scenario, rng: np.random.Generator, count: int) -> RandomStates:
    """Draw ``count`` random initial states, vectorised over the batch.

    Each state gets its episode's alpha ~ U(alpha_range) and steps uniform in steps_range, used
    both to relax its initial pulls and, in the simulator, for every later pull.
    """
    draws = draw_initial(scenario, rng, count)
    return RandomStates(states=states_from_draws(scenario, draws), alpha=draws.alpha,
                        steps=draws.steps)


# Seed streams: each random draw has its own stream, keyed by (seed, episode, step).
_STREAM_EPISODE = 1
_STREAM_OBSERVATION = 2


def episode_rng(seed: int, episode: int) -> np.random.Generator:
    """The generator of episode ``episode``'s initial state: the same for every run."""
    return np.random.default_rng([_STREAM_EPISODE, int(seed), int(episode)])


def observation_rng(seed: int, episode: int, step: int, frame: int = 0) -> np.random.Generator:
    """The generator of frame ``frame`` of the observation after ``step`` pulls of an episode
    (frame 0: the stream there was before frames, so one frame per step draws what it did)."""
    key = [_STREAM_OBSERVATION, int(seed), int(episode), int(step)]
    return np.random.default_rng(key + [int(frame)] if frame else key)


@dataclass(frozen=True)
class Episode:
    """One episode's initial state and its (hidden) relaxation parameters."""

    index: int
    state: np.ndarray
    relaxation: Relaxation


def make_episode(scenario: Scenario, seed: int, index: int) -> Episode:
    """Episode ``index`` for ``seed``: the same state run after run."""
    drawn = sample_states(scenario, episode_rng(seed, index), 1)
    return Episode(index=int(index), state=drawn.states[0], relaxation=drawn.relaxation(0))
