"""Condition to parameters: the study's shipped graph parameters (``config/graph.yaml``), a
condition's values set into the nodes' blocks, and the values several nodes must share made to
agree. No rclpy; used by the launchers, the experiment and the report.

Every function returns a new dict; the input is never changed.
"""
from __future__ import annotations

import copy
from pathlib import Path

from tissue_model.observation import NOISE_STD
from tissue_runner.config import RunnerConfig
from tissue_record.params_file import (ESTIMATOR_NODE, NODE_NAMES, PLANNER_NODE, RUNNER_NODE, SIM_NODE,
                                       Params, node_params, read_params)

from .study import (CAMERA_ON, FUSE_OFF, FUSE_ON, ROBUST_OFF, ROBUST_ON, SENSOR_FAULTS,
                    Condition, condition_episodes)


DEFAULT_PARAMS = Path(__file__).resolve().parent / "config" / "graph.yaml"
"""The graph's shipped parameters, every node's block."""
FUSE_PARAMETER = "fuse_pulls"
"""The estimator node's parameter a condition's ``fuse`` sets."""
OBJECTIVE_PARAMETER = "objective"
"""The planner node's parameter a condition's ``objective`` sets. A node that does not declare
a parameter of its params-file block ignores it (rclpy keeps undeclared overrides unused), so
a condition can name a parameter an older node does not know yet."""
ROBUST_PARAMETER = "robust"
"""The estimator node's parameter a condition's ``robust`` sets."""
SAMPLES_PARAMETERS = ("num_samples", "top_k")
"""The planner node's parameters a condition's ``samples`` sets (both to it)."""
FRAMES_PARAMETER = "frames_per_step"
"""The runner's parameter a condition's ``frames`` sets (it sets the simulator's)."""


def load_params(path: Path | None = None) -> Params:
    """A params file, by default the shipped graph.yaml (``params_file.read_params``)."""
    return read_params(Path(path or DEFAULT_PARAMS))


def with_overrides(params: Params, episodes: int | None = None, steps: int | None = None,
                   seed: int | None = None, scenario: str | None = None,
                   method: str | None = None, num_candidates: int | None = None,
                   frames_per_step: int | None = None) -> Params:
    """Copy of ``params`` with the given values set where they belong (None: left as is). The
    runner holds the shared ones; ``consistent`` passes them on to the other nodes."""
    params = copy.deepcopy(params)
    run = node_params(params, RUNNER_NODE)
    for key, value in (("episodes", episodes), ("steps", steps), ("seed", seed),
                       ("scenario", scenario), ("frames_per_step", frames_per_step)):
        if value is not None:
            run[key] = value
    if method:
        node_params(params, ESTIMATOR_NODE)["method"] = method
    if num_candidates:
        node_params(params, PLANNER_NODE)["num_candidates"] = num_candidates
    return params



def condition_params(base: Params, scenario: str, seed: int, episodes: int,
                     condition: Condition) -> Params:
    """Copy of ``base`` set up for one condition of the study (``study.condition_episodes`` of its
    ``episodes``), without a progress bar; its
    ``fuse``, ``robust`` and ``objective`` (where set) go into the estimator's and the
    planner's blocks, its ``sensor``'s faults into the simulator's, its ``samples``
    (``study.STUDY_SAMPLES`` where it sets none) into the planner's ``num_samples`` and
    ``top_k``, its ``frames`` into the runner's
    ``frames_per_step``, its ``observed``, ``noise`` and ``camera`` into the simulator's
    ``num_observed``, ``noise_std`` and ``camera`` (each a session of its own: the simulator
    reads them at start-up)."""
    params = with_overrides(base, episodes=condition_episodes(condition, episodes),
                            steps=condition.steps, seed=seed,
                            scenario=scenario, method=condition.method,
                            num_candidates=condition.num_candidates)
    node_params(params, RUNNER_NODE)["progress"] = False
    if condition.fuse is not None:
        if condition.fuse not in (FUSE_ON, FUSE_OFF):
            raise ValueError(f"fuse must be {FUSE_ON!r} or {FUSE_OFF!r}, got {condition.fuse!r}")
        node_params(params, ESTIMATOR_NODE)[FUSE_PARAMETER] = condition.fuse == FUSE_ON
    if condition.objective is not None:
        node_params(params, PLANNER_NODE)[OBJECTIVE_PARAMETER] = condition.objective
    if condition.sensor is not None:
        if condition.sensor not in SENSOR_FAULTS:
            raise ValueError(f"sensor must be one of {sorted(SENSOR_FAULTS)}, got "
                             f"{condition.sensor!r}")
        node_params(params, SIM_NODE).update(SENSOR_FAULTS[condition.sensor])
    if condition.robust is not None:
        if condition.robust not in (ROBUST_ON, ROBUST_OFF):
            raise ValueError(f"robust must be {ROBUST_ON!r} or {ROBUST_OFF!r}, got "
                             f"{condition.robust!r}")
        node_params(params, ESTIMATOR_NODE)[ROBUST_PARAMETER] = condition.robust == ROBUST_ON
    node_params(params, PLANNER_NODE).update(dict.fromkeys(SAMPLES_PARAMETERS,
                                                      condition.search_samples))
    if condition.frames is not None:
        node_params(params, RUNNER_NODE)[FRAMES_PARAMETER] = condition.frames
    sim = node_params(params, SIM_NODE)
    if condition.observed is not None:
        sim["num_observed"] = condition.observed
    if condition.noise is not None:  # ``consistent`` gives the estimator the same noise_std
        sim["noise_std"] = condition.noise
    if condition.camera is not None:
        if condition.camera != CAMERA_ON:
            raise ValueError(f"camera must be {CAMERA_ON!r}, got {condition.camera!r}")
        sim["camera"] = True
    return params



def consistent(params: Params, output: Path) -> Params:
    """Copy of ``params`` where the values several nodes must share are the runner's (its
    seed and scenario, the simulator's noise_std for the estimator)."""
    params = copy.deepcopy(params)
    node = {role: node_params(params, name) for role, name in NODE_NAMES.items()}
    run = node["runner"]
    run["output"] = str(output)
    default = RunnerConfig(output=Path(output))
    scenario = run.setdefault("scenario", default.scenario)
    seed = run.setdefault("seed", default.seed)
    # The episode's shape (steps, frames per step) is the runner's alone: it sets the
    # simulator's pulls_per_episode and frames_per_step itself before its first reset.
    node["sim"].update(seed=seed, scenario=scenario)
    node["estimator"]["scenario"] = scenario
    # pca_map must assume the noise the simulator adds.
    node["estimator"]["noise_std"] = node["sim"].setdefault("noise_std", NOISE_STD)
    return params
