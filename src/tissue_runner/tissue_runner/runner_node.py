"""``tissue-runner``: drives episodes through the graph, records every topic, writes metrics.

Per episode: call ``/tissue/reset``; then ``steps`` times wait for the estimate -> pull -> new
true mesh chain; exposure is measured on every true mesh with the shared exposure function and
the target from ``/tissue/target``. Every message of the run is written, as the CDR bytes that
arrived, into one rosbag2 bag (MCAP storage) at ``<output>/bag``; ``<output>/metrics.json`` is
rewritten after every episode. The bag is closed on normal exit, Ctrl-C and SIGTERM.
"""
from __future__ import annotations

from functools import partial

import re
import time
from collections.abc import Callable
from datetime import datetime
from pathlib import Path

import rclpy
from geometry_msgs.msg import PolygonStamped
from nav_msgs.msg import Path as PathMsg
from rcl_interfaces.msg import ParameterType
from rcl_interfaces.srv import GetParameters
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import PointCloud2
from std_srvs.srv import Trigger
from tqdm import tqdm
from visualization_msgs.msg import MarkerArray

from tissue_sim import interfaces as ifc
from tissue_sim.codecs import (MessageError, decode_mesh, decode_pull, decode_target, ns_to_stamp,
                               stamp_to_ns)
from tissue_sim.exposure import Target, exposure

from .markers import step_markers
from .metrics import EpisodeRecord, RunInfo, write_metrics
from .recorder import BagRecorder

RECORDED = {
    ifc.OBSERVATION_TOPIC: (PointCloud2, ifc.RELIABLE),
    ifc.MESH_TRUE_TOPIC: (PointCloud2, ifc.RELIABLE),
    ifc.MESH_ESTIMATE_TOPIC: (PointCloud2, ifc.RELIABLE),
    ifc.PULL_COMMAND_TOPIC: (PathMsg, ifc.RELIABLE),
    ifc.TARGET_TOPIC: (PolygonStamped, ifc.LATCHED),
    ifc.MARKERS_TOPIC: (MarkerArray, ifc.RELIABLE),
}


def _type_name(cls: type) -> str:
    module = cls.__module__.split(".")[0]
    return f"{module}/msg/{cls.__name__}"


class Interrupted(Exception):
    """The context was shut down (Ctrl-C, SIGTERM) while waiting."""


