"""MarkerArray for viewers (Foxglove, RViz): true and estimated meshes, target, pull arrow.

Layout (namespace, id 0 each, frame ``tissue``): ``target`` LINE_STRIP (green),
``mesh_true`` LINE_LIST of the grid's edges (grey), ``mesh_estimate`` LINE_LIST (orange),
``pull`` ARROW from grasp to release (red). No rclpy here.
"""
from __future__ import annotations

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point
from std_msgs.msg import ColorRGBA, Header
from visualization_msgs.msg import Marker, MarkerArray

from tissue_contract.codecs import MessageError, ns_to_stamp, stamp_to_ns
from tissue_contract.grid import COLS, ROWS
from tissue_contract.target import Target
from tissue_contract.topics import PULL_COMMAND_TOPIC, contract_name, resolve

from .steplog import StepLog


def _edges() -> np.ndarray:
    idx = np.arange(ROWS * COLS).reshape(ROWS, COLS)
    horizontal = np.stack([idx[:, :-1].ravel(), idx[:, 1:].ravel()], 1)
    vertical = np.stack([idx[:-1, :].ravel(), idx[1:, :].ravel()], 1)
    return np.concatenate([horizontal, vertical]).ravel()


_EDGE_ENDPOINTS = _edges()


def _points(xy: np.ndarray) -> list[Point]:
    return [Point(x=float(x), y=float(y), z=0.0) for x, y in xy]


def _marker(ns: str, kind: int, header: Header, rgba: tuple[float, float, float, float],
            width: float) -> Marker:
    m = Marker(header=header, ns=ns, id=0, type=kind, action=Marker.ADD)
    m.pose.orientation.w = 1.0
    m.scale.x = width
    m.color = ColorRGBA(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3])
    return m


def step_markers(stamp: Time, frame_id: str, target: Target, true_mesh: np.ndarray | None,
                 estimate: np.ndarray | None, pull: tuple[np.ndarray, np.ndarray] | None) -> MarkerArray:
    """Markers of one step; parts that are None are deleted so stale ones do not linger."""
    header = Header(stamp=stamp, frame_id=frame_id)
    markers = []
    outline = _marker("target", Marker.LINE_STRIP, header, (0.1, 0.8, 0.2, 1.0), 0.004)
    corners = target.corners()
    outline.points = _points(np.vstack([corners, corners[:1]]))
    markers.append(outline)
    for ns, mesh, rgba in (("mesh_true", true_mesh, (0.7, 0.7, 0.7, 0.8)),
                           ("mesh_estimate", estimate, (1.0, 0.55, 0.0, 0.8))):
        m = _marker(ns, Marker.LINE_LIST, header, rgba, 0.002)
        if mesh is None:
            m.action = Marker.DELETE
        else:
            m.points = _points(np.asarray(mesh).reshape(-1, 2)[_EDGE_ENDPOINTS])
        markers.append(m)
    arrow = _marker("pull", Marker.ARROW, header, (0.9, 0.1, 0.1, 1.0), 0.006)
    if pull is None:
        arrow.action = Marker.DELETE
    else:
        arrow.scale.y, arrow.scale.z = 0.014, 0.02
        arrow.points = _points(np.stack(pull))
    markers.append(arrow)
    return MarkerArray(markers=markers)


class MarkerReplay:
    """The runner's markers regenerated from a replay: feed every replayed message to ``add``,
    which returns the step's markers after its pull command (once the target is known)."""

    def __init__(self, frame_id: str) -> None:
        self.frame_id = frame_id
        self.log = StepLog()

    def add(self, topic: str, msg: object) -> MarkerArray | None:
        try:
            self.log.add(topic, msg)
        except MessageError:
            return None
        if contract_name(resolve(topic)) != PULL_COMMAND_TOPIC or self.log.target is None:
            return None
        stamp = stamp_to_ns(msg.header.stamp)  # type: ignore[attr-defined]
        log = self.log
        return step_markers(ns_to_stamp(stamp), self.frame_id, log.target, log.true.get(stamp),
                            log.estimates.get(stamp), log.pulls.get(stamp))
