"""The graph split over two hosts: simulator and runner on one, estimator and planner on the
other, as two network namespaces joined by a veth pair (tissue_runner.netns). Discovery goes
by ROS_STATIC_PEERS over the subnet, never localhost; the run must equal the single-host
graph's, and the veth must have carried the messages (not shared memory beside it).

The reference is the in-process loop with the same seeded episodes: test_runner_graph asserts
that the single-host graph equals it for exactly these parameters (seed 5, gaussian, 3 x 2
steps, 200 candidates), so equal to it is equal to the single-host graph, without a second
graph's start-up (and its first-episode start-up race, see tissue_runner.netns)."""
from __future__ import annotations

import os
from collections import Counter
from pathlib import Path

import pytest
from mcap.reader import make_reader

from tissue_estimator.estimators import make_estimator
from tissue_planner.planner import Planner, PlannerConfig
from tissue_runner.inprocess import run_inprocess
from tissue_runner.metrics import load_metrics
from tissue_runner.netns import HostPair, NetnsUnavailable, graph_on_two_hosts
from tissue_runner.params import RUNNER, load_params, node_params, with_overrides, write_params
from tissue_sim.scenarios import get_scenario

EPISODES, STEPS, SEED = 3, 2, 5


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
    node_params(params, RUNNER)["progress"] = False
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
    local = run_inprocess("paper", seed=SEED, episodes=EPISODES, steps=STEPS,
                          estimator=make_estimator("gaussian", "paper"),
                          planner=Planner(get_scenario("paper").target,
                                          PlannerConfig(num_candidates=200, seed=0)))
    assert [r.exposures for r in split] == [r.exposures for r in local]

    # What the runner received crossed the veth at least once: observations and executed pulls
    # from the simulator to the estimator (a -> b), estimates and pulls back (b -> a).
    sent = payload_bytes(two / "bag")
    assert a["tx_bytes"] >= sent["/tissue/observation"] + sent["/tissue/pull_executed"] > 0
    assert a["rx_bytes"] >= sent["/tissue/mesh_estimate"] + sent["/tissue/pull_command"] > 0
    # The estimates dominate (covariances and posterior modes): ~80 kB each for gaussian.
    assert sent["/tissue/mesh_estimate"] >= EPISODES * (STEPS + 1) * 50_000
