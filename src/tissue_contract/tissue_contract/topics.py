"""Topic, service and frame names of the wire contract (no rclpy, so offline tools share them).

Names are relative, as in ROS 2 packages: in the default namespace they resolve to
``/tissue/...``, and ``--ros-args -r __ns:=/left_arm`` moves a node's names to
``/left_arm/tissue/...``, so several graphs share one DDS domain. Bags record the resolved
names (``resolve``); ``contract_name`` maps a recorded name back to the contract's.
"""
from __future__ import annotations

FRAME_ID = "tissue"

OBSERVATION_TOPIC = "tissue/observation"
MESH_TRUE_TOPIC = "tissue/mesh_true"
MESH_ESTIMATE_TOPIC = "tissue/mesh_estimate"
PULL_COMMAND_TOPIC = "tissue/pull_command"
PULL_EXECUTED_TOPIC = "tissue/pull_executed"
RESET_BELIEF_TOPIC = "tissue/reset_belief"
PLAN_REQUEST_TOPIC = "tissue/plan_request"
TARGET_TOPIC = "tissue/target"
MARKERS_TOPIC = "tissue/markers"
ESTIMATE_DIAGNOSTICS_TOPIC = "tissue/estimate_diagnostics"
RESET_SERVICE = "tissue/reset"

CONTRACT_NAMES = (OBSERVATION_TOPIC, MESH_TRUE_TOPIC, MESH_ESTIMATE_TOPIC, PULL_COMMAND_TOPIC,
                  PULL_EXECUTED_TOPIC, RESET_BELIEF_TOPIC, PLAN_REQUEST_TOPIC, TARGET_TOPIC,
                  MARKERS_TOPIC, ESTIMATE_DIAGNOSTICS_TOPIC, RESET_SERVICE)


def resolve(name: str, namespace: str = "/") -> str:
    """The absolute name a relative ``name`` has in ``namespace`` (absolute names stay)."""
    if name.startswith("/"):
        return name
    return f"{namespace.rstrip('/')}/{name}"


def contract_name(resolved: str) -> str | None:
    """The contract's name of a resolved topic or service name in any namespace, e.g.
    ``/left_arm/tissue/mesh_true`` -> ``MESH_TRUE_TOPIC``; None for a name not in the contract."""
    for name in CONTRACT_NAMES:
        tail = "/" + name.lstrip("/")
        if resolved == tail or resolved.endswith(tail):
            return name
    return None
