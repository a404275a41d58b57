"""``SheetEnv``: one scenario of the sheet world as a ``gymnasium.Env``, on the graph's modules.

An episode is the study's: ``SheetWorld`` draws the initial state and every observation from
(seed, episode, step, frame), the estimator runs as the estimator node runs it
(``fusion.BeliefFilter``: reset before the episode's first frame, ``frames_per_step`` frames
after each reset and pull, every executed pull handed over with the stamp of the frame it
answered) and exposure is ``tissue_model.exposure``, so a policy that plans as the study's
planner does gets the study's in-process exposures, episode for episode
(``tissue_study.graphs.inprocess.run_inprocess``; tests/gym/test_gym_study.py).

- **observation** (``observation=``): ``points`` (the sensor's last frame: vertex ``indices``,
  noisy ``points`` and a ``mask`` of the ``num_observed`` slots filled, so blind steps fit one
  space), ``belief`` (the estimator's ``mean`` mesh, and where it has them its per-vertex
  ``covariance`` (xx, xy, yy) and posterior ``modes``), ``state`` (the true mesh) or ``image``
  (``render.render_sheet`` of the true sheet, ``image_size`` px square, uint8).
- **action**: ``Box`` float64 ``(grasp x, grasp y, dx, dy)`` in sheet units: the grasp point
  within the sensor's ``WORKSPACE``, the displacement within +-``max_displacement`` per axis; a
  displacement longer than ``max_displacement`` is shortened to it (the world refuses longer
  pulls). The world grasps the true vertex nearest the grasp point; off the sheet (farther than
  the grasp tolerance) the grasp misses and the step is spent, as in the graph.
- **reward**: the exposure the pull gained (the return is the episode's improvement).
- ``info``: ``exposure``, ``initial_exposure``, ``episode_index``, ``world_seed``, ``step``,
  ``missed_grasp`` (this pull), ``missed_grasps`` (this episode), ``observed`` (points seen
  in the last frame) and, in ``belief`` mode, ``belief_rmse`` (the mean's RMSE against the true
  mesh, sheet units).
- ``reset(seed=..., options={"episode": e, "seed": s})`` starts the study's episode ``e`` of
  seed ``s`` (defaults: the constructor's ``world_seed``, an episode index drawn from
  ``np_random``); ``steps`` pulls, then ``terminated``.

Bad input: an action that is not in the action space (wrong shape, NaN, outside the box) raises
``gymnasium.error.InvalidAction``, a step before reset or after termination
``gymnasium.error.ResetNeeded``; neither touches the episode.
"""
from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.error import InvalidAction, ResetNeeded

from tissue_contract.grid import COLS, DTYPE, NUM_VERTICES, ROWS
from tissue_contract.runtime.blas import single_blas_thread
from tissue_contract.observation import Observation
from tissue_estimator.fusion import BeliefFilter
from tissue_estimator.interface import DEFAULT_POSTERIOR_MODES, Estimate
from tissue_estimator.registry import make_estimator
from tissue_model.observation import NOISE_STD, NUM_OBSERVED
from tissue_model.physics import MAX_PULL_DISPLACEMENT
from tissue_model.scenarios import DEFAULT_SCENARIO, get_scenario
from tissue_sim.faults import WORKSPACE, SensorFaults
from tissue_sim.world import SheetWorld, Step

from .batch import state_exposures
from .render import render_sheet

OBSERVATIONS = ("points", "belief", "state", "image")
"""The observation modes, the default first."""
DEFAULT_ESTIMATOR = "gaussian"
"""The ``belief`` mode's estimator by default: the exact posterior with fusion across pulls."""
IMAGE_SIZE = 84
"""The ``image`` observation's side in px (LapGym's)."""
RENDER_SIZE = 256
"""``render()``'s side in px."""
EPISODE_SPACE = 2**31 - 1
"""A reset without an ``episode`` option draws the episode index uniform below this."""
_SHORTEN = 1.0 - 1e-9
"""A displacement longer than this share of the maximum is scaled to it: the world measures
release minus grasp, which rounding can make a few ulp longer than the action's."""


