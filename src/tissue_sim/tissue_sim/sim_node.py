"""``tissue-sim``: the simulator node, a thin ROS shell around ``SheetWorld``.

Every parameter is read-only but these, which take effect at the next reset:
- ``pulls_per_episode``, set to the runner's ``steps`` before its first reset (so only the
  runner needs to know them);
- ``next_episode``, the index the next reset starts (once; it then reads -1 again). The runner
  rewinds the simulator with it after its unrecorded warm-up episode, so the recorded run starts
  at the episode the warm-up ran;
- the sensor faults ``outlier_share``, ``swap_share`` and ``blind_probability`` (the study's
  runners set them per condition, so clean and faulty conditions share one simulator). Their
  draws are keyed by seed, episode and step, so an episode's faults do not depend on when they
  were set.
"""
from __future__ import annotations

import dataclasses
from functools import partial

from geometry_msgs.msg import PolygonStamped
from nav_msgs.msg import Path
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import Header
from std_srvs.srv import Trigger

from tissue_contract import qos, ros_node, topics
from tissue_contract.codecs import (MessageError, ResetReply, decode_pull, encode_mesh,
                                    encode_observation, encode_reset_reply, encode_target,
                                    ns_to_stamp, stamp_to_ns)
from tissue_model.grasp import GRASP_TOLERANCE
from tissue_model.observation import NOISE_STD, NUM_OBSERVED
from tissue_model.physics import MAX_PULL_DISPLACEMENT
from tissue_model.scenarios import SCENARIOS, get_scenario
from .faults import SensorFaults
from .world import PullBudgetSpent, PullRejected, SheetWorld, Step

NODE_NAME = "tissue_sim"
PULLS_PER_EPISODE = "pulls_per_episode"
NEXT_EPISODE = "next_episode"
FAULT_PARAMETERS = tuple(f.name for f in dataclasses.fields(SensorFaults))
"""The parameters that may change at run time (the runner sets them), with ``PULLS_PER_EPISODE``."""


