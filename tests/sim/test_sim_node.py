"""tissue-sim as a process over DDS: reset, observation, true mesh, pulls good and bad."""
from __future__ import annotations

import pytest

import numpy as np
from geometry_msgs.msg import PolygonStamped
from nav_msgs.msg import Path
from sensor_msgs.msg import PointCloud2
from std_srvs.srv import Trigger

from conftest import REPO

from tissue_contract import qos, topics
from tissue_contract.codecs import (decode_mesh, decode_observation, decode_target, encode_pull,
                                    stamp_to_ns)
from tissue_contract.grid import vertex_index
from tissue_model.scenarios import get_scenario


pytestmark = pytest.mark.graph
"""Starts node processes or studies: the graph tier (tests/conftest.py)."""


def test_sim_node_over_dds(start_node, client):
    # The package's params file, with one value overridden on the command line.
    params = REPO / "src" / "tissue_sim" / "config" / "sim.yaml"
    sim = start_node("tissue-sim", "--ros-args", "--params-file", str(params), "-p", "seed:=3")
    observations, meshes, targets = [], [], []
    node = client.node
    # A best-effort (sensor-data) subscriber must receive observations too.
    obs_sub = node.create_subscription(PointCloud2, topics.OBSERVATION_TOPIC, observations.append,
                                       qos.sensor_data())
    mesh_sub = node.create_subscription(PointCloud2, topics.MESH_TRUE_TOPIC, meshes.append, qos.reliable())
    node.create_subscription(PolygonStamped, topics.TARGET_TOPIC, targets.append, qos.latched())
    pulls = node.create_publisher(Path, topics.PULL_COMMAND_TOPIC, qos.reliable())
    # Discovery: reset only once the simulator's publishers and subscriber have matched ours.
    client.spin_until(lambda: obs_sub.get_publisher_count() and mesh_sub.get_publisher_count()
                      and pulls.get_subscription_count(), 20, "the simulator's endpoints")

    resp = client.call(Trigger, topics.RESET_SERVICE)
    assert resp.success and "episode=0" in resp.message and "seed=3" in resp.message
    client.spin_until(lambda: observations and meshes and targets, 20, "first observation")
    obs = decode_observation(observations[-1]).observation
    assert obs.indices.shape == (40,)
    assert observations[-1].header.frame_id == "tissue"
    mesh_msg = meshes[-1]
    assert (mesh_msg.height, mesh_msg.width) == (30, 30)
    assert stamp_to_ns(mesh_msg.header.stamp) == stamp_to_ns(observations[-1].header.stamp)
    assert decode_target(targets[-1]) == get_scenario("paper").target
    state = decode_mesh(mesh_msg)
    stamp = mesh_msg.header.stamp

    # Bad pulls: the node logs and stays alive, and publishes nothing new.
    grasp = state.reshape(-1, 2)[vertex_index(28, 15)]
    bad = [encode_pull(grasp, grasp + [1.0, 0.0], stamp, "tissue"),
           encode_pull(grasp, np.array([np.nan, 0.0]), stamp, "tissue"),
           Path(header=mesh_msg.header)]
    for msg in bad:
        pulls.publish(msg)
    client.spin_for(1.0)
    assert sim.alive() and len(meshes) == 1

    # A good pull changes the mesh; the stale stamp is then refused.
    pulls.publish(encode_pull(grasp, grasp + [0.0, 0.12], stamp, "tissue"))
    client.spin_until(lambda: len(meshes) >= 2 and len(observations) >= 2, 20, "mesh after pull")
    moved = decode_mesh(meshes[-1])
    assert np.abs(moved - state).max() > 0.05
    pulls.publish(encode_pull(grasp, grasp + [0.0, 0.12], stamp, "tissue"))
    client.spin_for(1.0)
    assert len(meshes) == 2 and sim.alive()
    log = sim.log()
    assert "exceeds the maximum" in log and "non-finite" in log and "two poses" in log
    assert "stale pull" in log

    # A grasp off the sheet is a missed grasp: the step counts, the sheet stays as it was.
    stamp = meshes[-1].header.stamp
    pulls.publish(encode_pull(np.array([5.0, 5.0]), np.array([5.0, 5.1]), stamp, "tissue"))
    client.spin_until(lambda: len(meshes) >= 3, 20, "mesh after a missed grasp")
    np.testing.assert_array_equal(decode_mesh(meshes[-1]), moved)
    assert "missed grasp" in sim.log()

    # A pull for the episode before a reset (a step the runner gave up on, then reset) is
    # dropped and said at info level: the runner has already reported that step.
    warnings = sim.log().count("[WARN]")
    assert client.call(Trigger, topics.RESET_SERVICE).success
    client.spin_until(lambda: len(meshes) >= 4, 20, "the mesh of the reset")
    pulls.publish(encode_pull(grasp, grasp + [0.0, 0.12], stamp, "tissue"))
    client.spin_for(1.0)
    assert len(meshes) == 4 and sim.alive()
    log = sim.log()
    assert "[INFO]" in next(line for line in log.splitlines() if "before the last reset" in line)
    assert log.count("[WARN]") == warnings


