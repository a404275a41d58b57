"""``tissue-runner``: drives episodes through the graph, records every topic, writes metrics.

A thin node around plain pieces: ``recorder.BagRecorder`` (every message, as the CDR bytes that
arrived, into one rosbag2 bag, MCAP storage, at ``<output>/bag``, under the resolved topic
names), ``steplog.StepLog`` (the messages by stamp), ``episode.EpisodeMachine`` (one episode),
``loop.run_episodes`` (failure policy, ``<output>/metrics.json`` after every episode, progress
bar) and ``remote_params.RemoteParameters`` (the other nodes' parameters). Before the first
reset it sets the simulator's ``pulls_per_episode`` to its own ``steps``, so only the runner
needs to know them. The bag is closed on normal exit, Ctrl-C and SIGTERM.
"""
from __future__ import annotations

import time
from collections.abc import Callable
from datetime import datetime
from functools import partial
from pathlib import Path

import rclpy
from geometry_msgs.msg import PolygonStamped
from nav_msgs.msg import Path as PathMsg
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import PointCloud2
from std_srvs.srv import Trigger
from visualization_msgs.msg import MarkerArray

from tissue_sim import interfaces as ifc
from tissue_sim.codecs import MessageError, ns_to_stamp
from tissue_sim.throttle import ThrottledWarnings

from .episode import EpisodeMachine, Expected, GraphConflict, Silence
from .loop import ON_FAILURE, FailurePolicy, exit_status, run_episodes
from .markers import step_markers
from .metrics import RunInfo
from .recorder import BagRecorder
from .remote_params import RemoteParameters
from .steplog import StepLog

NODE_NAME = "tissue_runner"

RECORDED = {
    ifc.OBSERVATION_TOPIC: (PointCloud2, ifc.RELIABLE),
    ifc.MESH_TRUE_TOPIC: (PointCloud2, ifc.RELIABLE),
    ifc.MESH_ESTIMATE_TOPIC: (PointCloud2, ifc.RELIABLE),
    ifc.PULL_COMMAND_TOPIC: (PathMsg, ifc.RELIABLE),
    ifc.PULL_EXECUTED_TOPIC: (PathMsg, ifc.RELIABLE),
    ifc.TARGET_TOPIC: (PolygonStamped, ifc.LATCHED),
    ifc.MARKERS_TOPIC: (MarkerArray, ifc.RELIABLE),
}
"""Every topic of the loop (contract names) with its message type and QoS."""

SIM_PULLS_PARAMETER = "pulls_per_episode"
"""The simulator parameter the runner sets to its ``steps``."""


def _type_name(cls: type) -> str:
    module = cls.__module__.split(".")[0]
    return f"{module}/msg/{cls.__name__}"


