"""Reading and setting other nodes' parameters through their parameter services (ROS plumbing).

Node names resolve like topics: a relative name (``tissue_sim``) is the node of that name in
the caller's namespace, so a runner under ``/left_arm`` asks ``/left_arm/tissue_sim``.
"""
from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from rcl_interfaces.msg import ParameterType
from rcl_interfaces.srv import GetParameters, SetParameters
from rclpy.node import Node
from rclpy.parameter import Parameter


SpinUntil = Callable[[Callable[[], bool], float], bool]
"""Spin the caller's executor until the condition holds (True) or the timeout passes (False)."""

RESEND_AFTER = 1.5
"""Seconds to wait for a parameter service's reply before sending the request again."""

_VALUE_FIELD = {ParameterType.PARAMETER_BOOL: "bool_value",
                ParameterType.PARAMETER_INTEGER: "integer_value",
                ParameterType.PARAMETER_DOUBLE: "double_value",
                ParameterType.PARAMETER_STRING: "string_value"}


class RemoteParameters:
    """Get and set single parameters of other nodes, each call bounded by ``timeout``."""

    def __init__(self, node: Node, spin_until: SpinUntil, timeout: float = 5.0) -> None:
        self._node = node
        self._spin_until = spin_until
        self.timeout = timeout
        # One client per service, kept: a new one must be discovered again (0.1-0.5 s each).
        self._clients: dict[str, Any] = {}

    def exists(self, node_name: str) -> bool:
        """Whether the graph has the node (the caller has waited for discovery)."""
        namespace, _, name = node_name.rpartition("/")
        if not node_name.startswith("/"):
            own = self._node.get_namespace().rstrip("/")
            namespace = f"{own}/{namespace}" if namespace else own
        return (name, namespace or "/") in self._node.get_node_names_and_namespaces()

    def _call(self, srv_type, node_name: str, service: str, request):
        # A node's name can reach the graph a moment after its topics do.
        if not self._spin_until(lambda: self.exists(node_name), self.timeout):
            return None
        name = f"{node_name}/{service}"
        client = self._clients.get(name)
        if client is None:
            client = self._clients[name] = self._node.create_client(srv_type, name)
        if not self._spin_until(client.service_is_ready, self.timeout):
            return None
        # Sent again while no reply comes: Fast DDS drops a reply when the server has not yet
        # matched this client's reply reader (it waits 100 ms), though the service is ready.
        # Getting or setting a parameter to one value may be repeated.
        deadline = time.monotonic() + self.timeout
        while True:
            future = client.call_async(request)
            wait = min(RESEND_AFTER, max(deadline - time.monotonic(), 0.0))
            if self._spin_until(future.done, wait):
                return future.result()
            client.remove_pending_request(future)
            if time.monotonic() >= deadline:
                return None

    def get(self, node_name: str, name: str) -> bool | int | float | str | None:
        """The parameter's value, or None if the node does not answer or lacks it."""
        result = self._call(GetParameters, node_name, "get_parameters",
                            GetParameters.Request(names=[name]))
        if result is None or not result.values:
            return None
        value = result.values[0]
        field = _VALUE_FIELD.get(value.type)
        return getattr(value, field) if field else None

    def set(self, node_name: str, name: str, value: bool | int | float | str) -> str | None:
        """Set the parameter; None on success, else why it was not set."""
        request = SetParameters.Request(parameters=[Parameter(name, value=value).to_parameter_msg()])
        result = self._call(SetParameters, node_name, "set_parameters", request)
        if result is None:
            return (f"{node_name} did not answer on its parameter service within "
                    f"{self.timeout:.1f} s" if self.exists(node_name) else f"no node {node_name}")
        outcome = result.results[0]
        return None if outcome.successful else (outcome.reason or "refused")
