"""``tissue-estimator``: the estimator node, a thin ROS shell around ``registry``.

Subscribes ``/tissue/observation`` (sensor-data QoS, so a best-effort sensor works unchanged),
answers each usable observation with ``/tissue/mesh_estimate`` carrying the observation's stamp
and each vertex's covariance (``cov_xx``, ``cov_xy``, ``cov_yy``), plus (``posterior_modes``,
estimators with a joint posterior) coherent posterior modes ``mode{j}_x``, ``mode{j}_y``. The
``oracle`` method also reads ``/tissue/mesh_true`` and answers when both halves of a step
(observation and true mesh, same stamp) have arrived, in either order.

The recursive filter (``fuse_pulls``, methods that fuse; ``fusion.BeliefFilter``): every frame
is conditioned on the current belief, an executed pull (``/tissue/pull_executed``; on a real
system remap it to the robot controller's executed-pull topic) pushes the belief at the stamp it
answers through the pull, and ``/tissue/reset_belief`` (``std_msgs/Header``, a new tissue)
returns it to the scenario prior. A frame not newer than the newest taken (out of order, or from
before the last reset) is dropped, counted and warned about; it never queues. Optional
``process_noise`` widens the belief per second of wall time for a drifting sheet. The
diagnostics say how many frames the belief holds and how many were dropped. Pulls the filter
cannot place and malformed pulls are logged (the belief then starts from the prior).

Robustness (``robust``, gaussian and residual_mlp): points the leave-one-out gate finds
inconsistent with the others (``robust.py``) are discounted; how many, of how many valid points,
goes to the debug log and, stamped like the estimate, to ``/tissue/estimate_diagnostics``
(``diagnostic_msgs/DiagnosticArray``, which the runner records). A cloud with no points (a blind
step) is answered with the prior: the fused prediction after a pull, else the scenario prior.

``method``, ``fuse_pulls`` and ``robust`` can be set at run time (``set_parameters``): the node builds the
new estimator first and refuses the change, naming why, if it cannot (an unknown method, a
missing model file); the belief starts again from the scenario prior. The study's experiment
switches them between conditions this way, keeping one estimator process per scenario.

Bad clouds never stop the node: see ``tissue_contract.codecs.decode_observation`` for what is
dropped whole and what is reduced to its valid points; each fault is logged as a warning
rate-limited per kind of fault, so a burst of different faults still names every one.
"""
from __future__ import annotations

import time
from collections import OrderedDict
from functools import partial

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Path
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import Header

from tissue_contract import qos, topics
from tissue_contract.runtime import ros_node
from tissue_contract.runtime.discovery import MatchedPublisher, announce_missing_inputs
from tissue_contract.codecs import (EstimateReport, MessageError, decode_mesh,
                                    decode_observation, decode_pull, encode_estimate_report,
                                    encode_mesh, stamp_to_ns)
from tissue_contract.observation import Observation
from tissue_contract.runtime.throttle import WARN_PERIOD, RateLimiter, fault_kind
from tissue_model.observation import NOISE_STD
from tissue_model.scenarios import DEFAULT_SCENARIO, SCENARIOS

from .registry import (DEFAULT_POSTERIOR_MODES, DEFAULT_ROBUST, METHODS, make_estimator,
                       registration)
from .fusion import DEFAULT_FUSE_PULLS, DEFAULT_HISTORY, DEFAULT_PROCESS_NOISE, BeliefFilter

NODE_NAME = "tissue_estimator"
RUNTIME = ("method", "fuse_pulls", "robust")
"""The parameters that may change at run time (the study's conditions set them)."""
PENDING_STEPS = 16
"""Oracle: how many unmatched observations / true meshes are kept waiting for their partner."""