class RunnerNode(Node):
    """Subscribes to (and records) every topic of the loop; ``run`` drives the episodes."""

    def __init__(self) -> None:
        super().__init__(NODE_NAME)
        p = partial(ifc.declare, self)
        self.episodes = p("episodes", 200, "number of episodes to run")
        self.steps = p("steps", 1, "pulls per episode; the runner sets the simulator's "
                                   "pulls_per_episode to it")
        self.seed = p("seed", 0, "seed the simulator runs with (checked against its reset reply)")
        self.scenario = p("scenario", "paper", "scenario the simulator runs (checked)")
        stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
        self.output = Path(p("output", f"bags/run-{stamp}", "run folder: bag/ and metrics.json"))
        self.step_timeout = p("step_timeout", 10.0, "seconds a step may take before it fails")
        self.policy = FailurePolicy(
            on_failure=p("on_failure", "continue",
                         "after a failed episode: " + " | ".join(ON_FAILURE)),
            max_consecutive_failures=p("max_consecutive_failures", 3,
                                       "stop after this many failed episodes in a row, 0 = never"))
        self.final_grace = p("final_grace", 1.0,
                             "seconds to wait for the estimate and (ignored) pull of an episode's "
                             "last observation, so the bag holds them")
        self.simulator_node = p("simulator_node", "tissue_sim",
                                "node whose pulls_per_episode the runner sets (relative names "
                                "are in the runner's namespace)")
        self.estimator_node = p("estimator_node", "tissue_estimator",
                                "node whose `method` is recorded")
        self.planner_node = p("planner_node", "tissue_planner",
                              "node whose `num_candidates` is recorded")
        self.method = p("method", "", "estimator method label, if the estimator node cannot be asked")
        self.num_candidates = p("num_candidates", 0,
                                "candidate count label, if the planner cannot be asked")
        self.progress = p("progress", True, "show a progress bar")
        self.startup_timeout = p("startup_timeout", 30.0,
                                 "seconds to wait for the other nodes before the first episode")
        if self.steps < 1 or self.episodes < 0:
            raise ValueError(f"need steps >= 1 and episodes >= 0, got steps={self.steps}, "
                             f"episodes={self.episodes}")

        self.steplog = StepLog()
        self._started = time.monotonic()
        self._warnings = ThrottledWarnings(self.get_logger().warning)
        self._subs = {topic: self.create_subscription(cls, topic, self._receiver(topic, cls), qos,
                                                      raw=True)
                      for topic, (cls, qos) in RECORDED.items()}
        # Bags and messages name topics as they resolve here (e.g. /left_arm/tissue/mesh_true).
        self._resolved = {topic: sub.topic_name for topic, sub in self._subs.items()}
        self.recorder = BagRecorder(self.output / "bag",
                                    {self._resolved[t]: _type_name(c)
                                     for t, (c, _) in RECORDED.items()})
        self.metrics_path = self.output / "metrics.json"
        self._reset = self.create_client(Trigger, ifc.RESET_SERVICE)
        # When each topic was last heard, and the names they resolve to here.
        self._silence = Silence(self._started, {**self._resolved,
                                                ifc.RESET_SERVICE: self._reset.srv_name})
        self._markers = self.create_publisher(MarkerArray, ifc.MARKERS_TOPIC, ifc.RELIABLE)
        self._executor = SingleThreadedExecutor(context=self.context)
        self._executor.add_node(self)
        self.remote = RemoteParameters(self, self._spin_until)

    # --- receiving -------------------------------------------------------------------------
    def _receiver(self, topic: str, cls: type) -> Callable[[bytes], None]:
        def on_message(data: bytes) -> None:
            self.recorder.write(self._resolved[topic], self.get_clock().now().nanoseconds, data)
            self._silence.heard(topic, time.monotonic())
            if topic == ifc.MARKERS_TOPIC:
                return  # our own
            try:
                self.steplog.add(topic, deserialize_message(data, cls))
            except MessageError as err:
                self._warnings.warn(f"{self._resolved[topic]}: unusable message recorded: {err}")
        return on_message

    # --- waiting ---------------------------------------------------------------------------
    def _spin_until(self, done: Callable[[], bool], timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while not done():
            if not rclpy.ok(context=self.context):
                raise ifc.Interrupted()
            if time.monotonic() >= deadline:
                return False
            self._executor.spin_once(timeout_sec=0.005)
        return True

    def _wait_for_graph(self, timeout: float) -> None:
        """Wait until every node's publisher has matched this runner, so the first reset's
        messages are not published before anyone listens (DDS discovery takes a moment)."""
        needed = (ifc.OBSERVATION_TOPIC, ifc.MESH_TRUE_TOPIC, ifc.MESH_ESTIMATE_TOPIC,
                  ifc.PULL_COMMAND_TOPIC)

        # Readers besides this runner's: the estimator's observations, the planner's estimates,
        # the simulator's pulls. Seeing them in the graph means discovery reached them too.
        readers = (ifc.OBSERVATION_TOPIC, ifc.MESH_ESTIMATE_TOPIC, ifc.PULL_COMMAND_TOPIC)

        def missing() -> list[str]:
            return ([f"a publisher on {self._resolved[t]}" for t in needed
                     if self._subs[t].get_publisher_count() == 0]
                    + [f"a reader of {self._resolved[t]}" for t in readers
                       if self.count_subscribers(self._resolved[t]) < 2])

        if not self._spin_until(lambda: not missing(), timeout):
            self.get_logger().warning(f"starting without {', '.join(missing())}")
            return
        # The other nodes match each other at about the same time; give those pairs a moment.
        self._spin_until(lambda: False, 1.0)

    def _check_alone(self) -> None:
        """``GraphConflict`` if a second simulator or runner shares this namespace and domain:
        their messages would be indistinguishable from this graph's."""
        for topic, who in ((ifc.MESH_TRUE_TOPIC, "simulators"), (ifc.MARKERS_TOPIC, "runners")):
            count = self._subs[topic].get_publisher_count()
            if count > 1:
                raise GraphConflict(
                    f"{count} {who} publish on {self._resolved[topic]}: another graph shares "
                    "this namespace and domain; give each graph its own namespace "
                    "(-r __ns:=/name) or ROS_DOMAIN_ID")

    # --- driving ---------------------------------------------------------------------------
    def _configure_simulator(self) -> None:
        """Set the simulator's pulls_per_episode to ``steps``; if that fails, the reset reply's
        check names the disagreement."""
        refused = self.remote.set(self.simulator_node, SIM_PULLS_PARAMETER, self.steps)
        if refused:
            self.get_logger().warning(f"could not set {self.simulator_node}'s "
                                      f"{SIM_PULLS_PARAMETER} to {self.steps}: {refused}")

    def _run_episode(self, index: int) -> EpisodeMachine:
        self._check_alone()
        self.steplog.clear()
        machine = EpisodeMachine(index, self.steps, self.steplog, self._silence,
                                 Expected(self.seed, self.scenario, self.steps),
                                 self.step_timeout, self.final_grace, time.monotonic())
        reply = self._reset.call_async(Trigger.Request())
        while not machine.done:
            if not rclpy.ok(context=self.context):
                raise ifc.Interrupted()
            self._executor.spin_once(timeout_sec=0.005)
            now = time.monotonic()
            if reply is not None and reply.done():
                response = reply.result()
                reply = None
                if response is not None:
                    machine.reset_answered(response.success, response.message, now)
            for stamp in machine.poll(now):
                self._publish_markers(stamp)
        return machine

    def _publish_markers(self, stamp: int) -> None:
        log = self.steplog
        assert log.target is not None
        self._markers.publish(step_markers(ns_to_stamp(stamp), ifc.FRAME_ID, log.target,
                                           log.true.get(stamp), log.estimates.get(stamp),
                                           log.pulls.get(stamp)))

    def run(self) -> int:
        """Run all episodes; returns the process exit code (0: every episode completed)."""
        log = self.get_logger()
        if not self._spin_until(lambda: self.steplog.target is not None
                                and self._reset.service_is_ready(),
                                max(self.step_timeout, 10.0)):
            now = time.monotonic()
            log.error(f"no simulator: {self._silence.describe(ifc.TARGET_TOPIC, now)}, "
                      f"{self._reset.srv_name} ready: {self._reset.service_is_ready()}")
            return 2
        self._wait_for_graph(self.startup_timeout)
        try:
            self._check_alone()
            self._configure_simulator()
            method = self.remote.get(self.estimator_node, "method") or self.method
            candidates = self.remote.get(self.planner_node, "num_candidates") or self.num_candidates
            info = RunInfo(scenario=self.scenario, method=str(method),
                           num_candidates=int(candidates), steps=self.steps, seed=self.seed,
                           episodes=self.episodes,
                           extra={"bag": "bag", "step_timeout": self.step_timeout})
            records = run_episodes(info, lambda k: self._run_episode(k).record,
                                   self.metrics_path, self.policy, log.error, self.progress)
        except GraphConflict as err:
            log.error(f"stopping: {err}")
            return 1
        failed = sum(r.failed is not None for r in records)
        log.info(f"{len(records)} episodes, {failed} failed; bag {self.recorder.path}, "
                 f"metrics {self.metrics_path}")
        return exit_status(info, records)

    def destroy_node(self) -> None:
        self.recorder.close()
        super().destroy_node()


def main(args: list[str] | None = None) -> None:
    ifc.spin_node(RunnerNode, args, name=NODE_NAME, run=RunnerNode.run)


if __name__ == "__main__":
    main()
