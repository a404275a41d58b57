"""The estimator as a recursive filter across frames and pulls. Plain Python, no ROS.

The estimator node and the in-process loop feed a ``BeliefFilter`` the same events, so they
give the same estimates:

- ``on_observation(stamp, observation, true_mesh, now)``: one frame. With fusion on (a method
  that fuses, ``fuse_pulls`` true) it is conditioned on the current belief: the scenario prior
  after a reset, the belief of the previous frame (between pulls the sheet is static, so each
  frame adds evidence; the residual below the 64-d latent is taken as independent per frame,
  so its evidence does not accumulate: folding its posterior in, ignoring its covariance with
  the latent, was tried and made the error grow after a pull), or the belief a pull was pushed
  through. A frame whose stamp is not
  newer than the newest taken, or not newer than the last reset's, is dropped (``stale``
  says why; the node counts it) and never queues: one estimate per frame taken. With
  ``process_noise`` q > 0 the belief is widened by ``q * dt`` per coordinate (variance, sheet
  units squared per second of wall time ``now``) before each frame, for a slowly drifting sheet.
  Fusion off: every frame from the scenario prior (the study's fusion-off conditions).
- ``on_pull(stamp, grasp, release)``: an executed pull, stamped with the estimate it answered
  (the frame it was planned on). The belief *at that stamp* is pushed through it, and every
  later frame is conditioned on the result. The frames taken between that stamp and the
  executed pull's report saw the sheet before or while it moved: they are neither the old
  sheet's evidence for the new state nor the new sheet's, so they are not re-applied (their
  estimates were published already, on the pre-pull belief). A pull for a stamp the filter does
  not hold (older than ``history`` frames, before the last reset, never seen: another graph's)
  cannot be placed: the next frame starts from the scenario prior, since the sheet may have
  moved (``on_pull`` says why); the beliefs held stay, so a later pull that answers one of them
  is still placed. A second pull for the same stamp is ignored.
- ``reset(stamp)``: a new tissue (``tissue/reset_belief``): back to the scenario prior; frames
  stamped at or before ``stamp`` (still in flight from the old one) are dropped. The reset and
  the new tissue's first frame come on two topics, and nothing orders two topics: a reset that
  reaches the filter after frames newer than it (at most ``LATE_RESET_FRAMES``) re-derives their
  beliefs from the scenario prior, so a pull planned on one of them is still placed and the
  beliefs are those of the reset taken first (``reset`` returns their stamps; their estimates
  were published already, fused across the change of tissue). A reset not newer than the last
  one, or older than more frames than that, or followed by a frame not newer than the ones it
  re-derived, is a replay's: the stamps start over from it.

``frames`` says how many frames the current belief holds since the last reset or pull. In the
simulator's lockstep with one frame per step this is the fusion of issue 6 exactly: the same
estimates as conditioning each observation after a pull on the previous posterior pushed
through it.
"""
from __future__ import annotations

from collections import OrderedDict
from dataclasses import replace

import numpy as np

from tissue_contract.observation import Observation

from .belief import Belief
from .interface import Estimate, Estimator


DEFAULT_FUSE_PULLS = True
"""The estimator node's ``fuse_pulls`` default: the filter on for the methods that fuse."""
DEFAULT_HISTORY = 300
"""Frames whose beliefs the filter keeps for pulls to be matched to (10 s at 30 Hz)."""
DEFAULT_PROCESS_NOISE = 0.0
"""Variance per coordinate and second the belief widens by between frames: 0, a static sheet."""
LATE_RESET_FRAMES = 5
"""Frames of a new tissue a late reset may find taken before it: the depth of the observation
subscription's queue (``qos.sensor_data``), all a reset can be overtaken by while the estimator
is busy. Their inputs are kept so their beliefs can be re-derived."""


