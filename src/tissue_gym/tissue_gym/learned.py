"""The learned policy: an MLP from target-relative features of the belief's mean to a pull,
parameterised around the heuristic baseline's. numpy only at run time (the weights are a
safetensors file; Stable-Baselines3 trains them, ``train``).

- **features** (``features``): the mean mesh's top ``FEATURE_ROWS`` rows at every
  ``FEATURE_COLUMN_STEP``-th column, and the heuristic's grasp point (the estimated vertex
  nearest the target), all relative to the target's centre over ``FEATURE_SCALE``; both
  scenarios' policies are one network.
- **action** (``pull_of``, from a in [-1, 1]^4): the grasp point the heuristic's moved by
  ``a[:2] * GRASP_SHIFT``, the pull ``MAX_PULL_DISPLACEMENT * (1 - (1 - LENGTH_LOW) *
  max(0, -a[3]))`` long, turned ``a[2] * TURN`` from straight away from the target. a = 0 is
  the heuristic's pull on the mean, where SAC's first policy is centred.
- ``ResidualPullEnv``: a ``SheetEnv`` (``belief``) seen through those two maps, what SB3
  trains on; ``LearnedPolicy``: the network on a ``belief`` observation, for ``SheetEnv`` and
  the planner node.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from safetensors.numpy import load_file, save_file

from tissue_contract.target import Target
from tissue_model.physics import MAX_PULL_DISPLACEMENT

from .env import SheetEnv
from .policies import AWAY_FROM_TARGET, heuristic_pull

FEATURE_ROWS = 10
FEATURE_COLUMN_STEP = 3
FEATURE_SCALE = 0.25
GRASP_SHIFT = 0.10
TURN = np.pi / 3
LENGTH_LOW = 0.5
REWARD_SCALE = 10.0
"""Training rewards are the exposure gain times this (SAC's entropy scale suits rewards ~1)."""
POLICY_FILE = Path(__file__).parent / "models" / "sheet_policy.safetensors"
"""The shipped policy (both scenarios)."""


def _centre(target: Target) -> np.ndarray:
    return np.array([(target.x_min + target.x_max) / 2, (target.y_min + target.y_max) / 2])


def features(mean: np.ndarray, target: Target) -> np.ndarray:
    """(F,) float32 features of a belief mean (ROWS, COLS, 2)."""
    mesh = np.asarray(mean, dtype=np.float64)
    top = mesh[-FEATURE_ROWS:, ::FEATURE_COLUMN_STEP].reshape(-1, 2)
    grasp, _ = heuristic_pull(mesh.reshape(-1, 2), target)
    centre = _centre(target)
    return (np.concatenate([(top - centre).ravel(), grasp - centre]) / FEATURE_SCALE).astype(np.float32)


NUM_FEATURES = features(np.zeros((30, 30, 2)), Target(0, 1, 0, 1)).size


def pull_of(action: np.ndarray, mean: np.ndarray, target: Target) -> np.ndarray:
    """``SheetEnv``'s action (grasp x, grasp y, dx, dy) of a policy action in [-1, 1]^4."""
    a = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
    grasp, _ = heuristic_pull(np.asarray(mean, dtype=np.float64).reshape(-1, 2), target)
    grasp = grasp + a[:2] * GRASP_SHIFT
    turn = a[2] * TURN
    c, s = np.cos(turn), np.sin(turn)
    direction = np.array([c * AWAY_FROM_TARGET[0] - s * AWAY_FROM_TARGET[1],
                          s * AWAY_FROM_TARGET[0] + c * AWAY_FROM_TARGET[1]])
    length = MAX_PULL_DISPLACEMENT * (1.0 - (1.0 - LENGTH_LOW) * max(0.0, -a[3]))
    return np.concatenate([grasp, direction * length])


class ResidualPullEnv(gym.Wrapper):
    """A ``belief`` ``SheetEnv`` with features as observations and [-1, 1]^4 actions."""

    def __init__(self, env: SheetEnv, reward_scale: float = REWARD_SCALE) -> None:
        super().__init__(env)
        self.sheet = env
        self.reward_scale = float(reward_scale)
        self.observation_space = spaces.Box(-np.inf, np.inf, (NUM_FEATURES,), dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, (4,), dtype=np.float32)
        self._mean: np.ndarray | None = None

    def _features(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        self._mean = obs["mean"]
        return features(obs["mean"], self.sheet.target)

    def reset(self, **kwargs: Any) -> tuple[np.ndarray, dict[str, Any]]:
        obs, info = self.env.reset(**kwargs)
        return self._features(obs), info

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        assert self._mean is not None
        pull = pull_of(action, self._mean, self.sheet.target)
        # The grasp may leave the workspace only by a shift near its edge: keep it inside.
        box = self.sheet.action_space
        assert isinstance(box, spaces.Box)
        obs, reward, terminated, truncated, info = self.env.step(np.clip(pull, box.low, box.high))
        return self._features(obs), float(reward) * self.reward_scale, terminated, truncated, info


class LearnedPolicy:
    """The shipped network on ``belief`` observations (``SheetEnv``'s action out)."""

    def __init__(self, target: Target, path: str | Path = POLICY_FILE) -> None:
        self.target = target
        self.path = Path(path)
        if not self.path.is_file():
            raise FileNotFoundError(f"no policy file {self.path} (train one: tissue-gym-train)")
        try:
            tensors = load_file(str(self.path))
        except Exception as err:  # safetensors raises its own errors for a corrupt file
            raise ValueError(f"policy file {self.path} does not load: {err}") from None
        count = len([k for k in tensors if k.startswith("weight")])
        if count == 0 or tensors["weight0"].shape[1] != NUM_FEATURES \
                or tensors[f"weight{count - 1}"].shape[0] != 4:
            raise ValueError(f"policy file {self.path}: not an MLP from {NUM_FEATURES} "
                             "features to 4 actions")
        self.layers = [(tensors[f"weight{i}"].astype(np.float64),
                        tensors[f"bias{i}"].astype(np.float64)) for i in range(count)]
        self.last: np.ndarray | None = None

    def act(self, mean: np.ndarray) -> np.ndarray:
        """The policy's action in [-1, 1]^4 (deterministic: tanh of the mean)."""
        x = features(mean, self.target).astype(np.float64)
        for i, (weight, bias) in enumerate(self.layers):
            x = weight @ x + bias
            if i < len(self.layers) - 1:
                x = np.maximum(x, 0.0)
        return np.tanh(x)

    def __call__(self, observation: dict[str, Any]) -> np.ndarray:
        self.last = pull_of(self.act(observation["mean"]), observation["mean"], self.target)
        return self.last


def save_policy(path: str | Path, layers: list[tuple[np.ndarray, np.ndarray]],
                metadata: dict[str, str]) -> None:
    """Write an MLP's (weight, bias) layers, ReLU between them, tanh after the last."""
    tensors = {}
    for i, (weight, bias) in enumerate(layers):
        tensors[f"weight{i}"] = np.ascontiguousarray(weight, dtype=np.float32)
        tensors[f"bias{i}"] = np.ascontiguousarray(bias, dtype=np.float32)
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    save_file(tensors, str(path), metadata=metadata)
