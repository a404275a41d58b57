"""What the runner does with each message it receives, apart from the node that receives it.

``Intake.take`` notes when the message's topic was heard (``episode.Silence``), decodes it into
the ``StepLog`` and writes its CDR bytes to the bag (``recorder.BagRecorder``): an estimate
without its posterior modes unless ``record_modes``, rounded to the stated precision
(``precision``); every other message as it arrived. A message the codecs refuse is recorded all
the same, with a rate-limited warning; the runner's own markers are only recorded. While
``recording`` is off (the warm-up episode) nothing reaches the bag.
"""
from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass

from rclpy.serialization import deserialize_message, serialize_message

from tissue_contract import topics
from tissue_contract.codecs import MessageError, without_modes
from tissue_record.bag.steplog import StepLog
from tissue_record.bag.writer import BagRecorder

from .precision import reduce_precision, reduce_precision_cdr
from .silence import Silence


@dataclass(frozen=True)
class EstimateRecording:
    """How estimates are recorded (the runner's record_* parameters)."""

    modes: bool
    position_bits: int
    covariance_bits: int


class Intake:
    """The runner's handling of every message it receives (see the module doc)."""

    def __init__(self, steplog: StepLog, recorder: BagRecorder, silence: Silence,
                 resolved: Mapping[str, str], estimates: EstimateRecording,
                 now_ns: Callable[[], int], warn: Callable[[str], None]) -> None:
        """``resolved``: contract name -> the name it resolves to (the bag's topic names);
        ``now_ns``: the receive clock (the bag's log times); ``warn``: the throttled warning."""
        self.steplog = steplog
        self.recorder = recorder
        self.silence = silence
        self.resolved = dict(resolved)
        self.estimates = estimates
        self._now_ns = now_ns
        self._warn = warn
        self.recording = True
        self.received = 0
        """Messages taken so far (the runner's drain waits until a wait brings none)."""

    def take(self, topic: str, cls: type, data: bytes) -> None:
        """One message of contract topic ``topic`` (type ``cls``), as the CDR bytes that came."""
        self.received += 1
        self.silence.heard(topic, time.monotonic())
        received_ns = self._now_ns()
        if topic == topics.MARKERS_TOPIC:  # our own
            self._record(topic, received_ns, data)
            return
        msg = deserialize_message(data, cls)
        try:
            self.steplog.add(topic, msg, received_ns)
            if topic == topics.MESH_ESTIMATE_TOPIC:
                data = self._estimate_bytes(msg, data)
        except MessageError as err:
            self._warn(f"{self.resolved[topic]}: unusable message recorded: {err}")
        self._record(topic, received_ns, data)

    def _estimate_bytes(self, msg: object, data: bytes) -> bytes:
        bits = (self.estimates.position_bits, self.estimates.covariance_bits)
        stripped = msg if self.estimates.modes else without_modes(msg)  # type: ignore[arg-type]
        if stripped is msg:  # the bytes as received, rounded where they lie
            return reduce_precision_cdr(data, msg, *bits)  # type: ignore[arg-type]
        # re-encoded anyway: round the new message, serialise it once
        return serialize_message(reduce_precision(stripped, *bits))

    def _record(self, topic: str, received_ns: int, data: bytes) -> None:
        if self.recording:
            self.recorder.write(self.resolved[topic], received_ns, data)
