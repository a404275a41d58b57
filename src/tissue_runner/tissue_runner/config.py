"""The runner's configuration: every parameter ``tissue-runner`` declares, as one typed, checked
dataclass, and the ``NODE.PARAM=VALUE`` entries it sets on other nodes. No rclpy: the node hands
its parameter declaration in (``RunnerConfig.declared``), tests build the dataclass directly.
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any

import yaml

from tissue_model.scenarios import DEFAULT_SCENARIO

from .loop import ON_FAILURE, FailurePolicy
from .precision import DEFAULT_COVARIANCE_BITS, DEFAULT_POSITION_BITS, FLOAT32_MANTISSA_BITS


NodeParameter = tuple[str, str, bool | int | float | str]
"""(node, parameter, value): one ``NODE.PARAM=VALUE`` entry."""
Declare = Callable[[str, Any, str], Any]
"""Declares one parameter (name, default, description) and returns its value
(``tissue_contract.runtime.ros_node.declare`` bound to a node)."""


@dataclass(frozen=True)
class RunnerConfig:
    """What one run of the runner does; checked on construction (``ValueError`` naming the
    value)."""

    output: Path
    episodes: int = 200
    steps: int = 1
    frames_per_step: int = 1
    seed: int = 0
    scenario: str = DEFAULT_SCENARIO
    step_timeout: float = 10.0
    policy: FailurePolicy = field(default_factory=FailurePolicy)
    final_grace: float = 1.0
    simulator_node: str = "tissue_sim"
    estimator_node: str = "tissue_estimator"
    planner_node: str = "tissue_planner"
    method: str = ""
    num_candidates: int = 0
    progress: bool = True
    sync: bool = True
    record_markers: bool = False
    record_modes: bool = False
    record_position_bits: int = DEFAULT_POSITION_BITS
    record_covariance_bits: int = DEFAULT_COVARIANCE_BITS
    startup_timeout: float = 30.0
    node_parameters: tuple[NodeParameter, ...] = ()
    first_episode: int = -1
    warm_up: bool = True

    def __post_init__(self) -> None:
        for name, bits in (("record_estimate_position_bits", self.record_position_bits),
                           ("record_estimate_covariance_bits", self.record_covariance_bits)):
            if not 0 <= bits <= FLOAT32_MANTISSA_BITS:
                raise ValueError(f"{name} must be in 0..{FLOAT32_MANTISSA_BITS}, got {bits}")
        if self.frames_per_step < 1:
            raise ValueError(f"frames_per_step must be >= 1, got {self.frames_per_step}")
        if self.steps < 1 or self.episodes < 0:
            raise ValueError(f"need steps >= 1 and episodes >= 0, got steps={self.steps}, "
                             f"episodes={self.episodes}")

    @classmethod
    def declared(cls, p: Declare) -> RunnerConfig:
        """Every parameter declared through ``p``, in the order the node has always declared
        them, with its description."""
        stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
        d = cls(output=Path())  # the defaults: every field's
        values: dict[str, Any] = dict(
            episodes=p("episodes", d.episodes, "number of episodes to run"),
            steps=p("steps", d.steps, "pulls per episode; the runner sets the simulator's "
                                "pulls_per_episode to it"),
            frames_per_step=p("frames_per_step", d.frames_per_step,
                              "frames the simulator publishes after each reset and pull (the plan "
                              "is asked on the last); the runner sets the simulator's "
                              "frames_per_step to it"),
            seed=p("seed", d.seed, "seed the simulator runs with (checked against its reset reply)"),
            scenario=p("scenario", d.scenario, "scenario the simulator runs (checked)"),
            output=Path(p("output", f"bags/run-{stamp}", "run folder: bag/ and metrics.json")),
            step_timeout=p("step_timeout", d.step_timeout, "seconds a step may take before it fails"),
            policy=FailurePolicy(
                on_failure=p("on_failure", d.policy.on_failure,
                             "after a failed episode: " + " | ".join(ON_FAILURE)),
                max_consecutive_failures=p("max_consecutive_failures", d.policy.max_consecutive_failures,
                                           "stop after this many failed episodes in a row, "
                                           "0 = never")),
            final_grace=p("final_grace", d.final_grace,
                          "seconds to wait for the estimate of an episode's last observation, so "
                          "the bag holds it"),
            simulator_node=p("simulator_node", d.simulator_node,
                             "node whose pulls_per_episode the runner sets (relative names are in "
                             "the runner's namespace)"),
            estimator_node=p("estimator_node", d.estimator_node,
                             "node whose `method` is recorded (empty: none is asked, `method` "
                             "is recorded)"),
            planner_node=p("planner_node", d.planner_node,
                           "node whose `num_candidates` is recorded (empty: none is asked, "
                           "`num_candidates` is recorded)"),
            method=p("method", d.method, "estimator method label, if the estimator node cannot be asked"),
            num_candidates=p("num_candidates", d.num_candidates,
                             "candidate count label, if the planner cannot be asked"),
            progress=p("progress", d.progress, "show a progress bar"),
            sync=p("sync", d.sync, "fsync the bag after every episode (survives a power cut, not "
                                 "only a killed runner)"),
            record_markers=p("record_markers", d.record_markers,
                             "record /tissue/markers too (a view of the recorded topics that about "
                             "doubles a bag; tissue-replay --markers regenerates them)"),
            record_modes=p("record_modes", d.record_modes,
                           "record the estimates' posterior modes too (the planner's input, "
                           "nothing the report reads, 72% of a gaussian step's bytes); without, "
                           "estimates are recorded with mean and covariance only"),
            record_position_bits=p(
                "record_estimate_position_bits", d.record_position_bits,
                "float32 mantissa bits the recorded estimates' x, y, z keep (23: exact; the true "
                "mesh is always recorded exactly, so exposures recompute from the bag)"),
            record_covariance_bits=p(
                "record_estimate_covariance_bits", d.record_covariance_bits,
                "float32 mantissa bits the recorded estimates' cov_xx, cov_xy, cov_yy keep "
                "(23: exact)"),
            startup_timeout=p("startup_timeout", d.startup_timeout,
                              "seconds to wait for the other nodes before the first episode"),
        )
        values["node_parameters"] = tuple(parse_node_parameter(entry) for entry in p(
            "node_parameters", [""],
            "NODE.PARAM=VALUE entries the runner sets on other nodes before its warm-up (the "
            "experiment switches a running estimator's method this way)") if entry)
        values["first_episode"] = p("first_episode", d.first_episode,
                                    "episode the recorded run starts (the simulator is rewound "
                                    "to it); -1: whichever the simulator runs next")
        values["warm_up"] = p("warm_up", d.warm_up,
                              "run one unrecorded episode until the whole loop answers, then "
                              "rewind the simulator to it (its next_episode) before the recorded "
                              "run")
        return cls(**values)


def parse_node_parameter(text: str) -> NodeParameter:
    """``NODE.PARAM=VALUE`` (the runner's ``node_parameters`` entries) as (node, parameter,
    value); the value is read as YAML (``true``, ``200``, ``0.5``, ``mean``). ``ValueError``
    naming the entry when it has no node, parameter or ``=``."""
    target, sep, value = text.partition("=")
    node, dot, name = target.partition(".")
    if not (sep and dot and node.strip() and name.strip()):
        raise ValueError(f"node parameter {text!r} is not NODE.PARAM=VALUE")
    try:
        parsed = yaml.safe_load(value) if value.strip() else ""
    except yaml.YAMLError as err:
        raise ValueError(f"node parameter {text!r}: value is not YAML: {err}") from None
    if not isinstance(parsed, (bool, int, float, str)):
        raise ValueError(f"node parameter {text!r}: value must be a bool, number or string")
    return node.strip(), name.strip(), parsed


def format_node_parameter(node: str, name: str, value: bool | int | float | str) -> str:
    """The ``NODE.PARAM=VALUE`` entry ``parse_node_parameter`` reads back as (node, name, value)."""
    text = yaml.safe_dump(value, default_flow_style=True).strip()
    return f"{node}.{name}={text.removesuffix('...').strip()}"
