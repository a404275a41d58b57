"""The simulated world as a plain class: episodes, observations and pulls, with no ROS.

The simulator node is a thin shell around ``SheetWorld``; the in-process episode loop uses the
same class, so both paths produce the same states and observations.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tissue_contract.observation import Observation
from tissue_model.grasp import GRASP_TOLERANCE, PullOutcome, pull_outcome
from tissue_model.observation import NOISE_STD, NUM_OBSERVED, CameraView, observe, observe_camera
from tissue_model.physics import MAX_PULL_DISPLACEMENT, nearest_vertex, pull
from tissue_model.scenarios import Episode, Scenario, make_episode, observation_rng

from .faults import NO_FAULTS, SensorFaults, corrupt, fault_rng


class PullRejected(ValueError):
    """A pull the world refuses; the state is unchanged. The text says why."""


class PullBudgetSpent(PullRejected):
    """The episode already had its ``pulls_per_episode`` pulls: expected after the last step."""


@dataclass(frozen=True)
class Step:
    """What the world shows after a reset or a pull."""

    episode: int
    step: int
    """Pulls applied so far in this episode."""
    state: np.ndarray
    observation: Observation
    missed_grasp: str | None = None
    """Why the last pull grasped nothing (its grasp point was off the sheet), else None."""
    frame: int = 0
    """Which frame of this state the observation is (``SheetWorld.frame``)."""


class SheetWorld:
    """Episodes of one scenario, determined by ``seed``; observations drawn per (episode, step)."""

    def __init__(self, scenario: Scenario, seed: int, num_observed: int = NUM_OBSERVED,
                 noise_std: float = NOISE_STD, pulls_per_episode: int = 0,
                 first_episode: int = 0, grasp_tolerance: float = GRASP_TOLERANCE,
                 max_displacement: float = MAX_PULL_DISPLACEMENT,
                 faults: SensorFaults = NO_FAULTS, camera: CameraView | None = None) -> None:
        self.scenario = scenario
        self.seed = int(seed)
        self.num_observed = int(num_observed)
        self.noise_std = float(noise_std)
        self.pulls_per_episode = int(pulls_per_episode)
        self.grasp_tolerance = float(grasp_tolerance)
        self.max_displacement = float(max_displacement)
        self.faults = faults
        """Sensor faults (``faults``), drawn from their own stream: none leaves every draw as is."""
        self.camera = camera
        """The camera-like sensor (``tissue_model.observation.observe_camera``); None: the
        nominal sensor, vertices drawn from all 900 (the paper's)."""
        self._instrument_tip: np.ndarray | None = None
        self._next_episode = int(first_episode)
        self._episode: Episode | None = None
        self._state: np.ndarray | None = None
        self._step = 0

    @property
    def started(self) -> bool:
        """Whether an episode has started (``reset`` was called)."""
        return self._episode is not None

    @property
    def instrument_tip(self) -> np.ndarray | None:
        """Where the instrument holds the sheet (the last pull's release point, no no-op), None
        before the episode's first pull: the camera sensor's instrument band starts there."""
        return None if self._instrument_tip is None else self._instrument_tip.copy()

    @property
    def next_episode(self) -> int:
        """Index of the episode the next ``reset`` starts."""
        return self._next_episode

    def rewind(self, episode: int) -> None:
        """Make the next ``reset`` start episode ``episode`` (>= 0) again, or skip to it."""
        if episode < 0:
            raise ValueError(f"an episode index is >= 0, got {episode}")
        self._next_episode = int(episode)

    def reset(self) -> Step:
        """Start the next episode."""
        self._episode = make_episode(self.scenario, self.seed, self._next_episode)
        self._next_episode += 1
        self._state = self._episode.state.copy()
        self._step = 0
        self._instrument_tip = None  # the arm is out of view until the first pull
        return self._current()

    def _current(self, missed_grasp: str | None = None, frame: int = 0) -> Step:
        assert self._episode is not None and self._state is not None
        index = self._episode.index
        rng = observation_rng(self.seed, index, self._step, frame)
        if self.camera is None:
            obs = observe(self._state, rng, self.num_observed, self.noise_std)
        else:
            obs = observe_camera(self._state, rng, self.camera, self._instrument_tip,
                                 self.num_observed, self.noise_std)
        if not self.faults.clean:
            obs = corrupt(obs, self.faults, fault_rng(self.seed, index, self._step, frame))
        return Step(index, self._step, self._state.copy(), obs, missed_grasp, frame)

    def frame(self, frame: int) -> Step:
        """Frame ``frame`` of the current state: another camera frame of the same sheet, a fresh
        vertex draw and noise seeded by seed, episode, step and frame (frame 0 is what ``reset``
        and ``apply_pull`` return)."""
        if self._episode is None:
            raise PullRejected("no episode yet: call reset first")
        if frame < 0:
            raise ValueError(f"a frame index is >= 0, got {frame}")
        return self._current(frame=frame)

    def budget_spent(self) -> bool:
        """True once the episode had its ``pulls_per_episode`` pulls (never with 0, unlimited):
        the current observation is the episode's final one, and no pull answering it applies."""
        return bool(self.pulls_per_episode) and self._step >= self.pulls_per_episode

    def check_pull(self, grasp_point: np.ndarray,
                   release_point: np.ndarray) -> tuple[int, float, np.ndarray]:
        """The true vertex nearest the grasp point, its distance (beyond ``grasp_tolerance``: off
        the sheet) and the displacement of a pull, or ``PullRejected`` for a pull that cannot be
        executed at all."""
        if self._episode is None or self._state is None:
            raise PullRejected("no episode yet: call reset first")
        if self.budget_spent():
            raise PullBudgetSpent(f"episode {self._episode.index} already had its "
                                  f"{self.pulls_per_episode} pull(s)")
        grasp_point = np.asarray(grasp_point, dtype=np.float64)
        displacement = np.asarray(release_point, dtype=np.float64) - grasp_point
        if not (np.isfinite(grasp_point).all() and np.isfinite(displacement).all()):
            raise PullRejected("non-finite pull")
        length = float(np.hypot(*displacement))
        if length > self.max_displacement:
            raise PullRejected(f"displacement {length:.3f} exceeds the maximum "
                               f"{self.max_displacement:.3f}")
        vertex, distance = nearest_vertex(self._state, grasp_point)
        return vertex, distance, displacement

    def apply_pull(self, grasp_point: np.ndarray, release_point: np.ndarray) -> Step:
        """Grasp the true vertex nearest ``grasp_point`` and move it toward ``release_point``.

        A grasp point off the sheet (farther than ``grasp_tolerance`` from every vertex) is a
        missed grasp, as a real gripper closing on nothing: the sheet stays as it is but the step
        counts, so an estimator that misplaces the sheet loses the step instead of stalling the
        episode. ``Step.missed_grasp`` says so. After a pull that is no no-op, the instrument
        stays at ``release_point`` (what the camera sensor's instrument band starts from).
        """
        vertex, distance, displacement = self.check_pull(grasp_point, release_point)
        assert self._episode is not None and self._state is not None
        missed = None
        outcome = pull_outcome(distance, displacement, self.grasp_tolerance)
        if outcome is PullOutcome.MISSED:
            missed = (f"grasp point ({grasp_point[0]:.3f}, {grasp_point[1]:.3f}) is off the sheet: "
                      f"{distance:.3f} from the nearest vertex")
        elif outcome is PullOutcome.MOVED:
            self._state = pull(self._state, vertex, displacement, self._episode.relaxation)
        if outcome is not PullOutcome.NOOP:
            # The gripper stays where the pull took it (holding the grasped tissue, or nothing
            # after a missed grasp): the camera sensor's instrument band starts there.
            self._instrument_tip = np.asarray(release_point, dtype=np.float64).copy()
        self._step += 1
        return self._current(missed)
