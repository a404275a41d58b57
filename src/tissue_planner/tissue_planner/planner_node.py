"""``tissue-planner``: the planner node, a thin ROS shell around ``Planner``.

Subscribes ``/tissue/target`` (latched), ``/tissue/mesh_estimate`` and ``/tissue/plan_request``
(``std_msgs/Header``: the stamp of the estimate to plan on, zero for the latest). With
``plan_on: request`` (the default) it plans only when asked, once per request, on the named
estimate, and publishes the pull on ``/tissue/pull_command`` stamped with that estimate's
stamp; a request it cannot answer (an estimate never received or no longer held, one answered
already, none within ``request_timeout``) gets one rate-limited warning and no pull
(``requests.PlanRequests``). ``plan_on: every_estimate`` answers every estimate, as a planner
for a robot that is always ready. The estimate's
covariance and posterior modes, when present, go to the planner (``Planner.plan``); without
them it plans on the mean (a plan's ``note``, e.g. ``expected`` asked on an estimate without
modes, is logged at info level, one line per ``NOTE_PERIOD`` seconds). The target (latched)
is required: a request that comes before it waits for it up to ``request_timeout`` (the
latched target may be on its way), then gets a warning naming the topic and who publishes it
and no pull; with ``every_estimate``, estimates are dropped with that warning until it comes.
A few seconds after start-up the node says once which of its inputs has no publisher
(``discovery.announce_missing_inputs``). Malformed meshes are dropped with a warning. Its
parameters are read-only (read once at start-up, so a change at run time is refused, not
ignored), except ``num_candidates``, ``objective``, ``num_samples`` and ``top_k``, which the
next plan uses.
"""
from __future__ import annotations

import dataclasses
import time
from functools import partial

from geometry_msgs.msg import PolygonStamped
from nav_msgs.msg import Path
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import Header

from tissue_contract import qos, topics
from tissue_contract.runtime import ros_node
from tissue_contract.runtime.discovery import MatchedPublisher, announce_missing_inputs
from tissue_contract.roles import waiting_line
from tissue_contract.codecs import (MessageError, decode_mesh, decode_mesh_covariance,
                                    decode_mesh_modes, decode_target, encode_pull, stamp_to_ns)
from tissue_contract.target import Target
from tissue_contract.runtime.throttle import RateLimiter, ThrottledWarnings

from .objectives import get_objective, objective_names
from .planner import PROPOSALS, Planner, PlannerConfig, warm_up_kernels
from .requests import REQUEST_TIMEOUT, PlanRequests

NODE_NAME = "tissue_planner"
RUNTIME_PARAMETERS = ("num_candidates", "objective", "num_samples", "top_k")
"""The parameters a running planner takes (the rest are read at start-up only)."""
PLAN_ON = ("request", "every_estimate")
"""``plan_on`` values, the default first."""
NOTE_PERIOD = 10.0
"""Seconds between two log lines of one kind of plan note (``Plan.note``)."""


