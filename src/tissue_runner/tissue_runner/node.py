"""``tissue-runner``: drives episodes through the graph, records every topic, writes metrics.

A thin node around plain pieces: ``intake.Intake`` (each received message into the step log and
the bag: ``recorder.BagRecorder``, rosbag2 with MCAP storage and zstd chunks at ``<output>/bag``,
under the resolved topic names, checkpointed after every episode; estimates rounded to
``record_estimate_position_bits`` / ``record_estimate_covariance_bits`` and without their modes
unless ``record_modes``), ``steplog.StepLog`` (the messages by stamp), ``episode.EpisodeMachine``
(one episode), ``loop.run_episodes`` (failure policy, ``<output>/metrics.json`` after every
episode, progress bar) and ``remote_params.RemoteParameters`` (the other nodes' parameters).
It waits for the simulator, the estimator and the planner (``tissue_contract.roles``) within
``startup_timeout`` of its process's start, or ends with one FATAL line naming the role missing.
Before the first reset it sets the simulator's ``pulls_per_episode`` to its own ``steps``, then
warms up (``warm_up.warm_up``: unrecorded episodes until the whole loop answers, the simulator
rewound after them), so the recorded run is the same as without it.
Markers are built and published only while someone subscribes. The bag is closed on normal
exit, Ctrl-C and SIGTERM; after a SIGKILL ``tissue-replay --reindex`` (or ``tissue-graph``
itself) recovers every finished episode. ``runner_cli`` is the command.
"""
from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial

import rclpy
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.task import Future
from rclpy.node import Node
from std_srvs.srv import Trigger
from visualization_msgs.msg import MarkerArray

from tissue_contract import qos, topics
from tissue_contract.runtime import discovery, ros_node
from tissue_contract.codecs import MessageError, decode_reset_reply, ns_to_stamp
from tissue_contract.runtime.lifetime import process_started
from tissue_contract.message_types import type_name
from tissue_contract.roles import ESTIMATOR, PLANNER, missing_line
from tissue_contract.runtime.throttle import ThrottledWarnings
from tissue_record.bag.steplog import StepLog
from tissue_record.bag.writer import BagRecorder
from tissue_record.layout import BAG_FOLDER, BAG_KEY, FRAMES_KEY, METRICS_FILE
from tissue_record.metrics import RunInfo, summarise

from .config import RunnerConfig
from .episode import EpisodeMachine, Expected, GraphConflict
from .intake import SUBSCRIBED, EstimateRecording, Intake
from .loop import exit_status, run_episodes
from .markers import MarkerEncoder
from .remote_params import RemoteParameters
from .last_heard import LastHeard
from .warm_up import warm_up


NODE_NAME = "tissue_runner"
PROCESS_START = process_started()
"""When this process started (``startup_timeout`` and the start-up phases count from it)."""

SPIN_TIMEOUT = 0.05
"""Seconds one wait for messages lasts at most: a message ends it at once, so this only bounds
how late a timeout is noticed (each wait rebuilds the wait set: shorter costs CPU)."""

SIM_PULLS_PARAMETER = "pulls_per_episode"
SIM_FRAMES_PARAMETER = "frames_per_step"
"""The simulator parameter the runner sets to its ``steps``."""
SIM_REWIND_PARAMETER = "next_episode"
"""The simulator parameter that makes its next reset start a given episode."""
NEEDED_ROLES = (ESTIMATOR, PLANNER)
"""The roles the runner waits for once the simulator (and so the target) is there."""
SIMULATOR_DISCOVERY = 5.0
"""Seconds the runner looks for a simulator at least, whatever is left of ``startup_timeout``."""
WARM_UP_STEP_TIMEOUT = 1.0
"""Seconds a warm-up step may take before the warm-up episode is tried again."""
LATE_RESET_WAIT = discovery.MATCH_TIMEOUT + 2.0
"""Seconds the warm-up waits for the answer to a reset its episode gave up on, to learn which
episode the simulator ran (and rewind to it)."""


