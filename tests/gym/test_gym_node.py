"""tissue-gym-planner as a process over DDS: a policy as a planner node. The heuristic answers a
plan request with the pull ``heuristic_pull`` makes of the observation of the estimate's stamp,
the learned policy with ``LearnedPolicy``'s on the estimate's mean; bad parameters are one FATAL
line and exit 1."""
from __future__ import annotations

import numpy as np
import pytest
from geometry_msgs.msg import PolygonStamped
from nav_msgs.msg import Path
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import Header

from tissue_contract import qos, topics
from tissue_contract.codecs import decode_pull, encode_mesh, encode_observation, encode_target, ns_to_stamp
from tissue_gym.learned import LearnedPolicy
from tissue_gym.policies import heuristic_pull
from tissue_model.observation import observe
from tissue_model.scenarios import get_scenario, make_episode


pytestmark = pytest.mark.graph
"""Starts node processes or studies: the graph tier (tests/conftest.py)."""


@pytest.mark.parametrize("policy", ["heuristic", "learned"])
def test_the_policy_node_answers_plan_requests(start_node, client, policy):
    node = client.node
    pulls: list[Path] = []
    node.create_subscription(Path, topics.PULL_COMMAND_TOPIC, pulls.append, qos.reliable())
    targets = node.create_publisher(PolygonStamped, topics.TARGET_TOPIC, qos.latched())
    observations = node.create_publisher(PointCloud2, topics.OBSERVATION_TOPIC, qos.reliable())
    estimates = node.create_publisher(PointCloud2, topics.MESH_ESTIMATE_TOPIC, qos.reliable())
    requests = node.create_publisher(Header, topics.PLAN_REQUEST_TOPIC, qos.reliable())
    planner = start_node("tissue-gym-planner", "--ros-args", "-p", f"policy:={policy}")
    client.spin_until(lambda: all(p.get_subscription_count() for p in
                                  (targets, observations, estimates, requests)), 30,
                      "the policy node's subscriptions")
    scenario = get_scenario("paper")
    targets.publish(encode_target(scenario.target, ns_to_stamp(1), "tissue"))
    state = make_episode(scenario, 0, 4).state
    seen = observe(state, np.random.default_rng(0))
    mesh = (state + 0.01).astype(np.float32)  # an estimate that is not the observation
    stamp = ns_to_stamp(7)
    client.spin_for(0.5)
    observations.publish(encode_observation(seen, stamp, "tissue"))
    client.spin_for(0.3)
    estimates.publish(encode_mesh(mesh, stamp, "tissue"))
    client.spin_for(0.3)
    assert not pulls  # an estimate alone is no request
    requests.publish(Header(stamp=stamp, frame_id="tissue"))
    client.spin_until(lambda: pulls, 20, "a pull command")
    grasp, release = decode_pull(pulls[0])
    if policy == "heuristic":
        want_grasp, displacement = heuristic_pull(seen.points, scenario.target)
    else:
        action = LearnedPolicy(scenario.target)({"mean": mesh})
        want_grasp, displacement = action[:2], action[2:]
    assert np.allclose(grasp, want_grasp, atol=1e-6)
    assert np.allclose(release - grasp, displacement, atol=1e-6)
    assert np.hypot(*(release - grasp)) <= 0.30
    assert planner.alive() and len(pulls) == 1


@pytest.mark.parametrize("args, words", [(["-p", "policy:=ppo"], "policy must be one of"),
                                         (["-p", "policy:=learned", "-p",
                                           "policy_file:=/nonexistent.safetensors"],
                                          "no policy file")])
def test_bad_parameters_are_one_fatal_line(start_node, args, words):
    node = start_node("tissue-gym-planner", "--ros-args", *args)
    assert node.proc.wait(timeout=120) == 1
    log = node.log()
    assert "FATAL" in log and words in log and "Traceback" not in log
