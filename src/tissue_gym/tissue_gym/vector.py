"""``SheetVectorEnv``: N episodes of one scenario stepped at once, a native ``gymnasium.vector.VectorEnv``.

``gymnasium.make_vec(id, num_envs=N, vectorization_mode="vector_entry_point", ...)`` makes it
(the registration's ``vector_entry_point``). Where ``SyncVectorEnv`` of N ``SheetEnv`` steps N
worlds one after another, this one holds N states in one array and runs each step's pulls,
exposures and renders as one batch (``batch``: the scenario's batched episode draws, the
relaxation and exposure kernels the planner uses), so pulls per second grow with N.

It is ``SyncVectorEnv`` of N ``SheetEnv`` with ``autoreset_mode=SAME_STEP``, bit for bit: the same
seeds give the same episodes, observations, rewards, terminations and infos (``final_obs`` and
``final_info`` of the episodes that ended, in Gymnasium's layout); tests/gym/test_gym_vector.py.

- observations ``state``, ``points`` and ``image`` (``belief`` runs an estimator per episode: use
  ``vectorization_mode="sync"`` or ``"async"`` for it); the options ``SheetEnv`` has for those.
- ``reset(seed=s)`` seeds sub-environment i with ``s + i`` (a list: one seed each), as Gymnasium's
  vector environments do; ``options={"episode": e, "seed": w}`` starts the study's episode ``e``
  of world seed ``w`` in every sub-environment (as ``SyncVectorEnv`` hands its options to each);
  sequences give one ``episode`` / ``seed`` per sub-environment
  (``{"episode": range(N)}``: the study's episodes 0..N-1).
- autoreset: ``SAME_STEP`` (an ended episode's next one starts in the same step: one pull per
  step and sub-environment, the bandit setting's rate).
- Bad input: a batch of actions with one outside the space raises ``InvalidAction`` and touches
  no episode; a step before ``reset`` raises ``ResetNeeded``.
"""
from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium.error import InvalidAction, ResetNeeded
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from tissue_contract.grid import DTYPE
from tissue_contract.runtime.blas import single_blas_thread
from tissue_model.scenarios import DEFAULT_SCENARIO

from . import batch
from .env import _SHORTEN, EPISODE_SPACE, SheetEnv, points_observation
from .render import render_sheets

VECTOR_OBSERVATIONS = ("points", "state", "image")
"""The observation modes the native vector environment batches."""


