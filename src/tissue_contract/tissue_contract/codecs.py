"""Message codecs: numpy arrays <-> common_interfaces messages, with strict input checks. The
estimator's report and the reset reply are ``reports``' (re-exported here).

No ``rclpy`` here, only message classes, so codecs are unit-tested without a ROS graph.
Decoders raise ``MessageError`` with a reason a human can act on.
"""
from __future__ import annotations

import array
import re
from dataclasses import dataclass, field

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point32, PolygonStamped, PoseStamped
from nav_msgs.msg import Path
from sensor_msgs.msg import PointCloud2, PointField
from std_msgs.msg import Header

from .target import Target
from .grid import COLS, DTYPE, NUM_VERTICES, ROWS
from .observation import Observation
from .reports import (ESTIMATE_STATUS_NAME, EstimateReport, ResetReply, decode_estimate_report,
                      decode_reset_reply, encode_estimate_report, encode_reset_reply)
from .stamps import MessageError, ns_to_stamp, stamp_to_ns

__all__ = ["ESTIMATE_STATUS_NAME", "EstimateReport", "MessageError", "ResetReply",
           "decode_estimate_report", "decode_reset_reply", "encode_estimate_report",
           "encode_reset_reply", "ns_to_stamp", "stamp_to_ns"]


def _header(stamp: Time, frame_id: str) -> Header:
    return Header(stamp=stamp, frame_id=frame_id)


def _bytes_of(values: np.ndarray) -> array.array:
    data = array.array("B")
    data.frombytes(np.ascontiguousarray(values).data.cast("B"))
    return data


def _xyz_fields() -> list[PointField]:
    return [PointField(name=n, offset=4 * i, datatype=PointField.FLOAT32, count=1)
            for i, n in enumerate("xyz")]


_OBS_DTYPE = np.dtype({"names": ["x", "y", "z", "vertex_index"],
                       "formats": ["<f4", "<f4", "<f4", "<u4"],
                       "offsets": [0, 4, 8, 12], "itemsize": 16})


def _observation_fields() -> list[PointField]:
    return _xyz_fields() + [PointField(name="vertex_index", offset=12,
                                       datatype=PointField.UINT32, count=1)]


def encode_observation(obs: Observation, stamp: Time, frame_id: str) -> PointCloud2:
    """Observed vertices as an unorganised cloud: x, y, z (=0) FLOAT32 and vertex_index UINT32."""
    m = obs.indices.shape[0]
    rec = np.zeros(m, dtype=_OBS_DTYPE)
    rec["x"], rec["y"] = obs.points[:, 0], obs.points[:, 1]
    rec["vertex_index"] = obs.indices
    return PointCloud2(header=_header(stamp, frame_id), height=1, width=m, fields=_observation_fields(),
                       is_bigendian=False, point_step=16, row_step=16 * m,
                       data=_bytes_of(rec), is_dense=True)


COVARIANCE_FIELDS = ("cov_xx", "cov_xy", "cov_yy")
"""Per-vertex 2x2 covariance of an estimate, FLOAT32 after x, y, z (offsets 12, 16, 20)."""


def mode_fields(rank: int) -> list[str]:
    """The names of ``rank`` posterior modes' fields: mode0_x, mode0_y, mode1_x, ..."""
    return [f"mode{j}_{axis}" for j in range(rank) for axis in "xy"]


