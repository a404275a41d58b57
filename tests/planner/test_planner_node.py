"""tissue-planner as a process over DDS, with tissue-sim: estimate and plan request in, pull
out, pull applied; no pull unasked, one per request, bad requests warned about."""
from __future__ import annotations

import pytest

import numpy as np
from geometry_msgs.msg import PolygonStamped
from nav_msgs.msg import Path
from sensor_msgs.msg import PointCloud2, PointField
from std_msgs.msg import Header
from std_srvs.srv import Trigger

from tissue_contract import qos, topics
from tissue_contract.codecs import decode_mesh, decode_pull, encode_mesh, ns_to_stamp, stamp_to_ns
from tissue_model.scenarios import get_scenario
from tissue_planner.scoring import EXPECTED_WITHOUT_MODES
from tissue_planner.planner import Planner, PlannerConfig


pytestmark = pytest.mark.graph
"""Starts node processes or studies: the graph tier (tests/conftest.py)."""


def malformed_meshes(good: PointCloud2) -> list[PointCloud2]:
    """Estimates the planner must drop: wrong shape, a missing field, short data, NaN."""
    wrong_shape = encode_mesh(decode_mesh(good), good.header.stamp, "tissue")
    wrong_shape.height, wrong_shape.width = 1, 900
    no_y = encode_mesh(decode_mesh(good), good.header.stamp, "tissue")
    no_y.fields = [f for f in no_y.fields if f.name != "y"]
    short = encode_mesh(decode_mesh(good), good.header.stamp, "tissue")
    short.data = short.data[:-12]
    nan = decode_mesh(good)
    nan[3, 4, 0] = np.nan
    wrong_type = encode_mesh(decode_mesh(good), good.header.stamp, "tissue")
    wrong_type.fields[0].datatype = PointField.FLOAT64
    return [wrong_shape, no_y, short, encode_mesh(nan, good.header.stamp, "tissue"), wrong_type]


