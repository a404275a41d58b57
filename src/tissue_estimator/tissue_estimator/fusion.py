"""Fusion across steps: which prior an observation is conditioned on. Plain Python, no ROS.

The estimator node and the in-process loop feed a ``FusionTracker`` the same two kinds of
event, so they give the same estimates:

- ``on_pull(stamp, grasp, release)``: a pull was executed; ``stamp`` is the header stamp of the
  observation (so the estimate) it answered. On a real system this is the robot controller's
  executed-pull topic; in the simulated graph the simulator echoes each pull it executes.
- ``on_observation(stamp, observation)``: estimate it. If fusion is on and an executed pull
  answered the previous estimate (its stamp is that estimate's) and this observation is newer,
  the prior is the previous posterior pushed through that pull; otherwise (a reset, a gap in
  the stamps: an observation in between was never estimated, or no pull at all) the scenario
  prior.
"""
from __future__ import annotations

import numpy as np

from tissue_contract.observation import Observation

from .belief import Belief
from .interface import Estimate, Estimator


DEFAULT_FUSE_PULLS = True
"""The estimator node's ``fuse_pulls`` default: fusion on for the methods that fuse."""


class FusionTracker:
    """The last posterior and the pull executed after it, for one estimator."""

    def __init__(self, estimator: Estimator, fuse: bool = True) -> None:
        self.estimator = estimator
        self.fuse = bool(fuse) and estimator.fuses
        self._last_stamp: int | None = None
        self._last_belief: Belief | None = None
        self._pull: tuple[np.ndarray, np.ndarray] | None = None
        self.fused_last = False
        """Whether the last estimate was conditioned on a fused prior."""

    def on_pull(self, stamp: int, grasp: np.ndarray, release: np.ndarray) -> str | None:
        """Take an executed pull; returns why it is ignored, or None if it will be fused."""
        if self._last_stamp is None or stamp != self._last_stamp:
            return (f"pull for stamp {stamp} answers no estimate of this node "
                    f"(latest {self._last_stamp}): stale or from another graph")
        if self._pull is not None:
            return f"a pull for stamp {stamp} was taken already"
        self._pull = (np.asarray(grasp, dtype=np.float64), np.asarray(release, dtype=np.float64))
        return None

    def on_observation(self, stamp: int, observation: Observation,
                       true_mesh: np.ndarray | None = None) -> Estimate:
        prior = None
        newer = self._last_stamp is None or stamp > self._last_stamp
        if self.fuse and self._pull is not None and newer and self._last_belief is not None:
            prior = self.estimator.propagate(self._last_belief, *self._pull)  # type: ignore[attr-defined]
        result = self.estimator.estimate_full(observation, true_mesh, prior)
        self.fused_last = prior is not None
        if newer:
            self._last_stamp, self._last_belief, self._pull = stamp, result.belief, None
        return result