class BeliefFilter:
    """The current belief of one estimator, and the beliefs of its recent frames."""

    def __init__(self, estimator: Estimator, fuse: bool = DEFAULT_FUSE_PULLS,
                 process_noise: float = DEFAULT_PROCESS_NOISE,
                 history: int = DEFAULT_HISTORY) -> None:
        if not process_noise >= 0.0:
            raise ValueError(f"process_noise must be >= 0, got {process_noise}")
        if history < 1:
            raise ValueError(f"history must be >= 1 frame, got {history}")
        self.estimator = estimator
        self.fuse = bool(fuse) and estimator.fuses
        self.process_noise = float(process_noise)
        self.history = int(history)
        self._beliefs: OrderedDict[int, Belief] = OrderedDict()
        """Stamp -> posterior of each frame since the last reset or pull (the last ``history``)."""
        self._current: Belief | None = None
        """The prior of the next frame; None: the scenario prior."""
        self._current_time: float | None = None
        self._newest: int | None = None
        self._floor: int | None = None
        self._pulled: set[int] = set()
        self._inputs: OrderedDict[int, tuple[Observation, np.ndarray | None, float | None]] = \
            OrderedDict()
        """Stamp -> what the last ``LATE_RESET_FRAMES`` frames were estimated from."""
        self.frames = 0
        """Frames the current belief holds since the last reset or pull."""
        self.fused_last = False
        """Whether the last estimate was conditioned on anything but the scenario prior."""
        self.dropped = 0
        """Frames dropped as out of order or older than the last reset."""

    def stale(self, stamp: int) -> str | None:
        """Why a frame of ``stamp`` is not taken (counted in ``dropped``), None if it is."""
        if self._floor is not None and stamp <= self._floor:
            reason = f"frame stamp {stamp} is not after the belief's reset at {self._floor}"
        elif self._newest is not None and stamp <= self._newest:
            reason = f"frame stamp {stamp} is not newer than the newest taken, {self._newest}"
        else:
            return None
        self.dropped += 1
        return reason

    def on_observation(self, stamp: int, observation: Observation,
                       true_mesh: np.ndarray | None = None,
                       now: float | None = None) -> Estimate:
        """The estimate of one frame (call ``stale`` first: a stale frame must not come here)."""
        if self._beliefs and stamp <= next(reversed(self._beliefs)):
            self._to_prior()  # older than what a late reset re-derived: a replay starts over
        return self._take(stamp, observation, true_mesh, now)

    def _take(self, stamp: int, observation: Observation, true_mesh: np.ndarray | None,
              now: float | None) -> Estimate:
        prior = self._widened(now) if self.fuse else None
        result = self.estimator.estimate_full(observation, true_mesh, prior)
        self.fused_last = prior is not None
        self._newest = stamp
        if self.fuse and result.belief is not None:
            self._current, self._current_time = result.belief, now
            self._beliefs[stamp] = result.belief
            while len(self._beliefs) > self.history:
                self._beliefs.popitem(last=False)
            self._inputs[stamp] = (observation, true_mesh, now)
            while len(self._inputs) > LATE_RESET_FRAMES:
                self._inputs.popitem(last=False)
            self.frames += 1
        return result

    def _widened(self, now: float | None) -> Belief | None:
        belief = self._current
        if belief is None or not self.process_noise or now is None or self._current_time is None:
            return belief
        elapsed = max(0.0, now - self._current_time)
        return replace(belief, noise=belief.noise + self.process_noise * elapsed)

    def on_pull(self, stamp: int, grasp: np.ndarray, release: np.ndarray) -> str | None:
        """Take an executed pull; returns why it is not fused (None: the belief was pushed
        through it)."""
        if not self.fuse:
            return None
        if stamp in self._pulled:
            return f"a pull for stamp {stamp} was taken already"
        belief = self._beliefs.get(stamp)
        if belief is None:
            held = (f"{next(iter(self._beliefs))}..{next(reversed(self._beliefs))}"
                    if self._beliefs else "none")
            # The sheet may have moved: the next frame starts from the prior. The beliefs held
            # stay, so a pull that does answer one of them is still placed.
            self._current = self._current_time = None
            self.frames = 0
            return (f"pull for stamp {stamp} answers no estimate this filter holds (held: "
                    f"{held}): stale, from another graph, or older than {self.history} frames; "
                    "the belief returns to the scenario prior")
        self._current = self.estimator.propagate(  # type: ignore[attr-defined]
            belief, np.asarray(grasp, dtype=np.float64), np.asarray(release, dtype=np.float64))
        self._beliefs.clear()
        self._inputs.clear()
        self._pulled.add(stamp)
        self.frames = 0
        return None

    def reset(self, stamp: int | None = None) -> list[int]:
        """A new tissue: the scenario prior; frames stamped at or before ``stamp`` are dropped,
        later ones taken. Frames newer than ``stamp`` taken already (the reset came late, at
        most ``LATE_RESET_FRAMES`` of them) are re-derived from the prior: their stamps are
        returned. A reset not newer than the last one, or older than more frames than that (a
        replayed bag's, into a running estimator), starts the stamps over from it, so the
        replay's frames are taken."""
        late: list[int] = []
        if stamp and (self._floor is None or stamp > self._floor):
            late = [held for held in self._beliefs if held > stamp]
            if len(late) > LATE_RESET_FRAMES:
                late = []
        # The newest beliefs, so their inputs are held: ``_inputs`` keeps the last few taken.
        inputs = [self._inputs[held] for held in late]
        self._to_prior()
        self._pulled.clear()
        if not stamp:
            return []
        self._floor = stamp
        for held, (observation, true_mesh, now) in zip(late, inputs):
            self._take(held, observation, true_mesh, now)
        self._newest = None  # a replay's frames, older than any re-derived, are taken
        return late

    def _to_prior(self) -> None:
        self._current = self._current_time = None
        self._beliefs.clear()
        self._inputs.clear()
        self.frames = 0
