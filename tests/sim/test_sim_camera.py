"""The simulator as a camera (issue 22), over DDS: lockstep frames paced by the estimates and a
plan request per state, and free-running frames at ``frame_rate`` with pulls executed as they
come for any frame of the current state."""
from __future__ import annotations

import numpy as np
from nav_msgs.msg import Path
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import Header
from std_srvs.srv import Trigger

from tissue_contract import qos, topics
from tissue_contract.codecs import (decode_mesh, decode_observation, decode_reset_reply,
                                    encode_mesh, encode_pull, stamp_to_ns)


def _endpoints(client, start_node, *args):
    sim = start_node("tissue-sim", "--ros-args", "-p", "seed:=2", *args)
    node = client.node
    got = {"obs": [], "true": [], "requests": [], "resets": [], "executed": []}
    subs = [node.create_subscription(PointCloud2, topics.OBSERVATION_TOPIC, got["obs"].append,
                                     qos.reliable()),
            node.create_subscription(PointCloud2, topics.MESH_TRUE_TOPIC, got["true"].append,
                                     qos.reliable()),
            node.create_subscription(Header, topics.PLAN_REQUEST_TOPIC, got["requests"].append,
                                     qos.reliable()),
            node.create_subscription(Header, topics.RESET_BELIEF_TOPIC, got["resets"].append,
                                     qos.reliable()),
            node.create_subscription(Path, topics.PULL_EXECUTED_TOPIC, got["executed"].append,
                                     qos.reliable())]
    pulls = node.create_publisher(Path, topics.PULL_COMMAND_TOPIC, qos.reliable())
    estimates = node.create_publisher(PointCloud2, topics.MESH_ESTIMATE_TOPIC, qos.reliable())
    client.spin_until(lambda: all(s.get_publisher_count() for s in subs)
                      and pulls.get_subscription_count(), 20, "the simulator's endpoints")
    client.spin_for(0.5)
    return sim, got, pulls, estimates


def test_lockstep_frames_wait_for_their_estimates_and_one_plan_is_asked(start_node, client):
    sim, got, pulls, estimates = _endpoints(client, start_node, "-p", "frames_per_step:=5",
                                            "-p", "frame_timeout:=30.0")
    reply = decode_reset_reply(client.call(Trigger, topics.RESET_SERVICE).message)
    assert reply.frames_per_step == 5
    client.spin_until(lambda: len(got["true"]) >= 3, 10, "the first frames")
    client.spin_for(0.5)
    assert len(got["true"]) == 3 and not got["requests"]  # 3 ahead of the estimates, no more
    assert len(got["resets"]) == 1 and stamp_to_ns(got["resets"][0].stamp) < reply.stamp
    # The simulator reads the estimates from its first state of several frames on.
    client.spin_until(lambda: estimates.get_subscription_count() >= 1, 10, "its estimate reader")
    # Answer each frame as an estimator would; the rest follow, then the plan request.
    for answered in range(5):
        client.spin_until(lambda n=answered: len(got["true"]) > n, 10, "the next frame")
        msg = got["true"][answered]
        estimates.publish(encode_mesh(decode_mesh(msg), msg.header.stamp, "tissue"))
    client.spin_until(lambda: got["requests"], 10, "the plan request")
    stamps = [stamp_to_ns(m.header.stamp) for m in got["obs"]]
    assert len(stamps) == 5 and stamps == sorted(set(stamps)) and stamps[0] == reply.stamp
    assert stamp_to_ns(got["requests"][0].stamp) == stamps[-1]
    states = [decode_mesh(m) for m in got["true"]]
    assert all(np.array_equal(s, states[0]) for s in states)  # one state, five fresh draws
    draws = [decode_observation(m).observation.indices for m in got["obs"]]
    assert not np.array_equal(draws[0], draws[1])
    # A pull for another frame than the one asked on is dropped; the asked one is executed.
    grasp = states[0][20, 15].astype(np.float64)
    pulls.publish(encode_pull(grasp, grasp + [0.0, 0.1], got["obs"][1].header.stamp, "tissue"))
    client.spin_until(lambda: "the plan was asked on frame" in sim.log(), 10, "the warning")
    assert not got["executed"]
    pulls.publish(encode_pull(grasp, grasp + [0.0, 0.1], got["requests"][0].stamp, "tissue"))
    client.spin_until(lambda: got["executed"] and len(got["true"]) > 5, 10, "the pull's frames")
    assert sim.alive()


def test_a_free_running_camera_publishes_at_its_rate_and_executes_pulls_as_they_come(
        start_node, client):
    sim, got, pulls, _ = _endpoints(client, start_node, "-p", "frame_rate:=20.0",
                                    "-p", "frames_per_step:=3")
    client.spin_for(0.5)
    assert not got["obs"]  # nothing to show before the first reset
    client.call(Trigger, topics.RESET_SERVICE)
    client.spin_for(1.0)
    count = len(got["obs"])
    assert 12 <= count <= 30, count  # about 20 Hz, whatever the loop does
    assert len(got["requests"]) == 1  # a plan asked on the third frame
    assert stamp_to_ns(got["requests"][0].stamp) == stamp_to_ns(got["obs"][2].header.stamp)
    # A pull for any frame of the current state is executed as it comes.
    state = decode_mesh(got["true"][0])
    grasp = state[20, 15].astype(np.float64)
    pulls.publish(encode_pull(grasp, grasp + [0.0, 0.1], got["obs"][-2].header.stamp, "tissue"))
    client.spin_until(lambda: got["executed"], 10, "the executed pull")
    client.spin_for(0.5)
    assert not np.array_equal(decode_mesh(got["true"][-1]), state)
    assert len(got["requests"]) == 2 and sim.alive()