class EstimatorNode(Node):
    """Estimates the full mesh from each observation with the configured method."""

    def __init__(self) -> None:
        super().__init__(NODE_NAME)
        p = partial(ros_node.declare, self)
        method = p("method", METHODS[0], "estimator: " + " | ".join(METHODS)
                   + " (settable at run time)", read_only=False)
        scenario = p("scenario", DEFAULT_SCENARIO, "state distribution, picks the shipped model: "
                                          + " | ".join(SCENARIOS))
        model_path = p("model_path", "", "model file for learned / pca_map; empty = the model "
                                         "shipped for the scenario")
        noise_std = p("noise_std", NOISE_STD, "observation noise std the closed-form methods assume")
        fuse = p("fuse_pulls", DEFAULT_FUSE_PULLS,
                 "condition an observation after an executed pull on the previous posterior "
                 "pushed through it (gaussian, residual_mlp; settable at run time)",
                 read_only=False)
        robust = p("robust", DEFAULT_ROBUST,
                   "discount observed points inconsistent with the others (gaussian, "
                   "residual_mlp; settable at run time)", read_only=False)
        self._process_noise = p("process_noise", DEFAULT_PROCESS_NOISE,
                                "variance per coordinate (sheet units^2) the belief widens by per "
                                "second of wall time between frames (a drifting sheet; 0: static)")
        self._history = p("belief_history", DEFAULT_HISTORY,
                          "frames whose beliefs are kept for executed pulls to be matched to")
        if not self._process_noise >= 0.0 or self._history < 1:
            raise ValueError(f"process_noise must be >= 0 and belief_history >= 1, got "
                             f"{self._process_noise} and {self._history}")
        modes = p("posterior_modes", DEFAULT_POSTERIOR_MODES,
                  "coherent posterior modes published as mode{j}_x, mode{j}_y (gaussian; 0 = none)")
        self.frame_id = p("frame_id", topics.FRAME_ID, "frame of the published estimate")
        self._build = partial(make_estimator, scenario=scenario, model_path=model_path or None,
                              noise_std=noise_std, posterior_modes=modes)
        self._model_label = model_path or "shipped"
        self._scenario = scenario
        self._warnings = RateLimiter(WARN_PERIOD)
        # Created before the observation subscription, so when a pull and the observation it
        # led to are both waiting, a single-threaded executor takes the pull first (the default
        # EventsExecutor takes them as they arrive: the simulator sends the pull first). Always
        # there: fusion can be switched on at run time (an unfused tracker ignores the pulls).
        self._pull_sub = self.create_subscription(Path, topics.PULL_EXECUTED_TOPIC, self._on_pull,
                                                  qos.reliable())
        # Likewise a reset and the episode's first frame; a reset that comes after the frame
        # anyway is placed by its stamp (fusion.BeliefFilter.reset).
        self.create_subscription(Header, topics.RESET_BELIEF_TOPIC, self._on_reset_belief,
                                 qos.reliable())
        self._obs_sub = self.create_subscription(PointCloud2, topics.OBSERVATION_TOPIC,
                                                 self._on_observation, qos.sensor_data())
        announce_missing_inputs(self, [(self._obs_sub, topics.OBSERVATION_TOPIC)])
        # After the subscriptions: a client knows the estimator by its estimates' publisher
        # (roles.ESTIMATOR). Each waits for the readers the graph shows to match it
        # (discovery.MatchedPublisher).
        self._diagnostics = MatchedPublisher(
            self, DiagnosticArray, topics.ESTIMATE_DIAGNOSTICS_TOPIC, qos.reliable())
        self._pub = MatchedPublisher(self, PointCloud2, topics.MESH_ESTIMATE_TOPIC, qos.reliable())
        self._waiting_obs: OrderedDict[int, PointCloud2] = OrderedDict()
        self._waiting_mesh: OrderedDict[int, np.ndarray] = OrderedDict()
        self._true_mesh_sub = None
        # A missing or corrupt model file, an unknown method: spin_node makes it one FATAL line.
        self._use(method, fuse, robust)
        self.add_on_set_parameters_callback(self._on_set_parameters)

    def _use(self, method: str, fuse: bool, robust: bool) -> None:
        """Switch to ``method`` with fusion ``fuse`` and screen ``robust``; raises what
        ``make_estimator`` raises, leaving the current estimator in place."""
        registration(method)  # ValueError: unknown, or a plugin that does not load and why
        try:
            estimator = self._build(method, robust=bool(robust))
        except (ValueError, OSError):
            raise
        except Exception as err:  # a plugin's factory may raise anything: one line, not a trace
            raise ValueError(f"method {method!r} could not be built: {type(err).__name__}: "
                             f"{err}") from err
        self.estimator = estimator
        self.tracker = BeliefFilter(estimator, fuse, self._process_noise, self._history)
        self._waiting_obs.clear()
        self._waiting_mesh.clear()
        if estimator.needs_true_mesh and self._true_mesh_sub is None:
            self._true_mesh_sub = self.create_subscription(PointCloud2, topics.MESH_TRUE_TOPIC,
                                                           self._on_true_mesh, qos.reliable())
        source = "" if registration(method).model_suffix is None else f", model {self._model_label}"
        fusing = f", fusing {self._pull_sub.topic_name}" if self.tracker.fuse else ""
        screen = "" if getattr(estimator, "robustness", None) is None else ", robust"
        self.get_logger().info(f"method {method}, scenario {self._scenario}{source}{fusing}"
                               f"{screen}; "
                               f"answering {self._obs_sub.topic_name}")

    def _on_set_parameters(self, params: list[Parameter]) -> SetParametersResult:
        # Read-only parameters never get here; the types are checked by rclpy.
        new = {param.name: param.value for param in params}
        if not set(RUNTIME) & new.keys():
            return SetParametersResult(successful=True)
        method, fuse, robust = (new.get(name, self.get_parameter(name).value) for name in RUNTIME)
        try:
            self._use(method, fuse, robust)
        except Exception as err:  # noqa: BLE001 - a plugin's factory may raise anything
            return SetParametersResult(successful=False, reason=f"{type(err).__name__}: {err}")
        return SetParametersResult(successful=True)

    def _warn(self, reason: str) -> None:
        held = self._warnings.admit(fault_kind(reason))
        if held is not None:
            more = f" (+{held} similar held back)" if held else ""
            self.get_logger().warning(reason + more)

    def _on_pull(self, msg: Path) -> None:
        if not self.tracker.fuse:
            return
        try:
            grasp, release = decode_pull(msg)
        except MessageError as err:
            self._warn(f"dropped executed pull: {err}")
            return
        ignored = self.tracker.on_pull(stamp_to_ns(msg.header.stamp), grasp, release)
        if ignored:
            self._warn(f"not fusing an executed pull: {ignored}")

    def _on_reset_belief(self, msg: Header) -> None:
        stamp = stamp_to_ns(msg.stamp)
        if self.tracker.frames and self.tracker.fuse:
            self.get_logger().debug(f"belief reset at {stamp} after {self.tracker.frames} frame(s)")
        late = self.tracker.reset(stamp)
        if late:
            # Two topics are not ordered: the frames were the new tissue's, estimated on the
            # old one's belief; a pull planned on one of them is placed on the re-derived one.
            self.get_logger().info(
                f"belief reset at {stamp} came after {len(late)} frame(s) of the new tissue "
                f"({', '.join(map(str, late))}): their beliefs re-derived from the prior; their "
                "estimates were published already")
        for waiting in (self._waiting_obs, self._waiting_mesh):
            for old in [held for held in waiting if not stamp or held <= stamp]:
                del waiting[old]

    def _on_observation(self, msg: PointCloud2) -> None:
        stale = self.tracker.stale(stamp_to_ns(msg.header.stamp))
        if stale is not None:
            self._warn(f"dropped frame: {stale} ({self.tracker.dropped} dropped so far)")
            return
        try:
            decoded = decode_observation(msg)
        except MessageError as err:
            self._warn(f"dropped observation cloud: {err}")
            return
        if decoded.dropped:
            self._warn(f"observation: dropped {', '.join(decoded.dropped)}; "
                       f"using the {decoded.observation.indices.size} valid point(s)")
        if not self.estimator.needs_true_mesh:
            self._answer(msg, decoded.observation, None)
            return
        stamp = stamp_to_ns(msg.header.stamp)
        mesh = self._waiting_mesh.pop(stamp, None)
        if mesh is not None:
            self._answer(msg, decoded.observation, mesh)
        else:
            _remember(self._waiting_obs, stamp, (msg, decoded.observation))

    def _on_true_mesh(self, msg: PointCloud2) -> None:
        if not self.estimator.needs_true_mesh:
            return  # subscribed since an oracle ran; another method runs now
        try:
            mesh = decode_mesh(msg)
        except MessageError as err:
            self._warn(f"dropped true mesh: {err}")
            return
        stamp = stamp_to_ns(msg.header.stamp)
        waiting = self._waiting_obs.pop(stamp, None)
        if waiting is not None:
            self._answer(waiting[0], waiting[1], mesh)
        else:
            _remember(self._waiting_mesh, stamp, mesh)

    def _answer(self, msg: PointCloud2, observation: Observation, true_mesh: np.ndarray | None) -> None:
        try:
            result = self.tracker.on_observation(stamp_to_ns(msg.header.stamp), observation,
                                                 true_mesh, time.monotonic())
        except (ValueError, np.linalg.LinAlgError) as err:
            self._warn(f"no estimate for this observation: {err}")
            return
        except Exception as err:  # noqa: BLE001 - a plugin's bug drops the frame, not the node
            self._warn(f"no estimate for this observation: method {self.estimator.method} "
                       f"raised {type(err).__name__}: {err}")
            return
        self._pub.publish(encode_mesh(result.mesh, msg.header.stamp, self.frame_id,
                                      result.covariance, result.modes))
        report = EstimateReport(points=int(observation.indices.size),
                                discounted=result.discounted, fused=self.tracker.fused_last,
                                frames=max(1, self.tracker.frames), dropped=self.tracker.dropped)
        self._diagnostics.publish(encode_estimate_report(report, msg.header.stamp, self.frame_id))
        self.get_logger().debug(f"stamp {stamp_to_ns(msg.header.stamp)}: {report.discounted} of "
                                f"{report.points} point(s) discounted"
                                + (", fused prior" if report.fused else ""))


def _remember(waiting: OrderedDict, stamp: int, value) -> None:
    """Keep the latest PENDING_STEPS unmatched halves of a step; older ones are dropped."""
    waiting[stamp] = value
    while len(waiting) > PENDING_STEPS:
        waiting.popitem(last=False)


def main(args: list[str] | None = None) -> None:
    ros_node.spin_node(EstimatorNode, args, name=NODE_NAME)


if __name__ == "__main__":
    main()
