"""The graph's parameters: one ROS 2 params-file block per node, read, overridden and merged
so the values several nodes must share agree. No rclpy; used by graph, experiment and report.

Every function returns a new dict; the input is never changed.
"""
from __future__ import annotations

import copy
import hashlib
from pathlib import Path
from typing import Any

import yaml

from .study import FUSE_OFF, FUSE_ON, ROBUST_OFF, ROBUST_ON, SENSOR_FAULTS, Condition

DEFAULT_PARAMS = Path(__file__).resolve().parent / "config" / "graph.yaml"
SIM, ESTIMATOR, PLANNER, RUNNER = "tissue_sim", "tissue_estimator", "tissue_planner", "tissue_runner"
NODE_NAMES = {"sim": SIM, "estimator": ESTIMATOR, "planner": PLANNER, "runner": RUNNER}
"""Role -> node name: the name of the node's block in a params file."""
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
PARAMS_FILE = "params.yaml"
"""The merged parameters of one run, written into its folder beside bag/ and metrics.json."""

Params = dict[str, Any]


def load_params(path: Path | None = None) -> Params:
    """A params file (default: the shipped graph.yaml). ``ValueError`` if it is not YAML or not
    a mapping of node blocks; ``OSError`` if it cannot be read."""
    path = Path(path or DEFAULT_PARAMS)
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as err:
        raise ValueError(f"{path}: not YAML: {err}") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ValueError(f"{path}: expected one block per node, got {type(data).__name__}")
    return data


def node_params(params: Params, node: str) -> dict[str, Any]:
    """The ``ros__parameters`` of ``node``, created if missing (``params`` is changed)."""
    return params.setdefault(node, {}).setdefault("ros__parameters", {})


def node_value(params: Params, node: str, key: str, default: Any = None) -> Any:
    """One parameter of one node, or ``default`` where the file does not set it."""
    block = params.get(node)
    values = block.get("ros__parameters") if isinstance(block, dict) else None
    return values.get(key, default) if isinstance(values, dict) else default


def with_overrides(params: Params, episodes: int | None = None, steps: int | None = None,
                   seed: int | None = None, scenario: str | None = None,
                   method: str | None = None, num_candidates: int | None = None) -> Params:
    """Copy of ``params`` with the given values set where they belong (None: left as is). The
    runner holds the shared ones; ``consistent`` passes them on to the other nodes."""
    params = copy.deepcopy(params)
    run = node_params(params, RUNNER)
    for key, value in (("episodes", episodes), ("steps", steps), ("seed", seed),
                       ("scenario", scenario)):
        if value is not None:
            run[key] = value
    if method:
        node_params(params, ESTIMATOR)["method"] = method
    if num_candidates:
        node_params(params, PLANNER)["num_candidates"] = num_candidates
    return params


def condition_params(base: Params, scenario: str, seed: int, episodes: int,
                     condition: Condition) -> Params:
    """Copy of ``base`` set up for one condition of the study, without a progress bar; its
    ``fuse``, ``robust`` and ``objective`` (where set) go into the estimator's and the
    planner's blocks, its ``sensor``'s faults into the simulator's, its ``samples`` into the
    planner's ``num_samples`` and ``top_k``."""
    params = with_overrides(base, episodes=episodes, steps=condition.steps, seed=seed,
                            scenario=scenario, method=condition.method,
                            num_candidates=condition.num_candidates)
    node_params(params, RUNNER)["progress"] = False
    if condition.fuse is not None:
        if condition.fuse not in (FUSE_ON, FUSE_OFF):
            raise ValueError(f"fuse must be {FUSE_ON!r} or {FUSE_OFF!r}, got {condition.fuse!r}")
        node_params(params, ESTIMATOR)[FUSE_PARAMETER] = condition.fuse == FUSE_ON
    if condition.objective is not None:
        node_params(params, PLANNER)[OBJECTIVE_PARAMETER] = condition.objective
    if condition.sensor is not None:
        if condition.sensor not in SENSOR_FAULTS:
            raise ValueError(f"sensor must be one of {sorted(SENSOR_FAULTS)}, got "
                             f"{condition.sensor!r}")
        node_params(params, SIM).update(SENSOR_FAULTS[condition.sensor])
    if condition.robust is not None:
        if condition.robust not in (ROBUST_ON, ROBUST_OFF):
            raise ValueError(f"robust must be {ROBUST_ON!r} or {ROBUST_OFF!r}, got "
                             f"{condition.robust!r}")
        node_params(params, ESTIMATOR)[ROBUST_PARAMETER] = condition.robust == ROBUST_ON
    if condition.samples is not None:
        node_params(params, PLANNER).update(dict.fromkeys(SAMPLES_PARAMETERS, condition.samples))
    return params


def consistent(params: Params, output: Path) -> Params:
    """Copy of ``params`` where the values several nodes must share are the runner's."""
    params = copy.deepcopy(params)
    node = {role: node_params(params, name) for role, name in NODE_NAMES.items()}
    run = node["runner"]
    run["output"] = str(output)
    scenario = run.setdefault("scenario", "paper")
    seed = run.setdefault("seed", 0)
    node["sim"].update(seed=seed, scenario=scenario, pulls_per_episode=run.setdefault("steps", 1))
    node["estimator"]["scenario"] = scenario
    # pca_map must assume the noise the simulator adds.
    node["estimator"]["noise_std"] = node["sim"].setdefault("noise_std", 0.02)
    return params


def write_params(params: Params, path: Path) -> None:
    path.write_text(yaml.safe_dump(params, sort_keys=False))


def run_params(folder: Path) -> Params:
    """The merged parameters a run folder was run with (its params.yaml); {} if it has none
    or they cannot be read."""
    try:
        return load_params(Path(folder) / PARAMS_FILE)
    except (OSError, ValueError):
        return {}


def parse_node_parameter(text: str) -> tuple[str, str, Any]:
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


def params_digest(params: Params) -> str:
    """sha256 of the parameters' content (key order aside): shards of one study must agree."""
    return hashlib.sha256(yaml.safe_dump(params, sort_keys=True).encode()).hexdigest()