class SheetEnv(gym.Env):
    """Episodes of one scenario; see the module's docstring for the spaces."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 4}

    def __init__(self, scenario: str = DEFAULT_SCENARIO, observation: str = OBSERVATIONS[0],
                 steps: int = 1, world_seed: int = 0, estimator: str = DEFAULT_ESTIMATOR,
                 num_observed: int = NUM_OBSERVED, noise_std: float = NOISE_STD,
                 outlier_share: float = 0.0, swap_share: float = 0.0,
                 blind_probability: float = 0.0, frames_per_step: int = 1, fuse: bool = True,
                 posterior_modes: int = DEFAULT_POSTERIOR_MODES, image_size: int = IMAGE_SIZE,
                 max_displacement: float = MAX_PULL_DISPLACEMENT,
                 estimate_final: bool = True, render_mode: str | None = None) -> None:
        if observation not in OBSERVATIONS:
            raise ValueError(f"observation must be one of {', '.join(OBSERVATIONS)}, "
                             f"got {observation!r}")
        if steps < 1:
            raise ValueError(f"steps (pulls per episode) must be >= 1, got {steps}")
        if frames_per_step < 1:
            raise ValueError(f"frames_per_step must be >= 1, got {frames_per_step}")
        if not 0.0 < max_displacement <= MAX_PULL_DISPLACEMENT:
            raise ValueError(f"max_displacement must be in (0, {MAX_PULL_DISPLACEMENT}], "
                             f"got {max_displacement}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        if not 1 <= num_observed <= NUM_VERTICES:
            raise ValueError(f"num_observed must be in 1..{NUM_VERTICES}, got {num_observed}")
        if not noise_std >= 0.0:
            raise ValueError(f"noise_std must be >= 0, got {noise_std}")
        if image_size < 8:
            raise ValueError(f"image_size must be >= 8 px, got {image_size}")
        self.scenario = get_scenario(scenario)
        self.target = self.scenario.target
        self.observation_mode = observation
        self.steps = int(steps)
        self.frames_per_step = int(frames_per_step)
        self.image_size = int(image_size)
        self.render_mode = render_mode
        self.estimate_final = bool(estimate_final)
        """False: in ``belief`` mode the terminal observation is the belief the last pull was
        planned on, not a new estimate (half the estimates of one-pull episodes, for training
        where the terminal observation is never used; the study does not estimate it either)."""
        self.max_displacement = float(max_displacement)
        faults = SensorFaults(outlier_share, swap_share, blind_probability)
        self._world_args = dict(num_observed=num_observed, noise_std=noise_std,
                                pulls_per_episode=self.steps, faults=faults,
                                max_displacement=self.max_displacement)
        self.world = SheetWorld(self.scenario, world_seed, **self._world_args)  # type: ignore[arg-type]
        self.num_observed = self.world.num_observed
        self.tracker: BeliefFilter | None = None
        if observation == "belief":
            self.tracker = BeliefFilter(make_estimator(estimator, scenario, noise_std=noise_std,
                                                       posterior_modes=posterior_modes), fuse)
        (x0, x1), (y0, y1) = WORKSPACE
        m = self.max_displacement
        self.action_space = spaces.Box(np.array([x0, y0, -m, -m]), np.array([x1, y1, m, m]),
                                       dtype=np.float64)
        self.observation_space = self._observation_space()
        self._stamp = 0
        self._step: Step | None = None
        self._estimate: Estimate | None = None
        self._exposures: list[float] = []
        self._missed = 0
        self._done = True

    # ---- spaces -------------------------------------------------------------------------

    def _observation_space(self) -> spaces.Space:
        mesh = spaces.Box(-np.inf, np.inf, (ROWS, COLS, 2), dtype=DTYPE)
        if self.observation_mode == "state":
            return mesh
        if self.observation_mode == "image":
            return spaces.Box(0, 255, (self.image_size, self.image_size, 3), dtype=np.uint8)
        if self.observation_mode == "points":
            m = self.num_observed
            return spaces.Dict({"indices": spaces.Box(0, NUM_VERTICES - 1, (m,), dtype=np.int64),
                                "points": spaces.Box(-np.inf, np.inf, (m, 2), dtype=DTYPE),
                                "mask": spaces.MultiBinary(m)})
        # belief: which fields the estimator gives, from one estimate of a seeded frame.
        assert self.tracker is not None
        probe = SheetWorld(self.scenario, 0, num_observed=self.num_observed).reset()
        self.tracker.reset(1)
        estimate = self.tracker.on_observation(2, probe.observation, probe.state)
        fields: dict[str, spaces.Space] = {"mean": mesh}
        if estimate.covariance is not None:
            fields["covariance"] = spaces.Box(-np.inf, np.inf, (ROWS, COLS, 3), dtype=DTYPE)
        if estimate.modes is not None:
            fields["modes"] = spaces.Box(-np.inf, np.inf, estimate.modes.shape, dtype=DTYPE)
        self._stamp = 2
        return spaces.Dict(fields)

    # ---- the episode --------------------------------------------------------------------

    @single_blas_thread
    def reset(self, *, seed: int | None = None,
              options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        super().reset(seed=seed)
        options = dict(options or {})
        unknown = set(options) - {"episode", "seed"}
        if unknown:
            raise ValueError(f"unknown reset option(s) {sorted(unknown)}; known: episode, seed")
        if "seed" in options and int(options["seed"]) != self.world.seed:
            self.world = SheetWorld(self.scenario, int(options["seed"]), **self._world_args)  # type: ignore[arg-type]
        episode = options.get("episode")
        if episode is None:
            episode = int(self.np_random.integers(0, EPISODE_SPACE))
        self.world.rewind(int(episode))  # ValueError for a negative index
        self._stamp += 1
        if self.tracker is not None:
            self.tracker.reset(self._stamp)
        self._step = self.world.reset()
        self._exposures = [self._exposure_of(self._step.state)]
        self._missed = 0
        self._done = False
        self._look()
        return self._observation(), self._info()

    @single_blas_thread
    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        if self._done or self._step is None:
            raise ResetNeeded("the episode is over (or never started): call reset() before step()")
        grasp, displacement = self._pull_of(action)
        step = self.world.apply_pull(grasp, grasp + displacement)
        if self.tracker is not None:
            self.tracker.on_pull(self._stamp, grasp, grasp + displacement)
        self._step = step
        self._missed += step.missed_grasp is not None
        self._exposures.append(self._exposure_of(step.state))
        terminated = step.step >= self.steps
        self._done = terminated
        if terminated and self.tracker is not None and not self.estimate_final:
            self._seen = step.observation
        else:
            self._look()
        reward = self._exposures[-1] - self._exposures[-2]
        return self._observation(), float(reward), terminated, False, self._info()

    def _exposure_of(self, state: np.ndarray) -> float:
        """``exposure.exposure`` of one state, through the planner's compiled raster (the same
        numbers, bit for bit; ``batch.state_exposures``): the numpy fast path's per-call overhead was
        2/3 of a ``state`` step."""
        return float(state_exposures(state[None], self.target)[0])

    def _pull_of(self, action: Any) -> tuple[np.ndarray, np.ndarray]:
        """(grasp point, displacement) of a valid action, else ``InvalidAction``."""
        try:
            values = np.asarray(action, dtype=np.float64)
        except (TypeError, ValueError):
            raise InvalidAction(f"action {action!r} is not 4 numbers") from None
        if values.shape != (4,) or not np.isfinite(values).all() \
                or not self.action_space.contains(values):
            raise InvalidAction(f"action {action!r} is not in the action space {self.action_space} "
                                "(grasp x, grasp y, dx, dy; finite, within the bounds)")
        grasp, displacement = values[:2].copy(), values[2:].copy()
        length = float(np.hypot(*displacement))
        if length > self.max_displacement * _SHORTEN:
            displacement *= self.max_displacement * _SHORTEN / length
        return grasp, displacement

    def _look(self) -> None:
        """The frames of the current state; the belief mode estimates each."""
        assert self._step is not None
        seen = self._step
        for frame in range(self.frames_per_step):
            if frame:
                self._stamp += 1
                seen = self.world.frame(frame)
            elif self.tracker is not None:
                self._stamp += 1
            if self.tracker is not None:
                self._estimate = self.tracker.on_observation(self._stamp, seen.observation,
                                                             seen.state)
        self._seen = seen.observation

    # ---- what the agent sees -----------------------------------------------------------

    def _observation(self) -> Any:
        assert self._step is not None
        mode = self.observation_mode
        if mode == "state":
            return self._step.state.astype(DTYPE, copy=True)
        if mode == "image":
            return render_sheet(self._step.state, self.target, self.image_size)
        if mode == "points":
            return points_observation(self._seen, self.num_observed)
        assert self._estimate is not None and isinstance(self.observation_space, spaces.Dict)
        out = {"mean": self._estimate.mesh.astype(DTYPE, copy=True)}
        if "covariance" in self.observation_space.spaces:
            out["covariance"] = np.asarray(self._estimate.covariance, dtype=DTYPE).copy()
        if "modes" in self.observation_space.spaces:
            out["modes"] = np.asarray(self._estimate.modes, dtype=DTYPE).copy()
        return out

    def _info(self) -> dict[str, Any]:
        assert self._step is not None
        info: dict[str, Any] = {
            "exposure": self._exposures[-1], "initial_exposure": self._exposures[0],
            "episode_index": self._step.episode, "world_seed": self.world.seed, "step": self._step.step,
            "missed_grasp": self._step.missed_grasp is not None, "missed_grasps": self._missed,
            "observed": int(self._seen.indices.size)}
        if self._estimate is not None:
            error = self._estimate.mesh.astype(np.float64) - self._step.state
            info["belief_rmse"] = float(np.sqrt((error ** 2).sum(-1).mean()))
        return info

    def render(self) -> np.ndarray | None:
        if self.render_mode != "rgb_array" or self._step is None:
            return None
        return render_sheet(self._step.state, self.target, RENDER_SIZE)


def points_observation(observation: Observation, slots: int) -> dict[str, np.ndarray]:
    """The ``points`` mode's dict of one frame: its first ``slots`` points and their mask."""
    n = min(int(observation.indices.size), slots)
    indices = np.zeros(slots, dtype=np.int64)
    points = np.zeros((slots, 2), dtype=DTYPE)
    mask = np.zeros(slots, dtype=np.int8)
    indices[:n] = observation.indices[:n]
    points[:n] = observation.points[:n]
    mask[:n] = 1
    return {"indices": indices, "points": points, "mask": mask}
