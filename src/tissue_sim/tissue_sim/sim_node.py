"""``tissue-sim``: the simulator node, a thin ROS shell around ``SheetWorld``.

Every parameter is read-only but these, which take effect at the next reset:
- ``pulls_per_episode``, set to the runner's ``steps`` before its first reset (so only the
  runner needs to know them);
- ``next_episode``, the index the next reset starts (once; it then reads -1 again). The runner
  rewinds the simulator with it after its unrecorded warm-up episode, so the recorded run starts
  at the episode the warm-up ran;
- the sensor faults ``outlier_share``, ``swap_share`` and ``blind_probability`` (the study's
  runners set them per condition, so clean and faulty conditions share one simulator). Their
  draws are keyed by seed, episode, step and frame, so an episode's faults do not depend on when
  they were set;
- ``frames_per_step`` K, set to the runner's ``frames_per_step`` like ``pulls_per_episode``.

The simulator as a camera. Before each episode's first frame it publishes ``tissue/reset_belief``
(the estimator's filter returns to the scenario prior). After a reset or a pull it publishes K
frames of the same true state (observation and true mesh, each with its own stamp; a fresh
vertex draw and noise per frame, seeded by seed, episode, step and frame, frame 0 drawing what a
single frame always drew), then ``tissue/plan_request`` for the K-th, unless the episode has had
its pulls (its final observation: no plan is asked for). In this lockstep, frames go out at most
``pacing.FRAMES_IN_FLIGHT`` ahead of their estimates (``tissue/mesh_estimate``; at most
``frame_timeout`` s without one), so no frame overflows the estimator's queue and every frame
is estimated; it executes only a pull for the frame it asked a plan on. With ``frame_rate`` > 0
it is free-running instead: it publishes the current state at that rate whatever the loop does,
asks for a plan on the K-th frame after each reset or pull, and executes any pull for a frame of
the current state as it comes (for live use and tests; the study stays in lockstep, which is
deterministic).
"""
from __future__ import annotations

import dataclasses
import time
from functools import partial

from builtin_interfaces.msg import Time
from geometry_msgs.msg import PolygonStamped
from nav_msgs.msg import Path
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import Header
from std_srvs.srv import Trigger

from tissue_contract import qos, topics
from tissue_contract.runtime import ros_node
from tissue_contract.runtime.discovery import MatchedPublisher
from tissue_contract.codecs import (MessageError, ResetReply, decode_pull, encode_mesh,
                                    encode_observation, encode_reset_reply, encode_target,
                                    ns_to_stamp, stamp_to_ns)
from .faults import FAULT_PARAMETERS
from .pacing import FrameClock, header_stamp
from .world import PullRejected, Step
from .world_params import (FRAMES_PER_STEP, PULLS_PER_EPISODE, check_frames_per_step,
                           check_pulls_per_episode, declare_frames_per_step, declare_world)

NODE_NAME = "tissue_sim"
NEXT_EPISODE = "next_episode"