class RunnerNode(Node):
    """Subscribes to (and records) every topic of the loop; ``run`` drives the episodes."""

    def __init__(self) -> None:
        super().__init__("tissue_runner")
        p = partial(ifc.declare, self)
        self.episodes = p("episodes", 200, "number of episodes to run")
        self.steps = p("steps", 1, "pulls per episode (the simulator's pulls_per_episode)")
        self.seed = p("seed", 0, "seed the simulator runs with (checked against its reset reply)")
        self.scenario = p("scenario", "paper", "scenario the simulator runs (checked)")
        stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
        self.output = Path(p("output", f"bags/run-{stamp}", "run folder: bag/ and metrics.json"))
        self.step_timeout = p("step_timeout", 10.0, "seconds a step may take before it fails")
        self.on_failure = p("on_failure", "continue", "continue | stop after a failed episode")
        self.max_consecutive_failures = p(
            "max_consecutive_failures", 3, "stop after this many failed episodes in a row, 0 = never")
        self.final_grace = p("final_grace", 1.0,
                             "seconds to wait for the estimate and (ignored) pull of an episode's "
                             "last observation, so the bag holds them")
        self.estimator_node = p("estimator_node", "tissue_estimator", "node whose `method` is recorded")
        self.planner_node = p("planner_node", "tissue_planner", "node whose `num_candidates` is recorded")
        self.method = p("method", "", "estimator method label, if the estimator node cannot be asked")
        self.num_candidates = p("num_candidates", 0, "candidate count label, if the planner cannot be asked")
        self.progress = p("progress", True, "show a progress bar")
        self.startup_timeout = p("startup_timeout", 30.0,
                                 "seconds to wait for the other nodes before the first episode")
        if self.on_failure not in ("continue", "stop"):
            raise ValueError(f"on_failure must be continue or stop, got {self.on_failure!r}")

        self.recorder = BagRecorder(self.output / "bag",
                                    {t: _type_name(c) for t, (c, _) in RECORDED.items()})
        self.metrics_path = self.output / "metrics.json"
        self._true: dict[int, object] = {}  # stamp -> state, this episode only
        self._true_order: list[int] = []
        self._estimates: dict[int, object] = {}
        self._pulls: dict[int, tuple] = {}
        self._last_seen: dict[str, float] = {}
        self.target: Target | None = None
        self._started = time.monotonic()
        self._subscriptions_by_topic = {
            topic: self.create_subscription(cls, topic, self._recording_callback(topic, cls), qos,
                                            raw=True)
            for topic, (cls, qos) in RECORDED.items()}
        self._reset = self.create_client(Trigger, ifc.RESET_SERVICE)
        self._markers = self.create_publisher(MarkerArray, ifc.MARKERS_TOPIC, ifc.RELIABLE)
        self._executor = SingleThreadedExecutor(context=self.context)
        self._executor.add_node(self)

    # --- receiving -------------------------------------------------------------------------
    def _recording_callback(self, topic: str, cls: type) -> Callable[[bytes], None]:
        def on_message(data: bytes) -> None:
            self.recorder.write(topic, self.get_clock().now().nanoseconds, data)
            self._last_seen[topic] = time.monotonic()
            if topic in (ifc.OBSERVATION_TOPIC, ifc.MARKERS_TOPIC):
                return
            try:
                self._take(topic, deserialize_message(data, cls))
            except MessageError as err:
                self.get_logger().warning(f"{topic}: unusable message recorded: {err}",
                                          throttle_duration_sec=1.0)
        return on_message

    def _take(self, topic: str, msg) -> None:
        if topic == ifc.TARGET_TOPIC:
            self.target = decode_target(msg)
            return
        stamp = stamp_to_ns(msg.header.stamp)
        if topic == ifc.MESH_TRUE_TOPIC:
            self._true[stamp] = decode_mesh(msg)
            self._true_order.append(stamp)
        elif topic == ifc.MESH_ESTIMATE_TOPIC:
            self._estimates[stamp] = decode_mesh(msg)
        elif topic == ifc.PULL_COMMAND_TOPIC:
            self._pulls[stamp] = decode_pull(msg)

    # --- waiting ---------------------------------------------------------------------------
    def _spin_until(self, done: Callable[[], bool], timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while not done():
            if not rclpy.ok(context=self.context):
                raise Interrupted()
            if time.monotonic() >= deadline:
                return False
            self._executor.spin_once(timeout_sec=0.005)
        return True

    def _silence(self, topic: str) -> str:
        seen = self._last_seen.get(topic)
        since = time.monotonic() - (seen if seen is not None else self._started)
        never = "" if seen is not None else " (never heard)"
        return f"{topic} silent for {since:.1f} s{never}"

    def _ask_parameter(self, node: str, name: str, timeout: float = 5.0):
        client = self.create_client(GetParameters, f"/{node}/get_parameters")
        try:
            if not self._spin_until(client.service_is_ready, timeout):
                return None
            future = client.call_async(GetParameters.Request(names=[name]))
            if not self._spin_until(future.done, timeout) or not future.result().values:
                return None
            value = future.result().values[0]
            return {ParameterType.PARAMETER_STRING: value.string_value,
                    ParameterType.PARAMETER_INTEGER: value.integer_value}.get(value.type)
        finally:
            self.destroy_client(client)

    # --- driving ---------------------------------------------------------------------------
    def _run_episode(self, index: int) -> EpisodeRecord:
        record = EpisodeRecord(index=index)
        self._true.clear()
        self._true_order.clear()
        self._estimates.clear()
        self._pulls.clear()
        future = self._reset.call_async(Trigger.Request())
        if not self._spin_until(future.done, self.step_timeout):
            record.failed = f"{ifc.RESET_SERVICE} did not answer within {self.step_timeout:.1f} s"
            return record
        reply = future.result().message
        fields = dict(re.findall(r"(\w+)=(\S+)", reply))
        self._check_reply(fields)
        record.index = int(fields.get("episode", index))
        stamp = int(fields["stamp"])
        if not self._spin_until(lambda: stamp in self._true, self.step_timeout):
            record.failed = self._silence(ifc.MESH_TRUE_TOPIC)
            return record
        self._measure(record, stamp)
        for _ in range(self.steps):
            current = record.stamps[-1]
            if not self._spin_until(lambda: current in self._pulls, self.step_timeout):
                silent = (ifc.MESH_ESTIMATE_TOPIC if current not in self._estimates
                          else ifc.PULL_COMMAND_TOPIC)
                record.failed = self._silence(silent)
                return record
            following = self._next_true_stamp(current)
            if not self._spin_until(lambda: following() is not None, self.step_timeout):
                record.failed = self._silence(ifc.MESH_TRUE_TOPIC)
                return record
            self._publish_markers(current)
            self._measure(record, following())
        last = record.stamps[-1]
        # The last observation is answered too (that pull is not applied): keep both in the bag.
        self._spin_until(lambda: last in self._estimates and last in self._pulls, self.final_grace)
        self._publish_markers(last)
        return record

    def _next_true_stamp(self, after: int) -> Callable[[], int | None]:
        def following() -> int | None:
            later = [s for s in self._true_order if s > after]
            return later[0] if later else None
        return following

    def _measure(self, record: EpisodeRecord, stamp: int) -> None:
        assert self.target is not None
        record.stamps.append(stamp)
        record.exposures.append(exposure(self._true[stamp], self.target))

    def _publish_markers(self, stamp: int) -> None:
        assert self.target is not None
        self._markers.publish(step_markers(ns_to_stamp(stamp), ifc.FRAME_ID, self.target,
                                           self._true.get(stamp), self._estimates.get(stamp),
                                           self._pulls.get(stamp)))

    def _check_reply(self, fields: dict[str, str]) -> None:
        expected = {"seed": str(self.seed), "scenario": self.scenario,
                    "pulls_per_episode": str(self.steps)}
        wrong = {k: (fields.get(k), v) for k, v in expected.items() if fields.get(k) != v}
        if wrong:
            raise RuntimeError("the simulator runs with other settings than this runner: " +
                               ", ".join(f"{k}={got} (runner expects {want})"
                                         for k, (got, want) in wrong.items()))

    def _wait_for_graph(self, timeout: float) -> None:
        """Wait until every node's publisher has matched this runner, so the first reset's
        messages are not published before anyone listens (DDS discovery takes a moment)."""
        needed = (ifc.OBSERVATION_TOPIC, ifc.MESH_TRUE_TOPIC, ifc.MESH_ESTIMATE_TOPIC,
                  ifc.PULL_COMMAND_TOPIC)
        missing = lambda: [t for t in needed  # noqa: E731
                           if self._subscriptions_by_topic[t].get_publisher_count() == 0]
        if not self._spin_until(lambda: not missing(), timeout):
            self.get_logger().warning(f"starting without a publisher on {', '.join(missing())}")
            return
        # The other nodes match each other at about the same time; give those pairs a moment.
        self._spin_until(lambda: False, 1.0)

    def run(self) -> int:
        """Run all episodes; returns the process exit code (0: every episode completed)."""
        log = self.get_logger()
        if not self._spin_until(lambda: self.target is not None and self._reset.service_is_ready(),
                                max(self.step_timeout, 10.0)):
            log.error(f"no simulator: {self._silence(ifc.TARGET_TOPIC)}, "
                      f"{ifc.RESET_SERVICE} ready: {self._reset.service_is_ready()}")
            return 2
        self._wait_for_graph(self.startup_timeout)
        method = self._ask_parameter(self.estimator_node, "method") or self.method
        candidates = self._ask_parameter(self.planner_node, "num_candidates") or self.num_candidates
        info = RunInfo(scenario=self.scenario, method=str(method), num_candidates=int(candidates),
                       steps=self.steps, seed=self.seed, episodes=self.episodes,
                       extra={"bag": "bag", "step_timeout": self.step_timeout})
        records: list[EpisodeRecord] = []
        failures_in_row = 0
        bar = tqdm(total=self.episodes, desc=f"{info.method} {self.steps}-step", unit="ep",
                   disable=not self.progress, dynamic_ncols=True)
        try:
            for k in range(self.episodes):
                record = self._run_episode(k)
                records.append(record)
                write_metrics(self.metrics_path, info, records)
                bar.update(1)
                if record.failed is None:
                    failures_in_row = 0
                    continue
                failures_in_row += 1
                log.error(f"episode {record.index} failed: {record.failed}")
                if self.on_failure == "stop" or (
                        self.max_consecutive_failures and failures_in_row >= self.max_consecutive_failures):
                    log.error(f"stopping after {failures_in_row} failed episode(s) in a row")
                    break
        finally:
            bar.close()
            write_metrics(self.metrics_path, info, records)
        failed = sum(r.failed is not None for r in records)
        log.info(f"{len(records)} episodes, {failed} failed; bag {self.recorder.path}, "
                 f"metrics {self.metrics_path}")
        return 0 if failed == 0 and len(records) == self.episodes else 1

    def destroy_node(self) -> None:
        self.recorder.close()
        super().destroy_node()


def main(args: list[str] | None = None) -> None:
    import sys

    rclpy.init(args=args)  # its handlers make SIGINT and SIGTERM shut the context down
    node = None
    code = 1
    try:
        node = RunnerNode()
        code = node.run()
    except (KeyboardInterrupt, ExternalShutdownException, Interrupted):
        code = 130
    except Exception:
        if node is None or rclpy.ok(context=node.context):
            raise
        code = 130  # a signal shut the context down in the middle of a call (e.g. a publish)
    finally:
        if node is not None:
            node.destroy_node()  # closes the bag: metadata.yaml is always written
        rclpy.try_shutdown()
    sys.exit(code)


if __name__ == "__main__":
    main()