class SimNode(Node):
    """Publishes observations and the true mesh after each reset and applied pull, and announces
    an episode's final observation (the one after its last accepted pull) on
    ``/tissue/final_observation`` just before it."""

    def __init__(self) -> None:
        super().__init__(NODE_NAME)
        p = partial(ros_node.declare, self)
        scenario = get_scenario(p("scenario", "paper",
                                  "target placement: " + " | ".join(SCENARIOS)))
        pulls = p(PULLS_PER_EPISODE, 0,
                  "pulls accepted per episode, 0 = unlimited; later ones are ignored. The runner "
                  "sets it to its `steps`; a new value takes effect at the next reset",
                  read_only=False)
        _check_pulls_per_episode(pulls)
        self.world = SheetWorld(
            scenario,
            seed=p("seed", 0, "episode k is the same state for the same seed"),
            num_observed=p("num_observed", NUM_OBSERVED, "vertices observed per step"),
            noise_std=p("noise_std", NOISE_STD, "std of the Gaussian noise on observed coordinates"),
            pulls_per_episode=pulls,
            first_episode=p("first_episode", 0, "index of the episode the first reset starts"),
            grasp_tolerance=p("grasp_tolerance", GRASP_TOLERANCE,
                              "max distance from a grasp point to the nearest true vertex"),
            max_displacement=p("max_displacement", MAX_PULL_DISPLACEMENT,
                               "longest pull accepted"),
            faults=SensorFaults(
                outlier_share=p("outlier_share", 0.0, "share of points moved to uniform random "
                                "positions in the workspace (index kept; from the next reset)",
                                read_only=False),
                swap_share=p("swap_share", 0.0, "share of points carrying a random unobserved "
                             "vertex's index (position kept; from the next reset)",
                             read_only=False),
                blind_probability=p("blind_probability", 0.0,
                                    "probability that a step's observation has no points "
                                    "(from the next reset)", read_only=False)))
        self.frame_id = p("frame_id", topics.FRAME_ID, "frame of every published message")
        p(NEXT_EPISODE, -1, "if >= 0, the episode the next reset starts (once; then -1 again): "
                            "how the runner rewinds after its warm-up episode", read_only=False)
        self._next_pulls_per_episode = pulls
        self._next_faults = self.world.faults
        self._rewind_to: int | None = None
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self._obs_pub = self.create_publisher(PointCloud2, topics.OBSERVATION_TOPIC, qos.reliable())
        self._mesh_pub = self.create_publisher(PointCloud2, topics.MESH_TRUE_TOPIC, qos.reliable())
        self._executed_pub = self.create_publisher(Path, topics.PULL_EXECUTED_TOPIC, qos.reliable())
        self._final_pub = self.create_publisher(Header, topics.FINAL_OBSERVATION_TOPIC,
                                                qos.reliable())
        target_pub = self.create_publisher(PolygonStamped, topics.TARGET_TOPIC, qos.latched())
        self.create_subscription(Path, topics.PULL_COMMAND_TOPIC, self._on_pull, qos.reliable())
        reset = self.create_service(Trigger, topics.RESET_SERVICE, self._on_reset)
        self._latest_ns: int | None = None
        target_pub.publish(encode_target(scenario.target, self.get_clock().now().to_msg(),
                                         self.frame_id))
        faults = self.world.faults
        faulty = "" if faults.clean else (
            f", faults: outliers {faults.outlier_share:g}, swaps {faults.swap_share:g}, "
            f"blind {faults.blind_probability:g}")
        self.get_logger().info(f"scenario {scenario.name}, seed {self.world.seed}{faulty}; "
                               f"waiting for {reset.srv_name}")

    def _on_set_parameters(self, params: list[Parameter]) -> SetParametersResult:
        # Read-only parameters never get here; the types are checked by rclpy.
        faults = {param.name: float(param.value) for param in params
                  if param.name in FAULT_PARAMETERS}
        try:
            for param in params:
                if param.name == PULLS_PER_EPISODE:
                    _check_pulls_per_episode(param.value)
                elif param.name == NEXT_EPISODE:
                    _check_next_episode(param.value)
            next_faults = dataclasses.replace(self._next_faults, **faults)
        except ValueError as err:
            return SetParametersResult(successful=False, reason=str(err))
        if faults:
            self._next_faults = next_faults
            self.get_logger().info(", ".join(f"{k} = {v:g}" for k, v in faults.items())
                                   + " from the next reset")
        for param in params:
            if param.name == PULLS_PER_EPISODE:
                self._next_pulls_per_episode = int(param.value)
                self.get_logger().info(f"{PULLS_PER_EPISODE} = {param.value} from the next reset")
            elif param.name == NEXT_EPISODE and param.value >= 0:
                self._rewind_to = int(param.value)
                self.get_logger().info(f"the next reset starts episode {param.value}")
        return SetParametersResult(successful=True)

    def _publish(self, step: Step) -> None:
        now = self.get_clock().now().nanoseconds
        # Stamps identify steps, so they must be unique even if the clock has not moved.
        if self._latest_ns is not None and now <= self._latest_ns:
            now = self._latest_ns + 1
        self._latest_ns = now
        stamp = ns_to_stamp(now)
        if self.world.budget_spent():
            # Before the observation, so a planner knows not to plan on it: its pull never applies.
            self._final_pub.publish(Header(stamp=stamp, frame_id=self.frame_id))
        self._obs_pub.publish(encode_observation(step.observation, stamp, self.frame_id))
        self._mesh_pub.publish(encode_mesh(step.state, stamp, self.frame_id))

    def _on_reset(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        self.world.pulls_per_episode = self._next_pulls_per_episode
        self.world.faults = self._next_faults
        if self._rewind_to is not None:
            self.world.rewind(self._rewind_to)
            self._rewind_to = None
            self.set_parameters([Parameter(NEXT_EPISODE, value=-1)])  # used: reads -1 again
        step = self.world.reset()
        self._publish(step)
        assert self._latest_ns is not None
        response.success = True
        response.message = encode_reset_reply(ResetReply(
            episode=step.episode, stamp=self._latest_ns, seed=self.world.seed,
            scenario=self.world.scenario.name, pulls_per_episode=self.world.pulls_per_episode))
        return response

    def _on_pull(self, msg: Path) -> None:
        stamp = stamp_to_ns(msg.header.stamp)
        if stamp != self._latest_ns:
            self.get_logger().warning(f"dropping stale pull: stamp {stamp} is not the latest "
                                      f"observation's {self._latest_ns}")
            return
        try:
            grasp, release = decode_pull(msg)
            step = self.world.apply_pull(grasp, release)
        except PullBudgetSpent as err:
            # A planner that does not read /tissue/final_observation answers the episode's last
            # observation too; that pull is not applied.
            self.get_logger().debug(f"ignored pull: {err}")
            return
        except (MessageError, PullRejected) as err:
            # Commands are few and each rejection matters, so these are not rate-limited.
            self.get_logger().warning(f"rejected pull: {err}")
            return
        if step.missed_grasp:
            self.get_logger().warning(f"missed grasp, sheet unchanged: {step.missed_grasp}")
        # What a robot controller reports: the pull it executed (missed grasps too), stamped
        # with the observation it answered, before the observation it leads to.
        self._executed_pub.publish(msg)
        self._publish(step)


def _check_pulls_per_episode(value: object) -> None:
    if not isinstance(value, int) or value < 0:
        raise ValueError(f"{PULLS_PER_EPISODE} must be an integer >= 0 (0 = unlimited), "
                         f"got {value!r}")


def _check_next_episode(value: object) -> None:
    if not isinstance(value, int) or value < -1:
        raise ValueError(f"{NEXT_EPISODE} must be an episode index >= 0 (or -1: the next one), "
                         f"got {value!r}")


def main(args: list[str] | None = None) -> None:
    ros_node.spin_node(SimNode, args, name=NODE_NAME)


if __name__ == "__main__":
    main()