class SimNode(Node):
    """Publishes K frames (observation and true mesh) after each reset and applied pull, and a
    plan request for the K-th unless the episode has had its pulls (module docstring)."""

    def __init__(self) -> None:
        super().__init__(NODE_NAME)
        p = partial(ros_node.declare, self)
        self.world = declare_world(p)
        pulls = self.world.pulls_per_episode
        frames = declare_frames_per_step(p)
        self.frame_rate = p("frame_rate", 0.0, "Hz: publish the current state at this rate, "
                            "free-running (0: lockstep, paced by the estimates)")
        if not self.frame_rate >= 0.0:
            raise ValueError(f"frame_rate must be >= 0 Hz (0: lockstep), got {self.frame_rate}")
        self.frame_timeout = p("frame_timeout", 1.0, "lockstep: seconds to wait for a frame's "
                               "estimate before the next frame is published anyway")
        if not self.frame_timeout > 0.0:
            raise ValueError(f"frame_timeout must be > 0 s, got {self.frame_timeout}")
        self.frame_id = p("frame_id", topics.FRAME_ID, "frame of every published message")
        p(NEXT_EPISODE, -1, "if >= 0, the episode the next reset starts (once; then -1 again): "
                            "how the runner rewinds after its warm-up episode", read_only=False)
        self._next_pulls_per_episode = pulls
        self._next_frames = self.frames_per_step = frames
        self._next_faults = self.world.faults
        self._rewind_to: int | None = None
        self.add_on_set_parameters_callback(self._on_set_parameters)
        # Each waits for the readers the graph shows to match it (discovery.MatchedPublisher).
        pub = partial(MatchedPublisher, self)
        self._obs_pub = pub(PointCloud2, topics.OBSERVATION_TOPIC, qos.reliable())
        self._mesh_pub = pub(PointCloud2, topics.MESH_TRUE_TOPIC, qos.reliable())
        self._executed_pub = pub(Path, topics.PULL_EXECUTED_TOPIC, qos.reliable())
        self._reset_belief_pub = pub(Header, topics.RESET_BELIEF_TOPIC, qos.reliable())
        self._request_pub = pub(Header, topics.PLAN_REQUEST_TOPIC, qos.reliable())
        self._frames = FrameClock()
        self._estimates_sub = None  # lockstep with K > 1: paced by the estimates
        if self.frame_rate > 0:
            self.create_timer(1.0 / self.frame_rate, self._free_running_frame)
        else:
            self.create_timer(min(0.05, self.frame_timeout / 4), self._check_frame_timeout)
        target_pub = self.create_publisher(PolygonStamped, topics.TARGET_TOPIC, qos.latched())
        self.create_subscription(Path, topics.PULL_COMMAND_TOPIC, self._on_pull, qos.reliable())
        reset = self.create_service(Trigger, topics.RESET_SERVICE, self._on_reset)
        self._latest_ns: int | None = None
        self._episode_first: int | None = None
        """The stamp of the current episode's first frame."""
        target_pub.publish(encode_target(self.world.scenario.target, self.get_clock().now().to_msg(),
                                         self.frame_id))
        faults = self.world.faults
        faulty = "" if faults.clean else (
            f", faults: outliers {faults.outlier_share:g}, swaps {faults.swap_share:g}, "
            f"blind {faults.blind_probability:g}")
        self.get_logger().info(f"scenario {self.world.scenario.name}, seed {self.world.seed}{faulty}; "
                               f"waiting for {reset.srv_name}")

    def _on_set_parameters(self, params: list[Parameter]) -> SetParametersResult:
        # Read-only parameters never get here; the types are checked by rclpy.
        faults = {param.name: float(param.value) for param in params
                  if param.name in FAULT_PARAMETERS}
        try:
            for param in params:
                if param.name == PULLS_PER_EPISODE:
                    check_pulls_per_episode(param.value)
                elif param.name == FRAMES_PER_STEP:
                    check_frames_per_step(param.value)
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
            elif param.name == FRAMES_PER_STEP:
                self._next_frames = int(param.value)
                self.get_logger().info(f"{FRAMES_PER_STEP} = {param.value} from the next reset")
            elif param.name == NEXT_EPISODE and param.value >= 0:
                self._rewind_to = int(param.value)
                self.get_logger().info(f"the next reset starts episode {param.value}")
        return SetParametersResult(successful=True)

    def _stamp(self) -> Time:
        now = self.get_clock().now().nanoseconds
        # Stamps identify frames, so they must be unique even if the clock has not moved.
        if self._latest_ns is not None and now <= self._latest_ns:
            now = self._latest_ns + 1
        self._latest_ns = now
        return ns_to_stamp(now)

    def _publish(self, step: Step) -> None:
        """One frame: the observation and the true mesh, with a stamp of its own."""
        stamp = self._stamp()
        self._obs_pub.publish(encode_observation(step.observation, stamp, self.frame_id))
        self._mesh_pub.publish(encode_mesh(step.state, stamp, self.frame_id))
        assert self._latest_ns is not None
        self._frames.published(self._latest_ns, time.monotonic())
        if self._frames.count == self.frames_per_step:
            self._request_plan()

    def _request_plan(self) -> None:
        """Ask for a plan on the latest frame, unless no pull answering it would apply."""
        if self.world.budget_spent():
            return  # the episode's final observation
        assert self._latest_ns is not None
        self._frames.requested = self._latest_ns
        self._request_pub.publish(Header(stamp=ns_to_stamp(self._latest_ns),
                                         frame_id=self.frame_id))

    def _start_state(self, step: Step) -> None:
        """A new state (a reset or a pull): its first frame now, the others as they are due."""
        self._frames.new_state()
        self._publish(step)
        if self.frames_per_step > 1 and not self.frame_rate:
            if self._estimates_sub is None:
                self._estimates_sub = self.create_subscription(
                    PointCloud2, topics.MESH_ESTIMATE_TOPIC, self._on_estimate, qos.reliable(),
                    raw=True)
            self._publish_due_frames()
        elif self._estimates_sub is not None:  # one frame again: no estimate need come here
            self.destroy_subscription(self._estimates_sub)
            self._estimates_sub = None

    def _next_frame(self) -> None:
        self._publish(self.world.frame(self._frames.count))

    def _on_estimate(self, data: bytes) -> None:
        # Lockstep pacing reads only the estimate's stamp, from its CDR bytes.
        stamp = None if self.frame_rate else header_stamp(data)
        if stamp is not None and self._frames.estimated(stamp):
            self._publish_due_frames()

    def _publish_due_frames(self) -> None:
        while self._frames.due(self.frames_per_step):
            self._next_frame()

    def _check_frame_timeout(self) -> None:
        if self._frames.stalled(self.frames_per_step, self.frame_timeout, time.monotonic()):
            self.get_logger().warning(f"no estimate of frame {self._frames.count - 1} within "
                                      f"{self.frame_timeout:g} s; publishing the next anyway")
            self._frames.give_up()
            self._publish_due_frames()

    def _free_running_frame(self) -> None:
        if self.world.started:
            self._next_frame()

    def _on_reset(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        self.world.pulls_per_episode = self._next_pulls_per_episode
        self.frames_per_step = self._next_frames
        self.world.faults = self._next_faults
        if self._rewind_to is not None:
            self.world.rewind(self._rewind_to)
            self._rewind_to = None
            self.set_parameters([Parameter(NEXT_EPISODE, value=-1)])  # used: reads -1 again
        # Before the episode's first frame (and before drawing it, so it is well on its way):
        # the estimator's belief starts from the scenario prior again.
        self._reset_belief_pub.publish(Header(stamp=self._stamp(), frame_id=self.frame_id))
        step = self.world.reset()
        self._start_state(step)
        first = self._frames.first
        assert first is not None
        self._episode_first = first
        response.success = True
        response.message = encode_reset_reply(ResetReply(
            episode=step.episode, stamp=first, seed=self.world.seed,
            scenario=self.world.scenario.name, pulls_per_episode=self.world.pulls_per_episode,
            frames_per_step=self.frames_per_step))
        return response

    def _on_pull(self, msg: Path) -> None:
        stamp = stamp_to_ns(msg.header.stamp)
        if not self._frames.holds(stamp):
            if self._episode_first is not None and stamp < self._episode_first:
                # A reset came while it was on its way: the runner gave up on that step (as
                # its warm-up does on a first message lost to discovery) and said so.
                self.get_logger().info(f"dropping a pull for frame {stamp} of an episode before "
                                       f"the last reset (which started at {self._episode_first})")
                return
            self.get_logger().warning(f"dropping stale pull: stamp {stamp} is no frame of the "
                                      f"current state (latest {self._latest_ns})")
            return
        if self.world.budget_spent():
            # A planner asked for no plan (or planning on every estimate) answers the episode's
            # last observation too; that pull is not applied.
            self.get_logger().debug(f"ignored pull for stamp {stamp}: the episode had its "
                                    f"{self.world.pulls_per_episode} pull(s)")
            return
        if not self.frame_rate and stamp != self._frames.requested:
            self.get_logger().warning(
                f"dropping pull for frame {stamp}: the plan was asked on frame "
                f"{self._frames.requested}")
            return
        try:
            grasp, release = decode_pull(msg)
            step = self.world.apply_pull(grasp, release)
        except (MessageError, PullRejected) as err:
            # Commands are few and each rejection matters, so these are not rate-limited.
            self.get_logger().warning(f"rejected pull: {err}")
            return
        if step.missed_grasp:
            self.get_logger().warning(f"missed grasp, sheet unchanged: {step.missed_grasp}")
        # What a robot controller reports: the pull it executed (missed grasps too), stamped
        # with the frame it answered, before the frames it leads to.
        self._executed_pub.publish(msg)
        self._start_state(step)


def _check_next_episode(value: object) -> None:
    if not isinstance(value, int) or value < -1:
        raise ValueError(f"{NEXT_EPISODE} must be an episode index >= 0 (or -1: the next one), "
                         f"got {value!r}")


def main(args: list[str] | None = None) -> None:
    ros_node.spin_node(SimNode, args, name=NODE_NAME)


if __name__ == "__main__":
    main()
