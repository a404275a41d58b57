"""What nodes report besides the loop's data: the estimator's diagnostics per frame
(``EstimateReport`` on ``ESTIMATE_DIAGNOSTICS_TOPIC``) and the simulator's reset reply (the
text of the reset service's ``std_srvs/Trigger`` response). No rclpy; decoders raise
``MessageError`` saying why, and read older messages that lack a field with its default.
"""
from __future__ import annotations

from dataclasses import dataclass, fields

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from std_msgs.msg import Header

from .stamps import MessageError


@dataclass(frozen=True)
class EstimateReport:
    """What the estimator did with one frame (``ESTIMATE_DIAGNOSTICS_TOPIC``, stamped like the
    observation and its estimate)."""

    points: int
    """Valid points of the observation (0: a blind step, answered with the prior)."""
    discounted: int
    """Of those, how many the robust screen discounted as inconsistent."""
    fused: bool
    """Whether the prior was anything but the scenario prior: the previous frame's belief, or
    one pushed through a pull."""
    frames: int = 1
    """Frames the belief holds since the last reset or pull, this one included (1: this frame
    alone, as without fusion)."""
    dropped: int = 0
    """Frames dropped so far by this estimator as out of order (older than the newest taken) or
    older than the last reset."""


ESTIMATE_STATUS_NAME = "tissue_estimator: estimate"
_REPORT_KEYS = tuple(f.name for f in fields(EstimateReport))
_REPORT_DEFAULTS = {f.name: f.default for f in fields(EstimateReport)}


def encode_estimate_report(report: EstimateReport, stamp: Time,
                           frame_id: str) -> DiagnosticArray:
    """One ``DiagnosticStatus`` (OK; WARN when points were discounted or none were seen) with
    the report's values as key/value pairs."""
    level = DiagnosticStatus.WARN if report.discounted or not report.points else DiagnosticStatus.OK
    text = (f"{report.discounted} of {report.points} point(s) discounted" if report.points
            else "blind step: answered with the prior")
    if report.frames > 1:
        text += f"; belief of {report.frames} frames"
    values = [KeyValue(key=k, value=str(getattr(report, k)).lower()) for k in _REPORT_KEYS]
    return DiagnosticArray(header=Header(stamp=stamp, frame_id=frame_id), status=[
        DiagnosticStatus(level=level, name=ESTIMATE_STATUS_NAME, message=text, values=values)])


def decode_estimate_report(msg: DiagnosticArray) -> EstimateReport:
    """The report in an estimate diagnostics message; MessageError if it has none."""
    for status in msg.status:
        if status.name == ESTIMATE_STATUS_NAME:
            values = {kv.key: kv.value for kv in status.values}
            try:
                return EstimateReport(
                    points=int(values["points"]), discounted=int(values["discounted"]),
                    fused=values["fused"] == "true",
                    frames=int(values.get("frames", _REPORT_DEFAULTS["frames"])),
                    dropped=int(values.get("dropped", _REPORT_DEFAULTS["dropped"])))
            except (KeyError, ValueError) as err:
                raise MessageError(f"estimate diagnostics: bad values {values}: {err}") from None
    raise MessageError(f"no {ESTIMATE_STATUS_NAME!r} status in the diagnostics")


@dataclass(frozen=True)
class ResetReply:
    """What the simulator answers a reset with: the episode it started, the stamp of that
    episode's first observation and true mesh, and the settings it runs with."""

    episode: int
    stamp: int
    """Header stamp (integer nanoseconds) of the episode's first observation and true mesh."""
    seed: int
    scenario: str
    pulls_per_episode: int
    frames_per_step: int = 1
    """Frames the simulator publishes after a reset or a pull (a simulator from before frames
    answers without it: 1)."""


_RESET_REPLY_FIELDS = ("episode", "stamp", "seed", "scenario", "pulls_per_episode")
_RESET_REPLY_OPTIONAL = {"frames_per_step": 1}


def encode_reset_reply(reply: ResetReply) -> str:
    """The reply as ``key=value`` words, e.g. ``episode=0 stamp=17... seed=0 scenario=paper
    pulls_per_episode=1 frames_per_step=1`` (a Trigger response carries one string)."""
    if not reply.scenario or any(c.isspace() or c == "=" for c in reply.scenario):
        raise MessageError(f"reset reply: scenario {reply.scenario!r} cannot be sent as one word")
    return " ".join(f"{key}={getattr(reply, key)}"
                    for key in (*_RESET_REPLY_FIELDS, *_RESET_REPLY_OPTIONAL))


def decode_reset_reply(text: str) -> ResetReply:
    """Read a reset reply; ``MessageError`` names what is missing or malformed. Unknown words
    are ignored, so a simulator may add fields."""
    words: dict[str, str] = {}
    for word in text.split():
        key, sep, value = word.partition("=")
        if sep and (key in _RESET_REPLY_FIELDS or key in _RESET_REPLY_OPTIONAL):
            words.setdefault(key, value)
    missing = [key for key in _RESET_REPLY_FIELDS if key not in words]
    if missing:
        raise MessageError(f"reset reply {text[:120]!r} lacks {', '.join(missing)}")

    def integer(key: str) -> int:
        try:
            return int(words.get(key, _RESET_REPLY_OPTIONAL.get(key, "")))
        except ValueError:
            raise MessageError(f"reset reply: {key}={words[key]!r} is not an integer") from None

    return ResetReply(episode=integer("episode"), stamp=integer("stamp"), seed=integer("seed"),
                      scenario=words["scenario"],
                      pulls_per_episode=integer("pulls_per_episode"),
                      frames_per_step=integer("frames_per_step"))