def encode_mesh(state: np.ndarray, stamp: Time, frame_id: str,
                covariance: np.ndarray | None = None,
                modes: np.ndarray | None = None) -> PointCloud2:
    """A full mesh as an organised ROWS x COLS cloud (row-major like the grid), x, y, z FLOAT32;
    with ``covariance`` (ROWS, COLS, 3) also cov_xx, cov_xy, cov_yy FLOAT32 after them, and with
    ``modes`` (r, ROWS, COLS, 2) (needs ``covariance``) the r posterior modes as mode{j}_x,
    mode{j}_y FLOAT32 after those (offsets 24 + 8 j, 28 + 8 j), so a reader that only knows
    x, y, z (or x, y, z and the covariance) still decodes it."""
    if modes is not None and covariance is None:
        raise ValueError("posterior modes go on the wire after the covariance: give both")
    rank = 0 if modes is None else int(np.shape(modes)[0])
    width = 3 if covariance is None else 6 + 2 * rank
    values = np.zeros((ROWS, COLS, width), dtype="<f4")
    values[..., :2] = state
    fields = _xyz_fields()
    if covariance is not None:
        values[..., 3:6] = np.asarray(covariance, dtype=np.float32).reshape(ROWS, COLS, 3)
        fields += [PointField(name=n, offset=12 + 4 * i, datatype=PointField.FLOAT32, count=1)
                   for i, n in enumerate(COVARIANCE_FIELDS + tuple(mode_fields(rank)))]
    if rank:
        m = np.asarray(modes, dtype=np.float32).reshape(rank, ROWS, COLS, 2)
        values[..., 6:] = np.moveaxis(m, 0, 2).reshape(ROWS, COLS, 2 * rank)
    return PointCloud2(header=_header(stamp, frame_id), height=ROWS, width=COLS,
                       fields=fields, is_bigendian=False, point_step=4 * width,
                       row_step=4 * width * COLS, data=_bytes_of(values), is_dense=True)


_NUMPY_OF_DATATYPE = {PointField.INT8: "i1", PointField.UINT8: "u1", PointField.INT16: "i2",
                      PointField.UINT16: "u2", PointField.INT32: "i4", PointField.UINT32: "u4",
                      PointField.FLOAT32: "f4", PointField.FLOAT64: "f8"}


def cloud_records(msg: PointCloud2, required: dict[str, int],
                  allow_empty: bool = False) -> np.ndarray:
    """View a cloud's data as records with the required fields; MessageError if it can't
    (a cloud without points too, unless ``allow_empty``). The structure's checks: the batch
    decoders (``tissue_record.bag.batch_decode``) run them on one cloud of each layout and view all
    clouds of that layout with the dtype it returns."""
    if msg.is_bigendian:
        raise MessageError("big-endian clouds are not supported")
    fields = {f.name: f for f in msg.fields}
    for name, datatype in required.items():
        f = fields.get(name)
        if f is None:
            raise MessageError(f"missing field {name!r} (has: {sorted(fields) or 'none'})")
        if f.datatype != datatype or f.count != 1:
            raise MessageError(f"field {name!r} has datatype {f.datatype} x{f.count}, "
                               f"expected {datatype} x1")
    n = int(msg.width) * int(msg.height)
    if n == 0 and not allow_empty:
        raise MessageError("cloud has no points")
    step = int(msg.point_step)
    need = max(fields[name].offset + 4 for name in required)
    if step < need:
        raise MessageError(f"point_step {step} too small for its fields")
    if int(msg.row_step) != step * int(msg.width) or len(msg.data) != int(msg.row_step) * int(msg.height):
        raise MessageError(f"data length {len(msg.data)} does not match "
                           f"{msg.height} x {msg.width} points of {step} bytes")
    dtype = np.dtype({"names": list(required),
                      "formats": ["<" + _NUMPY_OF_DATATYPE[required[k]] for k in required],
                      "offsets": [fields[k].offset for k in required], "itemsize": step})
    return np.frombuffer(memoryview(msg.data), dtype=dtype, count=n)


@dataclass(frozen=True)
class DecodedObservation:
    """An observation reduced to its valid points, with what was removed and why."""

    observation: Observation
    dropped: list[str] = field(default_factory=list)


OBSERVATION_FIELDS = {"x": PointField.FLOAT32, "y": PointField.FLOAT32,
                       "vertex_index": PointField.UINT32}