class PlannerNode(Node):
    """Plans one pull per plan request (or per estimate)."""

    def __init__(self) -> None:
        super().__init__(NODE_NAME)
        p = partial(ros_node.declare, self)
        defaults = PlannerConfig()
        # Every field but the relaxation (nominal by design) and the raster (the simulator's).
        self.config = PlannerConfig(
            num_candidates=p("num_candidates", defaults.num_candidates,
                             "candidate pulls per plan (settable at run time)", read_only=False),
            seed=p("seed", defaults.seed, "seed of the candidate generator (mixed with a digest of "
                   "the mesh, so a plan is a pure function of the mesh)"),
            proposal=p("proposal", defaults.proposal,
                       "candidate distribution: " + " | ".join(PROPOSALS)),
            min_displacement=p("min_displacement", defaults.min_displacement,
                               "shortest candidate displacement"),
            max_displacement=p("max_displacement", defaults.max_displacement,
                               "longest candidate displacement (<= the simulator's 0.30)"),
            displacements_per_grasp=p("displacements_per_grasp", defaults.displacements_per_grasp,
                                      "candidates per drawn grasp vertex"),
            grasp_spread=p("grasp_spread", defaults.grasp_spread,
                           "target_weighted: falloff of grasp weight with distance to the target"),
            uniform_share=p("uniform_share", defaults.uniform_share,
                            "target_weighted: probability spread uniformly over free vertices"),
            objective=p("objective", defaults.objective,
                        "score pulls on the estimate's mean or their expectation over its "
                        "posterior samples: " + " | ".join(objective_names())
                        + " (settable at run time)", read_only=False),
            max_miss_probability=p("max_miss_probability", defaults.max_miss_probability,
                                   "pulls whose grasp misses the sheet with a higher "
                                   "probability are not chosen (1 = no limit)"),
            top_k=p("top_k", defaults.top_k, "expected: candidates scored on posterior samples "
                    "(settable at run time)", read_only=False),
            num_samples=p("num_samples", defaults.num_samples,
                          "expected: posterior samples each of them is scored on (settable at "
                          "run time)", read_only=False),
            grasp_nearest=p("grasp_nearest", defaults.grasp_nearest,
                            "expected: in each sample the pull moves the sample's vertex "
                            "nearest the grasp point, as the gripper does (else the grasp vertex)"),
            refine=p("refine", defaults.refine,
                     "expected: also score 6 displacements around the chosen pull's"),
            miss_samples=p("miss_samples", defaults.miss_samples,
                           "samples a grasp's miss probability is estimated from"),
            risk_aversion=p("risk_aversion", defaults.risk_aversion,
                            "expected: score = mean gain - risk_aversion * its spread"),
            miss_discount=p("miss_discount", defaults.miss_discount,
                            "expected without modes: discount a pull's gain by its miss "
                            "probability (else the mean's objective)"),
            grasp_tolerance=p("grasp_tolerance", defaults.grasp_tolerance,
                              "the simulator's grasp tolerance (sheet units)"),
            fast_scoring=p("fast_scoring", defaults.fast_scoring,
                           "score pulls with compiled kernels (numba): the same plans, faster "
                           "(BENCHMARKS.md)"))
        get_objective(self.config.objective)  # a name the registry lacks: refused, known ones named
        self.frame_id = p("frame_id", topics.FRAME_ID, "frame of the published pull commands")
        self.plan_on = p("plan_on", PLAN_ON[0], "when to plan: " + " | ".join(PLAN_ON)
                         + " (request: once per tissue/plan_request)")
        if self.plan_on not in PLAN_ON:
            raise ValueError(f"plan_on must be one of {', '.join(PLAN_ON)}, got {self.plan_on!r}")
        self._requests: PlanRequests[PointCloud2] = PlanRequests(
            p("estimate_history", 64, "estimates kept for plan requests to name"),
            p("request_timeout", REQUEST_TIMEOUT,
              "seconds a request waits for the estimate it names"))
        self.planner: Planner | None = None
        self._warnings = ThrottledWarnings(self.get_logger().warning)
        # Not a ThrottledWarnings on info: rclpy refuses two severities from one call site.
        self._notes = RateLimiter(NOTE_PERIOD)
        # Before the subscriptions: the graph sees the planner once its first plan is quick.
        warm = warm_up_kernels(self.config)
        if warm:
            self.get_logger().info(f"fast scoring kernels ready in {warm:.1f} s")
        self._target_sub = self.create_subscription(PolygonStamped, topics.TARGET_TOPIC,
                                                    self._on_target, qos.latched())
        inputs = [(self._target_sub, topics.TARGET_TOPIC), (self.create_subscription(
            PointCloud2, topics.MESH_ESTIMATE_TOPIC, self._on_estimate, qos.reliable()),
            topics.MESH_ESTIMATE_TOPIC)]
        self._no_target = waiting_line(self._target_sub.topic_name, topics.TARGET_TOPIC, True)
        self._awaiting_target: list[tuple[PointCloud2, float]] = []
        """Estimates due for a plan before the target came: planned when it comes, dropped
        with a warning after ``request_timeout``."""
        if self.plan_on == "request":
            inputs.append((self.create_subscription(Header, topics.PLAN_REQUEST_TOPIC,
                                                    self._on_request, qos.reliable()),
                           topics.PLAN_REQUEST_TOPIC))
            self.create_timer(0.1, self._expire_requests)
        announce_missing_inputs(self, inputs)
        # Last: a client knows the planner by this publisher (roles.PLANNER), so when the graph
        # shows it, the planner's readers exist too.
        self._pull_pub = MatchedPublisher(self, Path, topics.PULL_COMMAND_TOPIC, qos.reliable())
        self.add_on_set_parameters_callback(self._on_set_parameters)
        fields = ", ".join(f"{f.name}={getattr(self.config, f.name)}"
                           for f in dataclasses.fields(self.config)
                           if f.name not in ("relaxation", "raster"))
        self.get_logger().info(f"planner {fields}; waiting for {self._target_sub.topic_name}")

    def _on_set_parameters(self, params: list[Parameter]) -> SetParametersResult:
        """``RUNTIME_PARAMETERS`` at run time: the next plan uses them (the
        study's experiment switches them between conditions, keeping one planner process)."""
        changes = {param.name: param.value for param in params
                   if param.name in RUNTIME_PARAMETERS}
        if not changes:
            return SetParametersResult(successful=True)
        try:
            config = dataclasses.replace(self.config, **changes)
            get_objective(config.objective)
        except (TypeError, ValueError) as err:
            return SetParametersResult(successful=False, reason=str(err))
        self.config = config
        if self.planner is not None:
            self.planner = Planner(self.planner.target, config)
        self.get_logger().info(", ".join(f"{k}={v}" for k, v in changes.items())
                               + " from the next plan")
        return SetParametersResult(successful=True)

    def _on_target(self, msg: PolygonStamped) -> None:
        try:
            target = decode_target(msg)
        except MessageError as err:
            self._warnings.warn(f"dropping target: {err}")
            return
        if self.planner is None or self.planner.target != target:
            self.planner = Planner(target, self.config)
            self.get_logger().info(f"target {_describe(target)}")
        waiting, self._awaiting_target = self._awaiting_target, []
        for estimate, _ in waiting:
            self._plan(estimate)

    def _on_estimate(self, msg: PointCloud2) -> None:
        if self.plan_on == "every_estimate":
            self._plan(msg)
            return
        for due in self._requests.estimate(stamp_to_ns(msg.header.stamp), msg, time.monotonic()):
            self._plan(due.estimate)

    def _on_request(self, msg: Header) -> None:
        due, warning = self._requests.request(stamp_to_ns(msg.stamp), time.monotonic())
        if warning is not None:
            self._warnings.warn(warning)
        for item in due:
            self._plan(item.estimate)

    def _expire_requests(self) -> None:
        now = time.monotonic()
        for warning in self._requests.expire(now):
            self._warnings.warn(warning)
        late = [msg for msg, since in self._awaiting_target
                if now - since > self._requests.timeout]
        if late:
            self._awaiting_target = [(m, t) for m, t in self._awaiting_target if m not in late]
            for msg in late:
                self._warnings.warn(f"plan request for stamp {stamp_to_ns(msg.header.stamp)}: "
                                    f"no target; {self._no_target}; no pull")

    def _plan(self, msg: PointCloud2) -> None:
        """Plan on one estimate and publish the pull, stamped with the estimate's stamp."""
        if self.planner is None:
            if self.plan_on == "request":  # the latched target may be on its way
                self._awaiting_target.append((msg, time.monotonic()))
            else:
                self._warnings.warn(f"dropping estimate: no target; {self._no_target}")
            return
        try:
            mesh = decode_mesh(msg)
        except MessageError as err:
            self._warnings.warn(f"dropping estimate: {err}")
            return
        try:  # the estimate's uncertainty, when it has one; a bad one leaves the mean
            covariance, modes = decode_mesh_covariance(msg), decode_mesh_modes(msg)
        except MessageError as err:
            self._warnings.warn(f"planning on the mean only: {err}")
            covariance = modes = None
        plan = self.planner.plan(mesh, covariance, modes)
        if plan.note is not None:  # scored otherwise than asked: said, not silent
            held = self._notes.admit(plan.note)
            if held is not None:
                self.get_logger().info(f"stamp {stamp_to_ns(msg.header.stamp)}: {plan.note}"
                                       + (f" (+{held} similar held back)" if held else ""))
        self._pull_pub.publish(encode_pull(plan.grasp_point, plan.release_point, msg.header.stamp,
                                           self.frame_id))
        self.get_logger().debug(
            f"stamp {stamp_to_ns(msg.header.stamp)}: "
            + ("no-op" if plan.is_noop else f"grasp vertex {plan.grasp_vertex}")
            + f", exposure {plan.current_exposure:.3f} -> {plan.predicted_exposure:.3f}")


def _describe(target: Target) -> str:
    return f"x [{target.x_min:.3f}, {target.x_max:.3f}], y [{target.y_min:.3f}, {target.y_max:.3f}]"


def main(args: list[str] | None = None) -> None:
    ros_node.spin_node(PlannerNode, args, name=NODE_NAME)


if __name__ == "__main__":
    main()
