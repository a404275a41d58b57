"""The runner's episode state machine and episode loop, without ROS: a fake clock and a StepLog
filled by hand stand in for the graph."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from tissue_contract.codecs import ResetReply, encode_reset_reply
from tissue_contract.grid import REFERENCE
from tissue_contract.topics import MESH_ESTIMATE_TOPIC, RESET_SERVICE
from tissue_model.exposure import exposure
from tissue_model.scenarios import get_scenario
from tissue_record.bag.steplog import StepLog
from tissue_record.metrics import EpisodeRecord, RunInfo
from tissue_runner.episode import EpisodeMachine, Expected, GraphConflict, Phase
from tissue_runner.loop import FailurePolicy, exit_status, run_episodes
from tissue_runner.last_heard import LastHeard


TARGET = get_scenario("paper").target
EXPECTED = Expected(seed=4, scenario="paper", pulls_per_episode=2)
PULL = (np.array([0.5, 0.9]), np.array([0.5, 1.0]))


def mesh(shift: float) -> np.ndarray:
    return (REFERENCE + np.float32([0.0, shift])).astype(np.float32)


def reply(stamp: int, **changes) -> str:
    fields = dict(episode=11, stamp=stamp, seed=4, scenario="paper", pulls_per_episode=2)
    return encode_reset_reply(ResetReply(**{**fields, **changes}))


def machine(log: StepLog, steps: int = 2, now: float = 0.0) -> EpisodeMachine:
    last_heard = LastHeard(0.0, {MESH_ESTIMATE_TOPIC: "/a/tissue/mesh_estimate"})
    return EpisodeMachine(0, steps, log, last_heard, EXPECTED, step_timeout=5.0, final_grace=1.0,
                          now=now)


def test_an_episode_measures_every_true_mesh_and_publishes_markers_per_step():
    log = StepLog(target=TARGET)
    m = machine(log)
    assert m.poll(0.1) == [] and m.phase is Phase.RESET
    m.reset_answered(True, reply(100), 0.2)
    assert m.record.index == 11  # the simulator's episode index
    log.true[100] = mesh(0.0)
    log.true_order.append(100)
    assert m.poll(0.3) == [] and m.phase is Phase.PULL
    log.estimates[100], log.pulls[100] = mesh(0.01), PULL
    assert m.poll(0.4) == [] and m.phase is Phase.NEXT_TRUE
    # A true mesh older than the current step is not the pull's result.
    log.true[90] = mesh(0.3)
    log.true_order.append(90)
    assert m.poll(0.45) == []
    log.true[200] = mesh(0.05)
    log.true_order.append(200)
    log.estimates[200], log.pulls[200] = mesh(0.05), PULL
    log.true[300] = mesh(0.08)
    log.true_order.append(300)
    # Both remaining steps complete in one poll; markers for each step's observation.
    assert m.poll(0.5) == [100, 200] and m.phase is Phase.GRACE
    log.estimates[300] = mesh(0.08)  # the final observation's: no pull answers it
    assert m.poll(0.6) == [300] and m.done
    assert m.record.failed is None and m.record.stamps == [100, 200, 300]
    assert m.record.exposures == [exposure(mesh(s), TARGET) for s in (0.0, 0.05, 0.08)]


def test_the_last_observation_gets_a_grace_not_a_failure():
    log = StepLog(target=TARGET)
    m = machine(log, steps=1)
    m.reset_answered(True, reply(1), 0.0)
    log.true[1], log.true[2] = mesh(0.0), mesh(0.1)
    log.true_order += [1, 2]
    log.estimates[1], log.pulls[1] = mesh(0.0), PULL
    assert m.poll(0.1) == [1] and m.phase is Phase.GRACE
    assert m.poll(1.0) == []
    assert m.poll(1.2) == [2] and m.done and m.record.failed is None


@pytest.mark.parametrize("fill, why", [
    ({}, "tissue/reset did not answer within 5.0 s"),
    ({"reset": True}, "tissue/mesh_true silent for"),
    ({"reset": True, "true": True}, "/a/tissue/mesh_estimate silent for 6.0 s (never heard)"),
    ({"reset": True, "true": True, "estimate": True}, "tissue/pull_command silent for"),
])
def test_a_silent_node_fails_the_episode_with_its_name(fill, why):
    log = StepLog(target=TARGET)
    m = machine(log, now=1.0)
    if fill.get("reset"):
        m.reset_answered(True, reply(1), 1.0)
    if fill.get("true"):
        log.true[1] = mesh(0.0)
        log.true_order.append(1)
    if fill.get("estimate"):
        log.estimates[1] = mesh(0.0)
    m.poll(1.0)
    assert not m.done
    m.poll(5.9)
    assert not m.done
    m.poll(6.0)
    assert m.done and why in m.record.failed


def test_a_reply_with_other_settings_or_from_something_else_is_a_conflict():
    m = machine(StepLog(target=TARGET))
    with pytest.raises(GraphConflict, match=r"seed=9 \(runner expects 4\), pulls_per_episode=0 "
                                            r"\(runner expects 2\)"):
        m.reset_answered(True, reply(1, seed=9, pulls_per_episode=0), 0.0)
    with pytest.raises(GraphConflict, match="not a tissue simulator"):
        machine(StepLog(target=TARGET)).reset_answered(True, "ok", 0.0)
    refused = machine(StepLog(target=TARGET))
    refused.reset_answered(False, "busy", 0.0)
    assert refused.done and refused.record.failed == f"{RESET_SERVICE} refused: busy"


def test_failure_policy():
    with pytest.raises(ValueError, match="on_failure must be continue or stop"):
        FailurePolicy(on_failure="bogus")
    with pytest.raises(ValueError, match="max_consecutive_failures"):
        FailurePolicy(max_consecutive_failures=-1)
    assert FailurePolicy("stop").stops(1)
    assert not FailurePolicy("continue", 3).stops(2) and FailurePolicy("continue", 3).stops(3)
    assert not FailurePolicy("continue", 0).stops(100)


def test_the_loop_writes_metrics_after_every_episode_and_stops_by_policy(tmp_path: Path):
    info = RunInfo("paper", "oracle", 200, 1, 0, episodes=10)
    path = tmp_path / "metrics.json"
    seen: list[int] = []
    errors: list[str] = []

    def episode(k: int) -> EpisodeRecord:
        if seen:  # metrics.json already holds every earlier episode
            assert len(json.loads(path.read_text())["episode_records"]) == len(seen)
        seen.append(k)
        return EpisodeRecord(k, [0.5, 0.6], [1, 2], failed="x silent" if k >= 2 else None)

    records = run_episodes(info, episode, path, FailurePolicy("continue", 2), errors.append,
                           progress=False)
    assert [r.index for r in records] == [0, 1, 2, 3]
    assert errors == ["episode 2 failed: x silent", "episode 3 failed: x silent",
                      "stopping after 2 failed episode(s) in a row"]
    assert json.loads(path.read_text())["episodes_failed"] == 2
    assert exit_status(info, records) == 1
    assert exit_status(RunInfo("paper", "oracle", 200, 1, 0, episodes=2), records[:2]) == 0


def test_the_loop_keeps_metrics_when_an_episode_raises(tmp_path: Path):
    info = RunInfo("paper", "oracle", 200, 1, 0, episodes=5)

    def episode(k: int) -> EpisodeRecord:
        if k == 2:
            raise GraphConflict("another graph")
        return EpisodeRecord(k, [0.5, 0.6], [1, 2])

    with pytest.raises(GraphConflict):
        run_episodes(info, episode, tmp_path / "m.json", FailurePolicy(), print, progress=False)
    assert len(json.loads((tmp_path / "m.json").read_text())["episode_records"]) == 2


def test_with_frames_a_step_is_measured_on_its_last_frame():
    """K frames per observation: the step waits for all K, measures the last (the one the plan
    is asked on, whose pull it waits for) and checks the simulator's frames_per_step."""
    log = StepLog(target=TARGET)
    last_heard = LastHeard(0.0, {MESH_ESTIMATE_TOPIC: "/a/tissue/mesh_estimate"})
    expected = Expected(seed=4, scenario="paper", pulls_per_episode=1, frames_per_step=3)
    m = EpisodeMachine(0, 1, log, last_heard, expected, step_timeout=5.0, final_grace=1.0, now=0.0)
    m.reset_answered(True, reply(100, pulls_per_episode=1, frames_per_step=3), 0.1)
    for stamp, shift in ((100, 0.0), (101, 0.0)):
        log.true[stamp] = mesh(shift)
        log.true_order.append(stamp)
    assert m.poll(0.2) == [] and m.phase is Phase.FIRST_TRUE  # two of three frames
    log.true[102] = mesh(0.0)
    log.true_order.append(102)
    assert m.poll(0.3) == [] and m.phase is Phase.PULL
    log.estimates[102], log.pulls[102] = mesh(0.0), PULL
    for stamp in (200, 201, 202):
        log.true[stamp] = mesh(0.1)
        log.true_order.append(stamp)
    assert m.poll(0.4) == [102] and m.phase is Phase.GRACE
    log.estimates[202] = mesh(0.1)
    assert m.poll(0.5) == [202] and m.record.stamps == [102, 202] and m.record.failed is None
    other = EpisodeMachine(0, 1, StepLog(target=TARGET), last_heard, expected, 5.0, 1.0, 0.0)
    with pytest.raises(GraphConflict, match="frames_per_step=1 \\(runner expects 3\\)"):
        other.reset_answered(True, reply(100, pulls_per_episode=1), 0.1)
