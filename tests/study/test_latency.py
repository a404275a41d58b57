"""The loop's per-stage latency from receive times (tissue_study.report.stats), on constructed runs."""
from __future__ import annotations

import pytest

from tissue_contract.topics import MESH_ESTIMATE_TOPIC, OBSERVATION_TOPIC, PULL_COMMAND_TOPIC
from tissue_record.metrics import EpisodeRecord
from tissue_study.report.stats import STAGES, merge_samples, stage_samples, summarise_stages


MS = 1_000_000


def _two_step_episode(reset: int, first: int, second: int, third: int):
    """An episode's record and receive times (ns): obs +1 ms after each stamp, estimate +2 ms
    later, pull +3 ms after that; the reset was asked ``first - reset`` before obs[first]."""
    record = EpisodeRecord(index=0, exposures=[0.1, 0.2, 0.3], stamps=[first, second, third],
                           reset_ns=reset)
    obs = {s: s + 1 * MS for s in record.stamps}
    est = {s: obs[s] + 2 * MS for s in record.stamps}
    pull = {s: est[s] + 3 * MS for s in record.stamps}
    return record, {OBSERVATION_TOPIC: obs, MESH_ESTIMATE_TOPIC: est, PULL_COMMAND_TOPIC: pull}


def test_stage_samples_measure_each_hop_from_receive_times():
    record, received = _two_step_episode(0, 10 * MS, 30 * MS, 50 * MS)
    samples = stage_samples([record], received)
    assert samples[STAGES[0]] == [pytest.approx(11.0)]  # reset -> obs[first] = 11 ms
    assert samples[STAGES[1]] == [pytest.approx(2.0)] * 3
    assert samples[STAGES[2]] == [pytest.approx(3.0)] * 3
    # pull of stamp 10 ms arrived at 16 ms; the next observation at 31 ms.
    assert samples[STAGES[3]] == [pytest.approx(15.0)] * 2
    assert samples[STAGES[4]] == []  # no previous episode


def test_between_episodes_is_from_the_last_arrival_to_the_next_reset():
    first, rec_a = _two_step_episode(0, 10 * MS, 30 * MS, 50 * MS)
    second, rec_b = _two_step_episode(70 * MS, 80 * MS, 90 * MS, 100 * MS)
    received = {t: {**rec_a[t], **rec_b[t]} for t in rec_a}
    samples = stage_samples([first, second], received)
    assert samples[STAGES[4]] == [pytest.approx(70.0 - 56.0)]  # last pull of the first at 56 ms


def test_failed_episodes_and_missing_messages_are_left_out():
    record, received = _two_step_episode(0, 10 * MS, 30 * MS, 50 * MS)
    del received[MESH_ESTIMATE_TOPIC][30 * MS]
    failed = EpisodeRecord(index=1, stamps=[60 * MS], failed="silent", reset_ns=55 * MS)
    samples = stage_samples([record, failed], received)
    assert len(samples[STAGES[1]]) == 2 and len(samples[STAGES[2]]) == 2
    assert samples[STAGES[0]] == [pytest.approx(11.0)]


def test_summary_has_every_stage_with_percentiles_or_none():
    rows = summarise_stages(merge_samples([{STAGES[1]: [1.0, 2.0, 3.0]}, {STAGES[1]: [4.0]}]))
    assert [r.stage for r in rows] == list(STAGES)
    assert rows[1].n == 4 and rows[1].p50_ms == pytest.approx(2.5)
    assert rows[0].n == 0 and rows[0].p50_ms is None
