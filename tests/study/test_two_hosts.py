"""The graph split over two hosts: simulator and runner on one, estimator and planner on the
other, as two network namespaces joined by a veth pair (tissue_study.graphs.netns). Discovery goes
by ROS_STATIC_PEERS over the subnet, never localhost; the run must equal the single-host
graph's, and the veth must have carried the messages (not shared memory beside it).

The reference is the same params run by run_graph on one host."""
from __future__ import annotations

import os
from collections import Counter
from pathlib import Path

import pytest
from mcap.reader import make_reader

from tissue_study.graphs.graph import run_graph
from tissue_record.metrics import load_metrics
from tissue_study.graphs.netns import HostPair, NetnsUnavailable, graph_on_two_hosts
from tissue_record.params_file import RUNNER_NODE, node_params, write_params
from tissue_study.configure import load_params, with_overrides

EPISODES, STEPS, SEED = 3, 2, 5


pytestmark = pytest.mark.graph
"""Starts node processes or studies: the graph tier (tests/conftest.py)."""


@pytest.fixture
def hosts():
    try:
        pair = HostPair.create()
    except NetnsUnavailable as err:
        pytest.skip(f"this machine cannot make network namespaces: {err}")
    with pair:
        yield pair


def payload_bytes(bag: Path) -> Counter:
    """The CDR bytes of every recorded message, per topic."""
    sizes: Counter = Counter()
    with open(next(bag.glob("*.mcap")), "rb") as f:
        for _, channel, message in make_reader(f).iter_messages():
            sizes[channel.topic] += len(message.data)
    return sizes


def _log(folder: Path) -> str:
    return "\n".join(p.read_text(errors="replace")[-3000:] for p in sorted(folder.rglob("*.log")))


def test_graph_over_two_hosts_equals_one_host(hosts, tmp_path):
    params = with_overrides(load_params(), episodes=EPISODES, steps=STEPS, seed=SEED,
                            method="gaussian", num_candidates=200)
    node_params(params, RUNNER_NODE)["progress"] = False
    # The estimates as they crossed the wire, posterior modes included, for the byte counts.
    node_params(params, RUNNER_NODE)["record_modes"] = True
    params_file = tmp_path / "params.yaml"
    write_params(params, params_file)

    two = tmp_path / "two_hosts"
    code = graph_on_two_hosts(hosts, params_file, two, domain_id=os.environ["ROS_DOMAIN_ID"],
                              timeout=90)
    assert code == 0, _log(two)
    a = hosts.a.counters()

    _, split = load_metrics(two / "metrics.json")
    assert [r.failed for r in split] == [None] * EPISODES
    assert all(len(r.exposures) == STEPS + 1 for r in split)
    # The same params on one host (loopback discovery, shared memory): the same exposures.
    assert run_graph(params, tmp_path / "one_host", quiet=True) == 0
    _, single = load_metrics(tmp_path / "one_host" / "metrics.json")
    assert [r.exposures for r in split] == [r.exposures for r in single]

    # What the runner received crossed the veth at least once: observations and executed pulls
    # from the simulator to the estimator (a -> b), estimates and pulls back (b -> a).
    sent = payload_bytes(two / "bag")
    assert a["tx_bytes"] >= sent["/tissue/observation"] + sent["/tissue/pull_executed"] > 0
    assert a["rx_bytes"] >= sent["/tissue/mesh_estimate"] + sent["/tissue/pull_command"] > 0
    # The estimates dominate (covariances and posterior modes): ~80 kB each for gaussian.
    assert sent["/tissue/mesh_estimate"] >= EPISODES * (STEPS + 1) * 50_000
