"""One plan when asked (issue 22): which estimate a plan request names and when it is due."""
from __future__ import annotations

import pytest

from tissue_planner.requests import LATEST, PlanRequests


def test_a_request_is_answered_once_on_the_estimate_it_names():
    requests: PlanRequests[str] = PlanRequests(history=4, timeout=1.0)
    assert requests.estimate(10, "e10", 0.0) == []  # an estimate alone is no request
    due, warning = requests.request(10, 0.1)
    assert [d.stamp for d in due] == [10] and due[0].estimate == "e10" and warning is None
    due, warning = requests.request(10, 0.2)
    assert due == [] and "answered already" in warning


def test_a_request_before_its_estimate_waits_for_it_then_expires():
    requests: PlanRequests[str] = PlanRequests(timeout=0.5)
    assert requests.request(20, 0.0) == ([], None)
    assert [d.stamp for d in requests.estimate(20, "e20", 0.1)] == [20]
    assert requests.request(30, 1.0) == ([], None)
    assert requests.expire(1.2) == []
    assert requests.expire(1.6) == ["plan request for stamp 30: no estimate within 0.5 s; no pull"]
    assert requests.estimate(30, "e30", 1.7) == []  # expired: answered by nothing


def test_a_zero_stamp_asks_for_the_latest():
    requests: PlanRequests[str] = PlanRequests()
    assert requests.request(LATEST, 0.0) == ([], None)  # none yet: waits for the first
    assert [d.stamp for d in requests.estimate(5, "e5", 0.1)] == [5]
    requests.estimate(6, "e6", 0.2)
    due, _ = requests.request(LATEST, 0.3)
    assert [d.stamp for d in due] == [6]


def test_a_request_for_an_estimate_never_had_or_no_longer_held_is_refused_saying_which():
    requests: PlanRequests[str] = PlanRequests(history=2)
    for stamp in (10, 20, 30):
        requests.estimate(stamp, f"e{stamp}", 0.0)
    due, warning = requests.request(25, 0.1)
    assert due == [] and "never received (holding 20..30)" in warning
    due, warning = requests.request(10, 0.1)
    assert due == [] and "no longer held" in warning
    with pytest.raises(ValueError):
        PlanRequests(history=0)


def test_a_request_outwaits_an_estimators_wait_for_its_readers():
    """The simulator asks for the plan as it publishes the frame; the estimate may come after a
    cold start's wait for its readers (a first episode got no pull when requests gave up at 1 s)."""
    from tissue_contract.runtime import discovery

    from tissue_planner.requests import REQUEST_TIMEOUT

    assert PlanRequests().timeout == REQUEST_TIMEOUT > discovery.MATCH_TIMEOUT + discovery.MATCH_SETTLE