@dataclass
class _Started:
    """An episode whose reset was asked for: its index, state machine and the pending reply."""

    index: int
    machine: EpisodeMachine
    reply: Future | None


class RunnerNode(Node):
    """Subscribes to (and records) every topic of the loop; ``run`` drives the episodes."""

    def __init__(self, cli_args: list[str] | None = None,
                 started_at: float | None = None) -> None:
        """``cli_args``: this node's own ROS arguments (``tissue-runner --serve`` gives each run
        its params file so); ``started_at``: the monotonic time start-up phases count from
        (default: when this process started)."""
        super().__init__(NODE_NAME, cli_args=cli_args)
        self._origin = PROCESS_START if started_at is None else started_at
        self.config = RunnerConfig.declared(partial(ros_node.declare, self))
        self.steplog = StepLog()
        self._next: _Started | None = None
        """The episode whose reset was asked for ahead (see _run_episode)."""
        self._unanswered_reset: Future | None = None
        """The reset of the last episode run, when its answer had not come by its end."""
        self._started = time.monotonic()
        self._warnings = ThrottledWarnings(self.get_logger().warning)
        subscribed = {**SUBSCRIBED, **({topics.MARKERS_TOPIC: (MarkerArray, qos.reliable())}
                                       if self.config.record_markers else {})}
        # No QoS event handlers: each one is in every wait set, which the runner builds once per
        # message (they were half of each wait's CPU: 0.27 -> 0.14 ms measured); a peer that
        # never matches shows as a silent topic instead.
        quiet_sub = SubscriptionEventCallbacks(use_default_callbacks=False)
        self._subs = {topic: self.create_subscription(
            cls, topic, lambda data, t=topic, c=cls: self._intake.take(t, c, data), profile,
            raw=True, event_callbacks=quiet_sub) for topic, (cls, profile) in subscribed.items()}
        self._markers = self.create_publisher(
            MarkerArray, topics.MARKERS_TOPIC, qos.reliable(),
            event_callbacks=PublisherEventCallbacks(use_default_callbacks=False))
        # Bags and messages name topics as they resolve here (e.g. /left_arm/tissue/mesh_true).
        self._resolved = {topic: sub.topic_name for topic, sub in self._subs.items()}
        self._resolved[topics.MARKERS_TOPIC] = self._markers.topic_name
        self._marker_encoder = MarkerEncoder(topics.FRAME_ID)
        self.recorder = BagRecorder(self.config.output / BAG_FOLDER,
                                    {self._resolved[t]: type_name(c)
                                     for t, (c, _) in subscribed.items()},
                                    sync=self.config.sync)
        self.metrics_path = self.config.output / METRICS_FILE
        self._reset = self.create_client(Trigger, topics.RESET_SERVICE)
        # When each topic was last heard, and the names they resolve to here.
        self._last_heard = LastHeard(self._started, {**self._resolved,
                                                     topics.RESET_SERVICE: self._reset.srv_name})
        self._intake = Intake(self.steplog, self.recorder, self._last_heard, self._resolved,
                              EstimateRecording(self.config.record_modes, self.config.record_position_bits,
                                                self.config.record_covariance_bits),
                              lambda: self.get_clock().now().nanoseconds, self._warnings.warn)
        self._executor = ros_node.make_executor(self.context)
        self._executor.add_node(self)
        self.remote = RemoteParameters(self, self._spin_until)

    # --- waiting ---------------------------------------------------------------------------
    def _spin_until(self, done: Callable[[], bool], timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while not done():
            if not rclpy.ok(context=self.context):
                raise ros_node.Interrupted()
            if time.monotonic() >= deadline:
                return False
            self._executor.spin_once(timeout_sec=SPIN_TIMEOUT)
        return True

    def _drain(self, limit: float = 0.5) -> None:
        """Receive (and record) what is still on its way after the last episode, such as the
        last estimate's diagnostics, until one wait brings nothing (at most ``limit`` s)."""
        deadline = time.monotonic() + limit
        while time.monotonic() < deadline and rclpy.ok(context=self.context):
            before = self._intake.received
            self._executor.spin_once(timeout_sec=SPIN_TIMEOUT)
            if self._intake.received == before:
                return

    def _wait_for_graph(self, deadline: float) -> list[str]:
        """Wait until the estimator and the planner are in the graph and every node's
        publisher has matched this runner, so the first reset's messages are not published
        before anyone listens (DDS discovery takes a moment); what is still missing at
        ``deadline`` (monotonic): the missing roles in plain words, else the unmatched
        endpoints."""
        needed = (topics.OBSERVATION_TOPIC, topics.MESH_TRUE_TOPIC, topics.MESH_ESTIMATE_TOPIC,
                  topics.PULL_COMMAND_TOPIC)
        # Readers besides this runner's: the estimator's observations, the planner's estimates,
        # the simulator's pulls. Seeing them in the graph means discovery reached them too.
        readers = (topics.OBSERVATION_TOPIC, topics.MESH_ESTIMATE_TOPIC, topics.PULL_COMMAND_TOPIC)
        namespace = self.get_namespace()

        def missing() -> list[str]:
            roles = discovery.missing(self, namespace, NEEDED_ROLES)
            if roles:
                return [missing_line(role, namespace) for role in roles]
            return ([f"a publisher on {self._resolved[t]}" for t in needed
                     if self._subs[t].get_publisher_count() == 0]
                    + [f"a reader of {self._resolved[t]}" for t in readers
                       if self.count_subscribers(self._resolved[t]) < 2])

        # Without the warm-up the first reset must not come before the others' side of each
        # match (discovery.READY_HOLD); with it, a first message lost is run again unrecorded.
        ready = discovery.Steady(lambda: not missing(),
                                 0.0 if self.config.warm_up else discovery.READY_HOLD)
        self._spin_until(ready, max(0.0, deadline - time.monotonic()))
        return missing()

    def _check_alone(self) -> None:
        """``GraphConflict`` if a second simulator or runner shares this namespace and domain:
        their messages would be indistinguishable from this graph's."""
        for topic, who in ((topics.MESH_TRUE_TOPIC, "simulators"), (topics.MARKERS_TOPIC, "runners")):
            count = self.count_publishers(self._resolved[topic])
            if count > 1:
                raise GraphConflict(
                    f"{count} {who} publish on {self._resolved[topic]}: another graph shares "
                    "this namespace and domain; give each graph its own namespace "
                    "(-r __ns:=/name) or ROS_DOMAIN_ID")

    # --- driving ---------------------------------------------------------------------------
    def _configure_simulator(self) -> None:
        """Set the simulator's pulls_per_episode to ``steps`` (if that fails, the reset reply's
        check names the disagreement) and, with ``first_episode``, its next episode."""
        settings = [(SIM_PULLS_PARAMETER, self.config.steps),
                    (SIM_FRAMES_PARAMETER, self.config.frames_per_step)]
        if self.config.first_episode >= 0:
            settings.append((SIM_REWIND_PARAMETER, self.config.first_episode))
        for name, value in settings:
            refused = self.remote.set(self.config.simulator_node, name, value)
            if refused:
                self.get_logger().warning(f"could not set {self.config.simulator_node}'s {name} to "
                                          f"{value}: {refused}")

    def _configure_nodes(self) -> None:
        """Set every ``node_parameters`` entry; ``GraphConflict`` naming the first refused."""
        for node, name, value in self.config.node_parameters:
            refused = self.remote.set(node, name, value)
            if refused:
                raise GraphConflict(f"could not set {node}'s {name} to {value!r}: {refused}")

    def _warm_up(self, timeout: float) -> int:
        """Unrecorded episodes until one completes (``warm_up.warm_up``); the tries."""
        config, log = self.config, self.get_logger()
        self._intake.recording = False
        try:
            return warm_up(
                lambda: self._run_episode(-1, min(config.step_timeout, WARM_UP_STEP_TIMEOUT),
                                          checkpoint=False).record,
                lambda episode: self.remote.set(config.simulator_node, SIM_REWIND_PARAMETER,
                                                episode),
                self._late_reset_episode,
                config.first_episode if config.first_episode >= 0 else None, timeout,
                log.warning, log.debug)
        finally:
            self._intake.recording = True

    def _late_reset_episode(self) -> int | None:
        """The episode of the last reset, whose answer came after its episode had given up
        (waited for, at most LATE_RESET_WAIT s: the simulator's reset may wait for its readers
        to match, discovery.MATCH_TIMEOUT); None if it never came."""
        reply = self._unanswered_reset
        self._unanswered_reset = None
        if reply is None:
            return None
        deadline = time.monotonic() + LATE_RESET_WAIT
        while not reply.done() and time.monotonic() < deadline and rclpy.ok(context=self.context):
            self._executor.spin_once(timeout_sec=SPIN_TIMEOUT)
        response = reply.result() if reply.done() else None
        if response is None or not response.success:
            return None
        try:
            return decode_reset_reply(response.message).episode
        except MessageError:
            return None

    def _start_episode(self, index: int, step_timeout: float | None) -> _Started:
        """Ask for the reset of episode ``index`` and make its state machine."""
        self._check_alone()
        self.steplog.clear()
        expected = Expected(self.config.seed, self.config.scenario, self.config.steps,
                            self.config.frames_per_step)
        machine = EpisodeMachine(index, self.config.steps, self.steplog, self._last_heard, expected,
                                 step_timeout or self.config.step_timeout, self.config.final_grace,
                                 time.monotonic())
        machine.record.reset_ns = self.get_clock().now().nanoseconds
        return _Started(index, machine, self._reset.call_async(Trigger.Request()))

    def _run_episode(self, index: int, step_timeout: float | None = None,
                     checkpoint: bool = True, then: int | None = None) -> EpisodeMachine:
        """Run episode ``index`` to its end. With ``then``, the reset of episode ``then`` is
        asked for as soon as this one ends, before this one's checkpoint and metrics: the other
        nodes run its first step while the runner writes (messages wait in DDS meanwhile, and
        none reach the bag before the checkpoint: only spinning receives them)."""
        started, self._next = self._next, None
        if started is None or started.index != index:
            started = self._start_episode(index, step_timeout)
        machine, reply = started.machine, started.reply
        while not machine.done:
            if not rclpy.ok(context=self.context):
                raise ros_node.Interrupted()
            self._executor.spin_once(timeout_sec=SPIN_TIMEOUT)
            now = time.monotonic()
            if reply is not None and reply.done():
                response = reply.result()
                reply = None
                if response is not None:
                    machine.reset_answered(response.success, response.message, now)
            for stamp in machine.poll(now):
                self._publish_markers(stamp)
        self._unanswered_reset = reply  # None: answered (or no reply to wait for)
        if then is not None:
            self._next = self._start_episode(then, step_timeout)
        if checkpoint:
            # On disk before metrics.json lists the episode: a killed runner loses at most the
            # episode in flight (tissue-replay --reindex recovers the rest).
            self.recorder.checkpoint()
        return machine

    def _publish_markers(self, stamp: int) -> None:
        # 168 kB a step, sent and read by every subscriber: only for a viewer (or the bag).
        if self._markers.get_subscription_count() <= int(self.config.record_markers):
            return
        log = self.steplog
        assert log.target is not None
        self._markers.publish(self._marker_encoder.encode(
            ns_to_stamp(stamp), log.target, log.true.get(stamp), log.estimates.get(stamp),
            log.pulls.get(stamp)))

    def run(self) -> int:
        """Run all episodes; returns the process exit code (0: every episode completed)."""
        log = self.get_logger()
        phases = {"node": round(time.monotonic() - self._origin, 2)}

        def phase(name: str) -> None:
            phases[name] = round(time.monotonic() - self._origin, 2)

        # One deadline for the whole start-up; a simulator already up gets time to be
        # discovered (a new participant's discovery takes up to 3 s now and then).
        deadline = self._origin + self.config.startup_timeout
        if not self._spin_until(lambda: self.steplog.target is not None
                                and self._reset.service_is_ready(),
                                max(deadline - time.monotonic(), SIMULATOR_DISCOVERY)):
            now = time.monotonic()
            log.fatal(f"cannot start: no simulator within {self.config.startup_timeout:g} s: "
                      f"{self._last_heard.describe(topics.TARGET_TOPIC, now)}, "
                      f"{self._reset.srv_name} ready: {self._reset.service_is_ready()}")
            return 1
        phase("simulator")
        try:
            self._check_alone()
            Expected(self.config.seed, self.config.scenario, self.config.steps).check_parameters(
                self.remote.get(self.config.simulator_node, "seed"),
                self.remote.get(self.config.simulator_node, "scenario"))
            lacking = self._wait_for_graph(deadline)
            # Again after the wait: a second simulator discovered meanwhile is the graph's
            # first problem (its nodes are another graph's, not missing ones).
            self._check_alone()
            if lacking and lacking[0].startswith("no "):  # a role nothing plays
                log.fatal(f"cannot start: {'; '.join(lacking)}")
                return 1
            if lacking:
                log.warning(f"starting without {', '.join(lacking)}")
            phase("graph")
            self._configure_simulator()
            self._configure_nodes()
            # An empty node name: a node of its own (another package's) that is not asked.
            method = ((self.config.estimator_node
                       and self.remote.get(self.config.estimator_node, "method"))
                      or self.config.method)
            candidates = ((self.config.planner_node
                           and self.remote.get(self.config.planner_node, "num_candidates"))
                          or self.config.num_candidates)
            phase("configured")
            tries = self._warm_up(self.config.startup_timeout) if self.config.warm_up else 0
            phase("warm_up")
            log.info(f"started: warm-up episode {tries} tr{'y' if tries == 1 else 'ies'}; seconds "
                     "since the runner started: "
                     + ", ".join(f"{k} {v}" for k, v in phases.items()))
            info = RunInfo(scenario=self.config.scenario, method=str(method),
                           num_candidates=int(candidates), steps=self.config.steps, seed=self.config.seed,
                           episodes=self.config.episodes,
                           extra={BAG_KEY: BAG_FOLDER, "step_timeout": self.config.step_timeout,
                                  FRAMES_KEY: self.config.frames_per_step,
                                  "warm_up_tries": tries, "startup_s": phases})
            last = self.config.episodes - 1
            records = run_episodes(info, lambda k: self._run_episode(
                k, then=k + 1 if k < last else None).record,
                                   self.metrics_path, self.config.policy, log.error, self.config.progress)
        except GraphConflict as err:
            log.error(f"stopping: {err}")
            return 1
        self._drain()
        failed = sum(r.failed is not None for r in records)
        summary = summarise(records)
        scores = ("" if summary["mean_improvement"] is None else
                  f"; mean improvement {summary['mean_improvement']:.4f}, success rate "
                  f"{summary['success_rate']:.3f}")
        log.info(f"{len(records)} episodes, {failed} failed; bag {self.recorder.path}, "
                 f"metrics {self.metrics_path}{scores}")
        return exit_status(info, records)

    def destroy_node(self) -> None:
        self.recorder.close()
        # the executor lets go of the node first (a served runner makes one per condition)
        self._executor.remove_node(self)
        self._executor.shutdown(timeout_sec=1.0)
        super().destroy_node()
