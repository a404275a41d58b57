"""Outside nodes in the study: an estimator or a planner of the user's own (another package,
another language), started by a command instead of the built-in node (``tissue-experiment
--estimator-command CMD --estimator-name NAME``, ``--planner-command`` / ``--planner-name``).

An outside node declares no parameter the study needs, and the study sets none on it: its
conditions' runner records NAME as the method (or the planner) instead of asking the node, and
sets no run-time parameter of that role (``graphs.session``). The command runs with the
session's environment (its ``ROS_DOMAIN_ID``, localhost discovery) and, where the graph has a
namespace, ``--ros-args -r __ns:=NS`` appended. An outside estimator's conditions are NAME's
main conditions (1 and 2 steps); an outside planner's are ``study.BEST_METHOD``'s main
conditions planned by NAME (``Condition.planner``). No rclpy here.
"""
from __future__ import annotations

import shlex
from dataclasses import dataclass, field
from typing import Any

from tissue_record.params_file import ESTIMATOR_NODE, PLANNER_NODE, RUNNER_NODE, Params, node_params

from .study import BEST_METHOD, STEP_COUNTS, Condition, main_condition


class OutsideNodeError(RuntimeError):
    """An outside node's command that did not start, died, or never answered: one line naming
    the command."""


@dataclass(frozen=True)
class OutsideNodes:
    """The study's outside nodes: name -> command, per role."""

    estimators: dict[str, str] = field(default_factory=dict)
    planners: dict[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for role, named in (("estimator", self.estimators), ("planner", self.planners)):
            for name, command in named.items():
                if not name.isidentifier():
                    raise ValueError(f"--{role}-name {name!r}: a name is an identifier "
                                     "(letters, digits, underscores)")
                try:
                    words = shlex.split(command)
                except ValueError as err:
                    raise ValueError(f"--{role}-command {command!r}: {err}") from None
                if not words:
                    raise ValueError(f"--{role}-command for {name!r} is empty")

    def conditions(self) -> list[Condition]:
        """Their conditions, in the study's order (steps, then name)."""
        return ([main_condition(name, s) for s in STEP_COUNTS for name in self.estimators]
                + [Condition(BEST_METHOD, s, planner=name) for s in STEP_COUNTS
                   for name in self.planners])

    def commands(self, condition: Condition) -> dict[str, str]:
        """Role (``estimator`` / ``planner``) -> the command that plays it in ``condition``;
        {} where the built-in nodes do."""
        out = {}
        if condition.method in self.estimators:
            out["estimator"] = self.estimators[condition.method]
        if condition.planner is not None:
            if condition.planner not in self.planners:
                raise ValueError(f"condition {condition.name}: no --planner-command for "
                                 f"{condition.planner!r}")
            out["planner"] = self.planners[condition.planner]
        return out

    def as_dict(self) -> dict[str, Any]:
        return {"estimators": dict(self.estimators), "planners": dict(self.planners)}

    @classmethod
    def from_dict(cls, stored: dict[str, Any] | None) -> OutsideNodes:
        stored = stored or {}
        return cls(dict(stored.get("estimators", {})), dict(stored.get("planners", {})))


NODE_PARAMETER = {"estimator": "estimator_node", "planner": "planner_node"}
"""The runner's parameter naming the node of a role it asks and sets parameters on."""


def outside_params(params: Params, roles: dict[str, str]) -> Params:
    """``params`` (a condition's, changed in place and returned) for outside nodes in
    ``roles``: the runner asks no node of those roles (its ``estimator_node`` / ``planner_node``
    empty) and records the estimator's method (the outside name) and the planner's candidates
    from the condition instead."""
    run = node_params(params, RUNNER_NODE)
    for role in roles:
        run[NODE_PARAMETER[role]] = ""
    if "estimator" in roles:
        run["method"] = node_params(params, ESTIMATOR_NODE)["method"]
    if "planner" in roles:
        run["num_candidates"] = node_params(params, PLANNER_NODE)["num_candidates"]
    return params


def outside_command(command: str, namespace: str | None = None) -> list[str]:
    """The command line an outside node is started with."""
    words = shlex.split(command)
    return words + (["--ros-args", "-r", f"__ns:={namespace}"] if namespace else [])


def describe(role: str, command: str) -> str:
    """How a line names an outside node: ``estimator command 'CMD'``."""
    return f"{role} command {command!r}"
