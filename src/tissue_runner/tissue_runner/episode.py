"""One episode of the runner as a plain state machine: no ROS, so it is tested without a graph.

The node calls the reset service, hands the reply to ``EpisodeMachine.reset_answered``, keeps
adding the messages it receives to the ``StepLog`` and calls ``poll`` after each spin; the
machine measures exposure on every true mesh of the episode and says whose markers are due.
Per episode: the reset's frames, then ``steps`` times estimate -> pull -> the next frames,
then a short grace for the estimate of the last frame, so the bag holds it (no plan is asked
on it: its pull would not apply). An observation is ``frames`` frames of one true state (the
simulator as a camera, ``frames_per_step``): a step's exposure is measured on the true mesh of
its last frame, the one the plan is asked on and its pull answers. Every wait has its own
timeout; a silent node fails the episode with its name.
"""
from __future__ import annotations

import enum
from dataclasses import dataclass

from tissue_contract.codecs import MessageError, ResetReply, decode_reset_reply
from tissue_contract.topics import (MESH_ESTIMATE_TOPIC, MESH_TRUE_TOPIC, PULL_COMMAND_TOPIC,
                                    RESET_SERVICE)
from tissue_model.exposure import exposure
from tissue_record.bag.steplog import StepLog
from tissue_record.metrics import EpisodeRecord

from .last_heard import LastHeard


class GraphConflict(Exception):
    """This runner cannot tell its own graph's messages from another's (a simulator with other
    settings answered, or a second simulator or runner shares the namespace): the run stops."""


@dataclass(frozen=True)
class Expected:
    """The simulator settings a runner's episodes are measured under."""

    seed: int
    scenario: str
    pulls_per_episode: int
    frames_per_step: int = 1

    def check(self, reply: ResetReply) -> None:
        """``GraphConflict`` naming every setting the reply disagrees on."""
        self._compare({key: getattr(reply, key) for key in
                       ("seed", "scenario", "pulls_per_episode", "frames_per_step")},
                      "the simulator that answered the reset")

    def check_parameters(self, seed: object, scenario: object) -> None:
        """``GraphConflict`` if the simulator's ``seed`` or ``scenario`` parameter (None: not
        read) is not this runner's, before any reset."""
        self._compare({key: value for key, value in (("seed", seed), ("scenario", scenario))
                       if value is not None}, "the simulator")

    def _compare(self, got: dict[str, object], who: str) -> None:
        wrong = {key: (value, getattr(self, key)) for key, value in got.items()
                 if value != getattr(self, key)}
        if wrong:
            raise GraphConflict(
                f"{who} runs with other settings than this "
                "runner: " + ", ".join(f"{key}={value} (runner expects {want})"
                                       for key, (value, want) in wrong.items())
                + "; is another graph in this namespace and domain? Give each graph its own "
                  "namespace (-r __ns:=/name) or ROS_DOMAIN_ID")


class Phase(enum.Enum):
    RESET = "waiting for the reset reply"
    FIRST_TRUE = "waiting for the episode's first true mesh"
    PULL = "waiting for the estimate and pull of the current step"
    NEXT_TRUE = "waiting for the true mesh after the pull"
    GRACE = "waiting briefly for the last observation's estimate"
    DONE = "done"


class EpisodeMachine:
    """One episode, from the reset request to its last measured step."""

    def __init__(self, index: int, steps: int, log: StepLog, last_heard: LastHeard,
                 expected: Expected, step_timeout: float, final_grace: float,
                 now: float) -> None:
        if steps < 1:
            raise ValueError(f"an episode needs at least one step, got {steps}")
        self.record = EpisodeRecord(index=index)
        self.steps = steps
        self.log = log
        self.last_heard = last_heard
        self.expected = expected
        self.frames = expected.frames_per_step
        self.step_timeout = step_timeout
        self.final_grace = final_grace
        self.phase = Phase.RESET
        self._deadline = now + step_timeout
        self._current: int | None = None
        """Stamp of the observation whose pull the episode waits for."""

    @property
    def done(self) -> bool:
        return self.phase is Phase.DONE

    def reset_answered(self, success: bool, message: str, now: float) -> None:
        """The reset service's answer. ``GraphConflict`` if it is not this graph's simulator's."""
        if self.phase is not Phase.RESET:
            return  # a late answer to a reset that already timed out
        if not success:
            self._fail(f"{self.last_heard.name(RESET_SERVICE)} refused: {message}")
            return
        try:
            reply = decode_reset_reply(message)
        except MessageError as err:
            raise GraphConflict(f"the reset was answered by something that is not a tissue "
                                f"simulator: {err}") from None
        self.expected.check(reply)
        self.record.index = reply.episode
        self._current = reply.stamp - 1  # the first frame's stamp is the reply's
        self._enter(Phase.FIRST_TRUE, now, self.step_timeout)

    def poll(self, now: float) -> list[int]:
        """Advance as far as the log allows; the stamps whose step markers are due now."""
        markers: list[int] = []
        while not self.done and self._advance(now, markers):
            pass
        if not self.done and now >= self._deadline:
            self._time_out(now, markers)
        return markers

    def _advance(self, now: float, markers: list[int]) -> bool:
        """One transition if its condition holds; False when the machine must wait."""
        current = self._current
        if current is None:  # no reply yet
            return False
        if self.phase is Phase.FIRST_TRUE and (first := self._following(current)) is not None:
            self._measure(first)
            self._current = first
            self._enter(Phase.PULL, now, self.step_timeout)
        elif self.phase is Phase.PULL and current in self.log.pulls:
            self._enter(Phase.NEXT_TRUE, now, self.step_timeout)
        elif self.phase is Phase.NEXT_TRUE and (following := self._following(current)) is not None:
            markers.append(current)
            self._measure(following)
            self._current = following
            if len(self.record.exposures) > self.steps:
                self._enter(Phase.GRACE, now, self.final_grace)
            else:
                self._enter(Phase.PULL, now, self.step_timeout)
        elif self.phase is Phase.GRACE and current in self.log.estimates:
            markers.append(current)
            self.phase = Phase.DONE
        else:
            return False
        return True

    def _time_out(self, now: float, markers: list[int]) -> None:
        if self.phase is Phase.GRACE and self._current is not None:
            # Not a failure: nothing of the last observation is needed to measure the episode.
            markers.append(self._current)
            self.phase = Phase.DONE
        elif self.phase is Phase.RESET:
            self._fail(f"{self.last_heard.name(RESET_SERVICE)} did not answer within "
                       f"{self.step_timeout:.1f} s")
        elif self.phase is Phase.PULL:
            silent = (MESH_ESTIMATE_TOPIC if self._current not in self.log.estimates
                      else PULL_COMMAND_TOPIC)
            self._fail(self.last_heard.describe(silent, now))
        else:
            self._fail(self.last_heard.describe(MESH_TRUE_TOPIC, now))

    def _following(self, after: int) -> int | None:
        """The last frame's true mesh of the observation after the stamp ``after`` (the result
        of its pull, or the reset): the ``frames``-th true mesh after it, None until it came."""
        later = [s for s in self.log.true_order if s > after]
        return later[self.frames - 1] if len(later) >= self.frames else None

    def _measure(self, stamp: int) -> None:
        assert self.log.target is not None, "the runner starts episodes once it has the target"
        self.record.stamps.append(stamp)
        self.record.exposures.append(exposure(self.log.true[stamp], self.log.target))

    def _enter(self, phase: Phase, now: float, timeout: float) -> None:
        self.phase = phase
        self._deadline = now + timeout

    def _fail(self, why: str) -> None:
        self.record.failed = why
        self.phase = Phase.DONE
