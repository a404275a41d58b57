"""Params files: one ROS 2 params-file block per node (``<node>: {ros__parameters: {...}}``),
read, written, looked into and digested. No rclpy; the study's defaults and its
condition-to-parameters rules are ``tissue_study.configure``.

Every function that returns parameters returns a new dict unless it says otherwise.
"""
from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any

import yaml

from .layout import PARAMS_FILE

SIM_NODE, ESTIMATOR_NODE = "tissue_sim", "tissue_estimator"
PLANNER_NODE, RUNNER_NODE = "tissue_planner", "tissue_runner"
NODE_NAMES = {"sim": SIM_NODE, "estimator": ESTIMATOR_NODE, "planner": PLANNER_NODE, "runner": RUNNER_NODE}
"""Role -> node name: the name of the node's block in a params file."""

Params = dict[str, Any]


def read_params(path: Path) -> Params:
    """A params file. ``ValueError`` if it is not YAML or not
    a mapping of node blocks; ``OSError`` if it cannot be read."""
    path = Path(path)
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



def node_block(params: Params, node: str) -> dict[str, Any]:
    """The ``ros__parameters`` of ``node``, empty where the file has none (``params`` is not
    changed)."""
    block = params.get(node)
    values = block.get("ros__parameters") if isinstance(block, dict) else None
    return values if isinstance(values, dict) else {}


def node_value(params: Params, node: str, key: str, default: Any = None) -> Any:
    """One parameter of one node, or ``default`` where the file does not set it."""
    return node_block(params, node).get(key, default)



def write_params(params: Params, path: Path) -> None:
    path.write_text(yaml.safe_dump(params, sort_keys=False))



def run_params(folder: Path) -> Params:
    """The merged parameters a run folder was run with (its params.yaml); {} if it has none
    or they cannot be read."""
    try:
        return read_params(Path(folder) / PARAMS_FILE)
    except (OSError, ValueError):
        return {}



def params_digest(params: Params) -> str:
    """sha256 of the parameters' content (key order aside): shards of one study must agree."""
    return hashlib.sha256(yaml.safe_dump(params, sort_keys=True).encode()).hexdigest()
