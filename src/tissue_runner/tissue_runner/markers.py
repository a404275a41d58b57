"""MarkerArray for viewers (Foxglove, RViz): true and estimated meshes, target, pull arrow.

Layout (namespace, id 0 each, frame ``tissue``): ``target`` LINE_STRIP (green),
``mesh_true`` LINE_LIST of the grid's edges (grey), ``mesh_estimate`` LINE_LIST (orange),
``pull`` ARROW from grasp to release (red). No rclpy here.

``step_markers`` builds the message (the reference); ``MarkerEncoder`` writes the same CDR
bytes for a raw publish without building its 7,000 ``Point`` messages and serializing them on
every step a viewer watches: per layout (which parts are present) it keeps one serialized
template and overwrites its stamps and point coordinates in place.
tests/runner/test_runner_units.py decodes them and compares them, field for field, with what
``serialize_message(step_markers(...))`` decodes to (the bytes themselves may differ in the CDR
padding, which rclpy's serializer leaves as it finds it).
"""
from __future__ import annotations

import struct

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point
from rclpy.serialization import serialize_message
from std_msgs.msg import ColorRGBA, Header
from visualization_msgs.msg import Marker, MarkerArray

from tissue_contract.codecs import MessageError, ns_to_stamp, stamp_to_ns
from tissue_contract.grid import COLS, ROWS
from tissue_contract.target import Target
from tissue_contract.topics import PULL_COMMAND_TOPIC, contract_name, resolve
from tissue_record.bag.steplog import StepLog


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


def _point_block(xy: np.ndarray, edges: bool) -> bytes:
    """CDR of ``_points``' Point sequence (x, y, z float64 each, z 0) without its length: the
    mesh's edge endpoints (``edges``) or the points as they are."""
    xy = np.asarray(xy).reshape(-1, 2)
    if edges:
        xy = xy[_EDGE_ENDPOINTS]
    block = np.zeros((xy.shape[0], 3), dtype="<f8")
    block[:, :2] = xy
    return block.tobytes()


_SENTINEL = Time(sec=0x5EADBEEF, nanosec=0x3ADC0FFE)
"""The templates' stamp, found and overwritten in each marker's header."""


class MarkerEncoder:
    """``serialize_message(step_markers(...))`` for one frame, fast (the same message)."""

    def __init__(self, frame_id: str) -> None:
        self.frame_id = frame_id
        self._templates: dict[tuple[Target, tuple[bool, ...]],
                              tuple[bytes, list[int], list[int]]] = {}

    def encode(self, stamp: Time, target: Target, true_mesh: np.ndarray | None,
               estimate: np.ndarray | None, pull: tuple[np.ndarray, np.ndarray] | None) -> bytes:
        """The CDR of ``step_markers(stamp, frame_id, target, true_mesh, estimate, pull)``."""
        parts = (true_mesh, estimate, None if pull is None else np.stack(pull))
        key = (target, tuple(part is not None for part in parts))
        if key not in self._templates:
            self._templates[key] = self._template(*key)
        template, point_offsets, stamp_offsets = self._templates[key]
        out = bytearray(template)
        for k, part in enumerate(parts):
            if part is not None:
                block = _point_block(part, edges=k < 2)
                out[point_offsets[k]:point_offsets[k] + len(block)] = block
        when = struct.pack("<iI", stamp.sec, stamp.nanosec)
        for offset in stamp_offsets:
            out[offset:offset + 8] = when
        return bytes(out)

    def _template(self, target: Target,
                  layout: tuple[bool, ...]) -> tuple[bytes, list[int], list[int]]:
        """A layout's CDR with distinct sentinel points; where each part's points and each
        stamp lie in it (every sentinel found exactly once, each stamp once per marker)."""
        count = ROWS * COLS
        sentinels = [1e3 + np.arange(2 * count, dtype=np.float64).reshape(ROWS, COLS, 2) * k
                     for k in (0.5, 0.75)] + [np.array([[-7.5, -8.5], [-9.5, -10.5]])]
        parts = [s if present else None for s, present in zip(sentinels, layout)]
        pull = None if parts[2] is None else (parts[2][0], parts[2][1])
        blob = serialize_message(step_markers(_SENTINEL, self.frame_id, target, parts[0],
                                              parts[1], pull))
        if blob[:2] != b"\x00\x01":
            raise RuntimeError("marker template: not little-endian CDR")
        offsets = [-1, -1, -1]
        for k, part in enumerate(parts):
            if part is not None:
                block = _point_block(part, edges=k < 2)
                offsets[k] = blob.find(block)
                if offsets[k] < 0 or blob.find(block, offsets[k] + 1) >= 0:
                    raise RuntimeError("marker template: the points are not where expected")
        mark = struct.pack("<iI", _SENTINEL.sec, _SENTINEL.nanosec)
        stamps, at = [], blob.find(mark)
        while at >= 0:
            stamps.append(at)
            at = blob.find(mark, at + 1)
        if len(stamps) != 4:
            raise RuntimeError(f"marker template: {len(stamps)} stamps where 4 markers are")
        return blob, offsets, stamps


class MarkerReplay:
    """The runner's markers regenerated from a replay: feed every replayed message to ``add``,
    which returns the step's markers (their CDR) after its pull command (once the target is
    known)."""

    def __init__(self, frame_id: str) -> None:
        self.frame_id = frame_id
        self.log = StepLog()
        self._encoder = MarkerEncoder(frame_id)

    def add(self, topic: str, msg: object) -> bytes | None:
        try:
            self.log.add(topic, msg)
        except MessageError:
            return None
        if contract_name(resolve(topic)) != PULL_COMMAND_TOPIC or self.log.target is None:
            return None
        stamp = stamp_to_ns(msg.header.stamp)  # type: ignore[attr-defined]
        log = self.log
        return self._encoder.encode(ns_to_stamp(stamp), log.target, log.true.get(stamp),
                                    log.estimates.get(stamp), log.pulls.get(stamp))