def test_planner_node_answers_estimates_and_the_sim_applies_its_pulls(start_node, client):
    node = client.node
    meshes, pulls, targets, observations = [], [], [], []
    mesh_sub = node.create_subscription(PointCloud2, topics.MESH_TRUE_TOPIC, meshes.append, qos.reliable())
    obs_sub = node.create_subscription(PointCloud2, topics.OBSERVATION_TOPIC, observations.append,
                                       qos.reliable())
    node.create_subscription(Path, topics.PULL_COMMAND_TOPIC, pulls.append, qos.reliable())
    node.create_subscription(PolygonStamped, topics.TARGET_TOPIC, targets.append, qos.latched())
    estimates = node.create_publisher(PointCloud2, topics.MESH_ESTIMATE_TOPIC, qos.reliable())
    requests = node.create_publisher(Header, topics.PLAN_REQUEST_TOPIC, qos.reliable())

    def request(stamp) -> None:
        requests.publish(Header(stamp=stamp, frame_id="tissue"))

    # Before any target exists the planner drops what it is asked to plan on (with a warning)
    # and stays up.
    planner = start_node("tissue-planner", "--ros-args", "-p", "seed:=5", "-p", "num_candidates:=300",
                         "-p", "request_timeout:=1.0")
    client.spin_until(lambda: estimates.get_subscription_count() > 0
                      and requests.get_subscription_count() > 0, 30, "planner subscriptions")
    flat = encode_mesh(np.zeros((30, 30, 2), np.float32), ns_to_stamp(1), "tissue")
    estimates.publish(flat)
    client.spin_for(0.5)
    assert not pulls  # an estimate alone is no request
    request(flat.header.stamp)
    # The request waits request_timeout (1 s) for the latched target, then is answered with a
    # warning naming the topic and who publishes it.
    client.spin_for(2.0)
    assert planner.alive() and not pulls
    assert ("no target; waiting for /tissue/target (latched), which the tracker or the "
            "simulator publishes; no pull") in planner.log()

    # The simulator's own plan requests go elsewhere: this test asks for every plan itself.
    sim = start_node("tissue-sim", "--ros-args", "-p", "seed:=3", "-p", "scenario:=paper",
                     "-r", "tissue/plan_request:=/elsewhere/plan_request")
    # Reset only once the simulator's publishers have matched ours (DDS discovery).
    client.spin_until(lambda: mesh_sub.get_publisher_count() and obs_sub.get_publisher_count(), 30,
                      "the simulator's publishers")
    # Our readers seeing the simulator's writers does not mean its writers see our readers yet
    # (DDS matches each side on its own): a first episode can go unheard, so reset again, as
    # the runner's warm-up does (one such miss in a loaded CI run).
    for attempt in range(3):
        assert client.call(Trigger, topics.RESET_SERVICE).success
        try:
            client.spin_until(lambda: meshes and targets and observations, 10,
                              "first true mesh and target")
            break
        except AssertionError:
            if attempt == 2:
                raise
    truth = meshes[-1]
    client.spin_until(lambda: "target x [" in planner.log(), 30, "planner to receive the target")

    # Malformed estimates, each asked for: dropped with warnings, no pull, the planner survives.
    for k, msg in enumerate(malformed_meshes(truth)):
        msg.header.stamp = ns_to_stamp(stamp_to_ns(truth.header.stamp) - 100 - k)
        estimates.publish(msg)
        request(msg.header.stamp)
    client.spin_for(1.5)
    assert planner.alive() and not pulls
    assert planner.log().count("dropping estimate") >= 1

    # The true mesh as the estimate: a pull with the estimate's stamp, identical to the
    # in-process planner's, which the simulator applies (a new true mesh follows).
    seen_meshes, seen_observations = len(meshes), len(observations)
    estimates.publish(truth)
    request(truth.header.stamp)
    client.spin_until(lambda: pulls, 30, "pull command")
    pull = pulls[-1]
    assert stamp_to_ns(pull.header.stamp) == stamp_to_ns(truth.header.stamp)
    assert pull.header.frame_id == "tissue" and len(pull.poses) == 2
    grasp, release = decode_pull(pull)
    expected = Planner(get_scenario("paper").target,
                       PlannerConfig(num_candidates=300, seed=5)).plan(decode_mesh(truth))
    np.testing.assert_array_equal(grasp, expected.grasp_point)
    np.testing.assert_array_equal(release, expected.release_point)
    # The default objective (expected) on an estimate without modes: the mean's plan, said.
    assert expected.objective_used == "mean" and expected.note == EXPECTED_WITHOUT_MODES
    client.spin_until(lambda: EXPECTED_WITHOUT_MODES in planner.log(), 10, "the planner's note")
    client.spin_until(lambda: len(meshes) > seen_meshes and len(observations) > seen_observations,
                      30, "observation and true mesh after the pull")
    assert stamp_to_ns(observations[-1].header.stamp) > stamp_to_ns(truth.header.stamp)
    assert stamp_to_ns(meshes[-1].header.stamp) == stamp_to_ns(observations[-1].header.stamp)
    if not expected.is_noop:
        assert np.abs(decode_mesh(meshes[-1]) - decode_mesh(truth)).max() > 1e-3
    assert planner.alive() and sim.alive()

    # One pull per request: asked again, the planner warns and stays quiet.
    client.spin_for(1.0)
    assert len(pulls) == 1
    request(truth.header.stamp)
    client.spin_until(lambda: "answered already" in planner.log(), 10, "the second request's warning")
    # An estimate nobody asks for gets no pull; a request for an estimate the planner never had
    # gets a warning and none; a zero stamp asks for the latest.
    newest = meshes[-1]
    estimates.publish(newest)
    client.spin_for(0.5)
    assert len(pulls) == 1
    request(ns_to_stamp(stamp_to_ns(newest.header.stamp) - 7))
    client.spin_until(lambda: "never received" in planner.log(), 10, "the unknown request's warning")
    assert len(pulls) == 1
    request(ns_to_stamp(0))
    client.spin_until(lambda: len(pulls) == 2, 10, "the pull for the latest estimate")
    assert stamp_to_ns(pulls[-1].header.stamp) == stamp_to_ns(newest.header.stamp)
    # A request for an estimate that never comes is dropped after request_timeout, said.
    request(ns_to_stamp(stamp_to_ns(newest.header.stamp) + 10**9))
    client.spin_until(lambda: "no estimate within" in planner.log(), 10, "the timeout's warning")
    assert len(pulls) == 2 and planner.alive()
