"""``tissue-gym-planner``: a planner node that plans with a ``SheetEnv`` policy, a thin ROS
shell around ``policies.HeuristicPolicy`` or ``learned.LearnedPolicy``.

It speaks the planner's contract (docs/interfaces.md), so the study runs it as an outside
planner (``tissue-experiment --planner-command "tissue-gym-planner --ros-args -p
policy:=learned" --planner-name learned``): subscribes ``tissue/target`` (latched),
``tissue/mesh_estimate``, ``tissue/plan_request`` and ``tissue/observation``, and answers
each plan request (``tissue_planner.requests.PlanRequests``, as the built-in node does) with one
``tissue/pull_command`` stamped with the estimate it answers.

- ``policy:=heuristic``: ``heuristic_pull`` on the observed points of the frame the estimate
  was made from (the observation of the same stamp; if it never came, the estimate's mesh, with
  a rate-limited warning);
- ``policy:=learned``: the shipped network (or ``policy_file``) on the estimate's mean.

Bad parameters (an unknown policy, a missing or corrupt policy file) are one FATAL line and
exit 1; a malformed message is dropped with a rate-limited warning.
"""
from __future__ import annotations

import time
from collections import OrderedDict
from functools import partial

import numpy as np
from geometry_msgs.msg import PolygonStamped
from nav_msgs.msg import Path
from rclpy.node import Node
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import Header

from tissue_contract import qos, topics
from tissue_contract.runtime import ros_node
from tissue_contract.codecs import (MessageError, decode_mesh, decode_observation, decode_target,
                                    encode_pull, stamp_to_ns)
from tissue_contract.observation import Observation
from tissue_contract.target import Target
from tissue_contract.runtime.throttle import ThrottledWarnings
from tissue_model.physics import MAX_PULL_DISPLACEMENT
from tissue_planner.requests import PlanRequests

from .learned import POLICY_FILE, LearnedPolicy
from .policies import heuristic_pull

NODE_NAME = "tissue_gym_planner"
POLICIES = ("heuristic", "learned")
OBSERVATION_HISTORY = 64
"""Observations kept by stamp for the heuristic to find the frame of an estimate."""


class PolicyPlannerNode(Node):
    """Answers plan requests with a policy's pull."""

    def __init__(self) -> None:
        super().__init__(NODE_NAME)
        p = partial(ros_node.declare, self)
        self.policy_name = p("policy", POLICIES[0], "which policy plans: " + " | ".join(POLICIES))
        if self.policy_name not in POLICIES:
            raise ValueError(f"policy must be one of {', '.join(POLICIES)}, "
                             f"got {self.policy_name!r}")
        self.policy_file = p("policy_file", str(POLICY_FILE), "learned: the policy's file")
        self.length = p("pull_length", MAX_PULL_DISPLACEMENT, "heuristic: the pull's length")
        if not 0.0 < self.length <= MAX_PULL_DISPLACEMENT:
            raise ValueError(f"pull_length must be in (0, {MAX_PULL_DISPLACEMENT}], "
                             f"got {self.length}")
        self.frame_id = p("frame_id", topics.FRAME_ID, "frame of the published pull commands")
        if self.policy_name == "learned":  # the file is checked at start-up: FATAL if bad
            LearnedPolicy(Target(0.0, 1.0, 0.0, 1.0), self.policy_file)
        self._requests: PlanRequests[PointCloud2] = PlanRequests()
        self._observations: OrderedDict[int, Observation] = OrderedDict()
        self.target: Target | None = None
        self.learned: LearnedPolicy | None = None
        self._warnings = ThrottledWarnings(self.get_logger().warning)
        self._pull_pub = self.create_publisher(Path, topics.PULL_COMMAND_TOPIC, qos.reliable())
        self.create_subscription(PolygonStamped, topics.TARGET_TOPIC, self._on_target,
                                 qos.latched())
        self.create_subscription(PointCloud2, topics.OBSERVATION_TOPIC, self._on_observation,
                                 qos.reliable())
        self.create_subscription(PointCloud2, topics.MESH_ESTIMATE_TOPIC, self._on_estimate,
                                 qos.reliable())
        self.create_subscription(Header, topics.PLAN_REQUEST_TOPIC, self._on_request,
                                 qos.reliable())
        self.create_timer(0.1, self._expire_requests)
        self.get_logger().info(f"policy {self.policy_name}; waiting for {topics.TARGET_TOPIC}")

    def _on_target(self, msg: PolygonStamped) -> None:
        try:
            target = decode_target(msg)
        except MessageError as err:
            self._warnings.warn(f"dropping target: {err}")
            return
        if target != self.target:
            self.target = target
            if self.policy_name == "learned":
                self.learned = LearnedPolicy(target, self.policy_file)

    def _on_observation(self, msg: PointCloud2) -> None:
        try:
            observation = decode_observation(msg).observation
        except MessageError as err:
            self._warnings.warn(f"dropping observation: {err}")
            return
        self._observations[stamp_to_ns(msg.header.stamp)] = observation
        while len(self._observations) > OBSERVATION_HISTORY:
            self._observations.popitem(last=False)

    def _on_estimate(self, msg: PointCloud2) -> None:
        for due in self._requests.estimate(stamp_to_ns(msg.header.stamp), msg, time.monotonic()):
            self._plan(due.estimate)

    def _on_request(self, msg: Header) -> None:
        due, warning = self._requests.request(stamp_to_ns(msg.stamp), time.monotonic())
        if warning is not None:
            self._warnings.warn(warning)
        for item in due:
            self._plan(item.estimate)

    def _expire_requests(self) -> None:
        for warning in self._requests.expire(time.monotonic()):
            self._warnings.warn(warning)

    def _plan(self, msg: PointCloud2) -> None:
        if self.target is None:
            self._warnings.warn(f"no target yet on {topics.TARGET_TOPIC}: dropping estimate")
            return
        try:
            mesh = decode_mesh(msg)
        except MessageError as err:
            self._warnings.warn(f"dropping estimate: {err}")
            return
        if self.learned is not None:
            action = self.learned({"mean": mesh})
            grasp, displacement = action[:2], action[2:]
        else:
            seen = self._observations.get(stamp_to_ns(msg.header.stamp))
            if seen is None:
                self._warnings.warn("no observation of the estimate's stamp: the heuristic "
                                    "grasps the estimated vertex nearest the target")
                points = mesh.reshape(-1, 2)
            else:
                points = seen.points
            grasp, displacement = heuristic_pull(points, self.target, self.length)
        # The world refuses pulls longer than its maximum: a few ulp under it.
        length = float(np.hypot(*displacement))
        if length > MAX_PULL_DISPLACEMENT * (1 - 1e-9):
            displacement = displacement * (MAX_PULL_DISPLACEMENT * (1 - 1e-9) / length)
        self._pull_pub.publish(encode_pull(grasp, grasp + displacement, msg.header.stamp,
                                           self.frame_id))


def main(args: list[str] | None = None) -> None:
    ros_node.spin_node(PolicyPlannerNode, args, name=NODE_NAME)


if __name__ == "__main__":
    main()
