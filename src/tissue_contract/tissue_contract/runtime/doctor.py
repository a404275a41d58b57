"""``tissue-doctor``: what a graph has and what it lacks, for one namespace, in plain words.

There is no ``ros2 node list`` / ``ros2 topic info`` here (no ros2cli wheels), so this says it:
each contract topic with its publishers and subscribers (node names, QoS), the publisher and
subscriber pairs whose QoS never match, and the roles nothing plays (``roles``: "no planner:
nothing publishes /tissue/pull_command (it answers /tissue/plan_request)"), else "nothing is
missing". It listens ``--wait`` seconds first (discovery of a running graph takes up to 3 s).
Exit status 0 when no role is missing (the runner is optional), 1 otherwise.
"""
from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Mapping, Sequence

from .. import topics
from ..roles import ROLES, Endpoint, Endpoints, missing_line, missing_roles, qos_mismatches

DEFAULT_WAIT = 3.0
"""Seconds to listen before reporting: a new participant is discovered within about 3 s."""


def report(graph: Mapping[str, Endpoints], namespace: str = "/") -> list[str]:
    """``tissue-doctor``'s lines: each contract topic with its publishers and subscribers,
    the QoS mismatches, then the missing roles (or that none is missing)."""
    lines = [f"namespace {namespace}:"]
    problems: list[str] = []
    for name in topics.CONTRACT_NAMES:
        if name == topics.RESET_SERVICE:
            continue
        topic = topics.resolve(name, namespace)
        found = graph.get(topic, Endpoints())
        lines.append(f"  {topic}: publishers {_nodes(found.publishers)}; "
                     f"subscribers {_nodes(found.subscribers)}")
        problems += qos_mismatches(topic, found)
    missing = missing_roles(graph, namespace)
    problems += [missing_line(role, namespace) for role in missing if not role.optional]
    if not problems:
        lines.append("nothing is missing")
    return lines + problems + [missing_line(role, namespace) for role in missing if role.optional]


def _nodes(endpoints: Sequence[Endpoint]) -> str:
    return ", ".join(f"{e.node} [{e.qos}]" for e in endpoints) or "none"


def main(argv: list[str] | None = None) -> None:
    import rclpy
    from rclpy.utilities import remove_ros_args

    from . import discovery  # rclpy: imported when the command runs, not with the module

    argv = list(sys.argv if argv is None else argv)
    parser = argparse.ArgumentParser(prog="tissue-doctor", description=__doc__.split("\n")[0])
    parser.add_argument("--namespace", default="/",
                        help="the graph's namespace, e.g. /left_arm (default: /)")
    parser.add_argument("--wait", type=float, default=DEFAULT_WAIT,
                        help=f"seconds to listen before reporting (default {DEFAULT_WAIT:g})")
    args = parser.parse_args(remove_ros_args(argv)[1:])
    namespace = topics.resolve(args.namespace.strip("/"), "/") if args.namespace != "/" else "/"
    rclpy.init(args=argv)
    node = rclpy.create_node("tissue_doctor", start_parameter_services=False)
    try:
        time.sleep(max(0.0, args.wait))  # discovery runs in DDS's own threads
        graph = discovery.graph_endpoints(node, namespace)
        print("\n".join(report(graph, namespace)), flush=True)
        required = [r for r in ROLES if not r.optional]
        missing = missing_roles(graph, namespace, required)
    except KeyboardInterrupt:
        sys.exit(130)
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    sys.exit(1 if missing else 0)


if __name__ == "__main__":
    main()