def decode_observation(msg: PointCloud2) -> DecodedObservation:
    """Read an observation cloud.

    A cloud with zero points (width x height = 0, no data) but the observation's fields is a
    valid "nothing seen" (a blind step): an empty ``Observation``, which the estimators answer
    with their prior. Whole-cloud faults (missing x/y/vertex_index, other datatypes,
    big-endian, more points than vertices, inconsistent sizes) raise ``MessageError``. Point
    faults (non-finite coordinates, index >= NUM_VERTICES, a repeated index: the first
    occurrence is kept) drop those points and are listed in ``dropped``; if a cloud had points
    and none survives, ``MessageError`` (a sensor that saw nothing sends no points).
    """
    n = int(msg.width) * int(msg.height)
    if n > NUM_VERTICES:
        raise MessageError(f"cloud has {n} points, more than the {NUM_VERTICES} vertices")
    rec = cloud_records(msg, OBSERVATION_FIELDS, allow_empty=True)
    points = np.stack([rec["x"], rec["y"]], axis=1).astype(DTYPE)
    indices = rec["vertex_index"].astype(np.int64)
    dropped = []
    keep = np.isfinite(points).all(axis=1)
    if not keep.all():
        dropped.append(f"{int((~keep).sum())} non-finite point(s)")
    in_range = indices < NUM_VERTICES
    if not in_range.all():
        dropped.append(f"{int((~in_range).sum())} vertex_index >= {NUM_VERTICES}")
    keep &= in_range
    # Among the usable points, the first occurrence of each index is kept.
    usable = np.flatnonzero(keep)
    first = np.zeros(n, dtype=bool)
    first[usable[np.unique(indices[usable], return_index=True)[1]]] = True
    repeated = keep & ~first
    if repeated.any():
        dropped.append(f"{int(repeated.sum())} repeated vertex_index")
    keep &= first
    if n and not keep.any():
        raise MessageError("no valid point left: " + ", ".join(dropped))
    obs = Observation(indices=indices[keep].astype(np.uint32), points=points[keep])
    return DecodedObservation(observation=obs, dropped=dropped)


def decode_mesh(msg: PointCloud2) -> np.ndarray:
    """Read an organised ROWS x COLS mesh cloud into a (ROWS, COLS, 2) float32 array."""
    if (int(msg.height), int(msg.width)) != (ROWS, COLS):
        raise MessageError(f"mesh must be organised {ROWS}x{COLS}, got {msg.height}x{msg.width}")
    rec = cloud_records(msg, MESH_FIELDS)
    state = mesh_values(rec[None])[0]
    if not np.isfinite(state).all():
        raise MessageError("mesh has non-finite coordinates")
    return state


MESH_FIELDS = {"x": PointField.FLOAT32, "y": PointField.FLOAT32}
COVARIANCE_TYPES = {n: PointField.FLOAT32 for n in COVARIANCE_FIELDS}


def mesh_values(rec: np.ndarray) -> np.ndarray:
    """(N, ROWS, COLS, 2) float32 meshes of N clouds' records (N, ROWS * COLS)."""
    return np.stack([rec["x"], rec["y"]], axis=-1).astype(DTYPE).reshape(-1, ROWS, COLS, 2)


def covariance_values(rec: np.ndarray) -> np.ndarray:
    """(N, ROWS, COLS, 3) float32 covariances of N clouds' records (N, ROWS * COLS)."""
    return np.stack([rec[n] for n in COVARIANCE_FIELDS], axis=-1).astype(DTYPE).reshape(
        -1, ROWS, COLS, 3)


def psd_vertices(cov: np.ndarray) -> np.ndarray:
    """Whether each finite 2x2 covariance (..., 3) (xx, xy, yy) is positive semi-definite, the
    codec's rule; shape (...)."""
    xx, xy, yy = cov[..., 0].astype(np.float64), cov[..., 1].astype(np.float64), cov[..., 2]
    # float32 rounding may leave a tiny negative determinant on a (near-)degenerate vertex.
    return ~((xx < 0) | (yy < 0) | (xx * yy - xy**2 < -1e-6 * (xx * yy + 1e-12)))


def psd_each(cov: np.ndarray) -> np.ndarray:
    """(N,) whether each of N finite covariance fields (N, ROWS, COLS, 3) is positive
    semi-definite at every vertex."""
    return np.asarray(psd_vertices(cov).all(axis=(1, 2)))


def decode_mesh_covariance(msg: PointCloud2) -> np.ndarray | None:
    """The per-vertex covariance (ROWS, COLS, 3) float32 (xx, xy, yy) of a mesh cloud, or None
    when it has no covariance fields (an estimator that publishes x, y, z only). MessageError for
    partial, non-finite or non-positive-semidefinite covariances."""
    names = {f.name for f in msg.fields}
    present = [n for n in COVARIANCE_FIELDS if n in names]
    if not present:
        return None
    if len(present) != len(COVARIANCE_FIELDS):
        raise MessageError(f"mesh has {present} but not all of {list(COVARIANCE_FIELDS)}")
    if (int(msg.height), int(msg.width)) != (ROWS, COLS):
        raise MessageError(f"mesh must be organised {ROWS}x{COLS}, got {msg.height}x{msg.width}")
    rec = cloud_records(msg, COVARIANCE_TYPES)
    cov = covariance_values(rec[None])[0]
    if not np.isfinite(cov).all():
        raise MessageError("mesh covariance has non-finite values")
    if not psd_each(cov[None])[0]:
        raise MessageError("mesh covariance is not positive semi-definite")
    return cov