class SheetVectorEnv(VectorEnv):
    """N episodes of one scenario; the spaces are ``SheetEnv``'s, batched."""

    metadata = {"render_modes": ["rgb_array"], "autoreset_mode": AutoresetMode.SAME_STEP}

    def __init__(self, num_envs: int, scenario: str = DEFAULT_SCENARIO, observation: str = "points",
                 **kwargs: Any) -> None:
        if observation not in VECTOR_OBSERVATIONS:
            raise ValueError(f"the native vector environment batches observation "
                             f"{', '.join(VECTOR_OBSERVATIONS)}, got {observation!r} (for "
                             "'belief' use make_vec's 'sync' or 'async' vectorization_mode)")
        if int(num_envs) < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        # One SheetEnv holds the spaces, the validated options and the world's settings.
        self.template = SheetEnv(scenario, observation=observation, **kwargs)
        self.num_envs = int(num_envs)
        self.render_mode = self.template.render_mode
        self.single_observation_space = self.template.observation_space
        self.single_action_space = self.template.action_space
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        world = self.template.world
        self._scenario, self._target = world.scenario, self.template.target
        self._seeds = np.full(self.num_envs, world.seed, dtype=np.int64)
        self._generators: list[np.random.Generator] = [
            np.random.default_rng() for _ in range(self.num_envs)]
        self._states: np.ndarray | None = None
        self._alpha = np.zeros(self.num_envs, dtype=DTYPE)
        self._relax_steps = np.zeros(self.num_envs, dtype=np.intp)
        self._episodes = np.zeros(self.num_envs, dtype=np.int64)
        self._step = np.zeros(self.num_envs, dtype=np.int64)
        self._initial = np.zeros(self.num_envs)
        self._exposure = np.zeros(self.num_envs)
        self._missed_now = np.zeros(self.num_envs, dtype=bool)
        self._missed = np.zeros(self.num_envs, dtype=np.int64)
        self._seen: list[Any] = [None] * self.num_envs

    # ---- episodes -----------------------------------------------------------------------

    @single_blas_thread
    def reset(self, *, seed: int | list[int] | None = None,
              options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        options = dict(options or {})
        unknown = set(options) - {"episode", "seed"}
        if unknown:
            raise ValueError(f"unknown reset option(s) {sorted(unknown)}; known: episode, seed")
        if seed is not None:
            seeds = [seed + i for i in range(self.num_envs)] if isinstance(seed, int) else list(seed)
            if len(seeds) != self.num_envs:
                raise ValueError(f"{len(seeds)} seeds for {self.num_envs} environments")
            self._generators = [seeding.np_random(int(s))[0] for s in seeds]
        if "seed" in options:
            self._seeds[:] = np.broadcast_to(np.asarray(options["seed"], dtype=np.int64),
                                             (self.num_envs,))
        everyone = np.ones(self.num_envs, dtype=bool)
        episode = options.get("episode")
        if episode is not None:
            first = np.asarray(episode, dtype=np.int64)
            chosen = np.broadcast_to(first, (self.num_envs,)).copy() if first.ndim == 0 else first
            if chosen.shape != (self.num_envs,) or (chosen < 0).any():
                raise ValueError(f"episode: an index >= 0 (or {self.num_envs} of them), got {episode}")
            self._start(everyone, chosen)
        else:
            self._start(everyone)
        return self._observations(everyone), self._infos(everyone)

    def _start(self, which: np.ndarray, episodes: np.ndarray | None = None) -> None:
        """New episodes in the sub-environments ``which`` (drawn from their generators unless
        given), as ``SheetEnv.reset`` starts one."""
        index = np.flatnonzero(which)
        if episodes is None:
            episodes = np.array([int(self._generators[i].integers(0, EPISODE_SPACE)) for i in index])
        drawn = batch.initial_states(self._scenario, self._seeds[index], episodes)
        if self._states is None:
            self._states = np.empty((self.num_envs, *drawn.states.shape[1:]), dtype=DTYPE)
        self._states[index] = drawn.states
        self._alpha[index], self._relax_steps[index] = drawn.alpha, drawn.steps
        self._episodes[index] = episodes
        self._step[index] = 0
        self._missed[index] = 0
        self._missed_now[index] = False
        self._initial[index] = self._exposure[index] = batch.state_exposures(drawn.states, self._target)
        self._look(index)

    @single_blas_thread
    def step(self, actions: Any) -> tuple[Any, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        if self._states is None:
            raise ResetNeeded("call reset() before step()")
        grasp, displacement = self._pulls_of(actions)
        vertex, moved_by, moved, missed = batch.grasp_outcomes(
            self._states, grasp, grasp + displacement, self.template.world.grasp_tolerance)
        if moved.any():
            self._states[moved] = batch.pull_states(self._states[moved], vertex[moved],
                                                    moved_by[moved], self._alpha[moved],
                                                    self._relax_steps[moved])
        self._step += 1
        self._missed_now[:] = missed
        self._missed += missed
        before = self._exposure.copy()
        self._exposure = batch.state_exposures(self._states, self._target)
        rewards = self._exposure - before
        terminated = self._step >= self.template.steps
        everyone = np.ones(self.num_envs, dtype=bool)
        self._look(np.arange(self.num_envs))
        obs = self._observations(everyone)
        infos = self._infos(everyone)
        if terminated.any():
            final = np.full(self.num_envs, None, dtype=object)
            for i in np.flatnonzero(terminated):
                final[i] = _one(obs, int(i))
            final_info: dict[str, Any] = {}
            for key, value in infos.items():
                if key[0] != "_":
                    final_info[key] = np.where(terminated, value, np.zeros_like(value))
                    final_info["_" + key] = terminated.copy()
            self._start(terminated)
            new_obs, new_infos = self._observations(terminated), self._infos(terminated)
            obs = _merge(obs, new_obs, terminated)
            infos = {key: np.where(terminated, new_infos[key], value) if key[0] != "_" else value
                     for key, value in infos.items()}
            infos.update({"final_obs": final, "_final_obs": terminated.copy(),
                          "final_info": final_info, "_final_info": terminated.copy()})
        return obs, rewards, terminated, np.zeros(self.num_envs, dtype=bool), infos

    def _pulls_of(self, actions: Any) -> tuple[np.ndarray, np.ndarray]:
        """(grasp points, displacements) (N, 2) of a valid batch, else ``InvalidAction``:
        ``SheetEnv._pull_of`` per row."""
        try:
            values = np.asarray(actions, dtype=np.float64)
        except (TypeError, ValueError):
            raise InvalidAction(f"actions {actions!r} are not ({self.num_envs}, 4) numbers") from None
        if values.shape != (self.num_envs, 4) or not np.isfinite(values).all() \
                or not self.action_space.contains(values):
            raise InvalidAction(f"actions of shape {values.shape} are not in the action space "
                                f"{self.action_space} (grasp x, grasp y, dx, dy per row; finite, "
                                "within the bounds)")
        grasp, displacement = values[:, :2].copy(), values[:, 2:].copy()
        length = np.hypot(displacement[:, 0], displacement[:, 1])
        limit = self.template.max_displacement * _SHORTEN
        long = length > limit
        displacement[long] *= (limit / length[long])[:, None]
        return grasp, displacement

    def _look(self, index: np.ndarray) -> None:
        """The sensor's last frame of each state ``index`` (``SheetEnv._look`` without a belief)."""
        assert self._states is not None
        world = self.template.world
        frames = batch.observe_states(self._states[index], self._seeds[index], self._episodes[index],
                                    self._step[index], self.template.frames_per_step - 1,
                                    world.num_observed, world.noise_std, world.faults)
        for i, seen in zip(index, frames):
            self._seen[i] = seen

    # ---- what the agents see -------------------------------------------------------------

    def _observations(self, which: np.ndarray) -> Any:
        assert self._states is not None
        mode = self.template.observation_mode
        if mode == "state":
            return self._states[which].copy()
        if mode == "image":
            return render_sheets(self._states[which], self._target, self.template.image_size)
        slots = self.template.num_observed
        rows = [points_observation(self._seen[i], slots) for i in np.flatnonzero(which)]
        return {key: np.stack([r[key] for r in rows]) for key in ("indices", "points", "mask")}

    def _infos(self, which: np.ndarray) -> dict[str, Any]:
        """``SheetEnv``'s info of the sub-environments ``which``, in the layout of
        ``SyncVectorEnv`` (one array per key, ``_key`` the mask), full length."""
        observed = np.array([0 if s is None else int(s.indices.size) for s in self._seen])
        values = {"exposure": self._exposure, "initial_exposure": self._initial,
                  "episode_index": self._episodes, "world_seed": self._seeds, "step": self._step,
                  "missed_grasp": self._missed_now, "missed_grasps": self._missed,
                  "observed": observed}
        out: dict[str, Any] = {}
        for key, value in values.items():
            out[key] = np.where(which, value, np.zeros_like(value))
            out["_" + key] = which.copy()
        return out

    def render(self) -> tuple[np.ndarray, ...] | None:
        if self.render_mode != "rgb_array" or self._states is None:
            return None
        from .env import RENDER_SIZE
        return tuple(render_sheets(self._states, self._target, RENDER_SIZE))


def _one(obs: Any, i: int) -> Any:
    """Sub-environment i's observation of a batched one."""
    return {k: v[i].copy() for k, v in obs.items()} if isinstance(obs, dict) else obs[i].copy()


def _merge(obs: Any, fresh: Any, which: np.ndarray) -> Any:
    """``obs`` with the rows ``which`` replaced by ``fresh`` (their new episodes' first)."""
    if isinstance(obs, dict):
        return {k: _merge(v, fresh[k], which) for k, v in obs.items()}
    obs[which] = fresh
    return obs