def test_next_episode_rewinds_the_next_reset_once(start_node, client):
    """How the runner repeats its warm-up episode: the reset after ``next_episode`` = K starts
    episode K with the same state, once; the parameter then reads -1 again."""
    start_node("tissue-sim", "--ros-args", "-p", "seed:=3")
    meshes: list[PointCloud2] = []
    sub = client.node.create_subscription(PointCloud2, topics.MESH_TRUE_TOPIC, meshes.append,
                                          qos.reliable())
    client.spin_until(lambda: sub.get_publisher_count(), 20, "the simulator's mesh publisher")
    replies = [client.call(Trigger, topics.RESET_SERVICE).message for _ in range(3)]
    assert [r.split()[0] for r in replies] == ["episode=0", "episode=1", "episode=2"]
    client.spin_until(lambda: len(meshes) == 3, 20, "three first meshes")

    assert client.set_parameter("tissue_sim", "next_episode", 1).successful
    assert "episode=1 " in client.call(Trigger, topics.RESET_SERVICE).message
    assert client.get_parameter("tissue_sim", "next_episode").integer_value == -1
    assert "episode=2 " in client.call(Trigger, topics.RESET_SERVICE).message  # once only
    client.spin_until(lambda: len(meshes) == 5, 20, "the rewound meshes")
    np.testing.assert_array_equal(decode_mesh(meshes[3]), decode_mesh(meshes[1]))

    refused = client.set_parameter("tissue_sim", "next_episode", -2)
    assert not refused.successful and "next_episode" in refused.reason


def test_sensor_faults_change_at_the_next_reset(start_node, client):
    """The study's runners switch the faults of a running simulator: from the next reset on,
    with the draws of a simulator started with them; an impossible pair is refused."""
    from tissue_contract.codecs import decode_observation
    from tissue_model.scenarios import get_scenario
    from tissue_sim.faults import SensorFaults
    from tissue_sim.world import SheetWorld

    start_node("tissue-sim", "--ros-args", "-p", "seed:=4")
    observations: list[PointCloud2] = []
    sub = client.node.create_subscription(PointCloud2, topics.OBSERVATION_TOPIC,
                                          observations.append, qos.reliable())
    client.spin_until(lambda: sub.get_publisher_count(), 20, "the simulator's observations")
    assert client.call(Trigger, topics.RESET_SERVICE).success  # episode 0, clean
    for name, value in (("outlier_share", 0.1), ("swap_share", 0.1), ("blind_probability", 0.0)):
        assert client.set_parameter("tissue_sim", name, value).successful
    refused = client.set_parameter("tissue_sim", "swap_share", 0.95)
    assert not refused.successful and "outlier_share + swap_share" in refused.reason
    assert client.call(Trigger, topics.RESET_SERVICE).success  # episode 1, faulty
    client.spin_until(lambda: len(observations) == 2, 20, "two observations")
    faulty = SensorFaults(outlier_share=0.1, swap_share=0.1)
    for index, msg, faults in ((0, observations[0], SensorFaults()), (1, observations[1], faulty)):
        world = SheetWorld(get_scenario("paper"), 4, first_episode=index, faults=faults)
        want = world.reset().observation
        got = decode_observation(msg).observation
        np.testing.assert_array_equal(got.indices, want.indices)
        np.testing.assert_array_equal(got.points, want.points)