def decode_mesh_modes(msg: PointCloud2) -> np.ndarray | None:
    """The posterior modes (r, ROWS, COLS, 2) float32 of a mesh cloud (fields mode0_x, mode0_y,
    ..., mode{r-1}_y), or None when it has none. MessageError when the modes are not numbered
    0..r-1 with both axes each, or not finite."""
    names = {f.name for f in msg.fields}
    present = sorted(n for n in names if re.fullmatch(r"mode\d+_[xy]", n))
    if not present:
        return None
    rank = len(present) // 2
    expected = mode_fields(rank)
    if sorted(expected) != present:
        raise MessageError(f"mesh has mode fields {present}, expected mode0_x ... "
                           f"mode{max(rank - 1, 0)}_y, both axes for each mode")
    if (int(msg.height), int(msg.width)) != (ROWS, COLS):
        raise MessageError(f"mesh must be organised {ROWS}x{COLS}, got {msg.height}x{msg.width}")
    rec = cloud_records(msg, {n: PointField.FLOAT32 for n in expected})
    modes = np.stack([rec[n] for n in expected], axis=1).astype(DTYPE)  # (900, 2r)
    if not np.isfinite(modes).all():
        raise MessageError("mesh posterior modes have non-finite values")
    return np.ascontiguousarray(np.moveaxis(modes.reshape(ROWS, COLS, rank, 2), 2, 0))


def without_modes(msg: PointCloud2) -> PointCloud2:
    """The mesh cloud without its posterior modes: x, y, z and the covariance fields kept bit
    for bit, as an estimator publishing no modes would send them; ``msg`` itself when it has no
    modes. MessageError where ``decode_mesh`` or ``decode_mesh_covariance`` refuses it."""
    if not any(re.fullmatch(r"mode\d+_[xy]", f.name) for f in msg.fields):
        return msg
    return encode_mesh(decode_mesh(msg), msg.header.stamp, msg.header.frame_id,
                       decode_mesh_covariance(msg))


def _pose(point: np.ndarray, stamp: Time, frame_id: str) -> PoseStamped:
    pose = PoseStamped(header=_header(stamp, frame_id))
    pose.pose.position.x, pose.pose.position.y = float(point[0]), float(point[1])
    pose.pose.orientation.w = 1.0
    return pose


def encode_pull(grasp: np.ndarray, release: np.ndarray, stamp: Time, frame_id: str) -> Path:
    """A pull as a two-pose path: grasp point, then release point (grasp + displacement)."""
    return Path(header=_header(stamp, frame_id),
                poses=[_pose(grasp, stamp, frame_id), _pose(release, stamp, frame_id)])


def decode_pull(msg: Path) -> tuple[np.ndarray, np.ndarray]:
    """The (grasp, release) points of a pull path: its first and last poses."""
    if len(msg.poses) < 2:
        raise MessageError(f"a pull needs at least two poses, got {len(msg.poses)}")
    first, last = msg.poses[0].pose.position, msg.poses[-1].pose.position
    grasp = np.array([first.x, first.y], dtype=np.float64)
    release = np.array([last.x, last.y], dtype=np.float64)
    if not (np.isfinite(grasp).all() and np.isfinite(release).all()):
        raise MessageError("pull has non-finite coordinates")
    return grasp, release


def encode_target(target: Target, stamp: Time, frame_id: str) -> PolygonStamped:
    msg = PolygonStamped(header=_header(stamp, frame_id))
    msg.polygon.points = [Point32(x=float(x), y=float(y), z=0.0) for x, y in target.corners()]
    return msg


def decode_target(msg: PolygonStamped) -> Target:
    try:
        return Target.from_corners(np.array([[p.x, p.y] for p in msg.polygon.points]))
    except ValueError as err:
        raise MessageError(str(err)) from None
