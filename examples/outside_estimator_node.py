#!/usr/bin/env python3
"""An estimator node from outside the project: a template for writing one in any language.

It imports nothing of the project but ``tissue_contract`` (the wire contract) and estimates by
inverse-distance weighting in a few lines of numpy. Run it in place of ``tissue-estimator``:

    .venv/bin/python examples/outside_estimator_node.py [--ros-args -r __ns:=/left_arm]

What a node in any language must do (the full contract: docs/interfaces.md):

- Subscribe to the relative topic ``tissue/observation`` (``/tissue/observation`` in the default
  namespace), ``sensor_msgs/msg/PointCloud2``, QoS best effort / volatile / keep last 5
  (``qos.sensor_data()``, so a best-effort sensor matches too). An unorganised cloud, little
  endian, fields ``x``, ``y`` FLOAT32 and ``vertex_index`` UINT32 found by name (``z`` is 0;
  ``point_step`` 16 from the simulator, but read it from the message). Vertex ``k = 30 i + j``
  is row ``i``, column ``j``, reference position ``(j / 29, i / 29)``.
- Drop a malformed cloud with a warning; drop bad points (NaN, index >= 900, a repeated index:
  keep the first). A cloud with zero points is a valid *blind step*: answer it with the prior
  guess (here the undeformed sheet), never with silence, or the loop waits for the step.
- Publish one estimate per observation on the relative topic ``tissue/mesh_estimate``,
  ``sensor_msgs/msg/PointCloud2``, QoS reliable / volatile / keep last 10 (``qos.reliable()``):
  an organised 30 x 30 cloud, row-major like the grid, fields ``x``, ``y``, ``z`` FLOAT32 at
  0/4/8 (``point_step`` 12, ``row_step`` 360), ``frame_id`` ``tissue``; optionally
  ``cov_xx``, ``cov_xy``, ``cov_yy`` FLOAT32 at 12/16/20 (this node sends none).
- The stamp rule: the estimate's ``header.stamp`` is the observation's, copied bit for bit. It
  is the step's identity: the planner's pull and the runner pair messages by it.
- Use relative names and take ``--ros-args`` (``-r __ns:=/x`` moves the whole graph), declare
  no parameters of the project's estimator, and exit cleanly (status 0) on SIGINT / SIGTERM.
"""
from __future__ import annotations

import numpy as np
import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from sensor_msgs.msg import PointCloud2

from tissue_contract import qos, topics
from tissue_contract.codecs import MessageError, decode_observation, encode_mesh
from tissue_contract.grid import COLS, NUM_VERTICES, REFERENCE, ROWS

REF = REFERENCE.reshape(NUM_VERTICES, 2).astype(np.float64)


def idw_mesh(indices: np.ndarray, points: np.ndarray, power: float = 2.0) -> np.ndarray:
    """Inverse-distance weighting of the observed displacements over the reference sheet:
    vertex v gets ``REF[v] + sum_k w_vk d_k / sum_k w_vk``, ``w_vk = |ref_v - ref_k|^-power``,
    ``d_k = points_k - REF[k]``; an observed vertex keeps its observation. No point: the
    reference. Returns (ROWS, COLS, 2) float32."""
    idx = np.asarray(indices, dtype=np.intp)
    if idx.size == 0:
        return REFERENCE.copy()
    displacement = np.asarray(points, dtype=np.float64) - REF[idx]
    diff = REF[:, None, :] - REF[None, idx, :]  # (900, M, 2)
    r2 = (diff ** 2).sum(axis=-1)
    hit = r2 < 1e-12
    with np.errstate(divide="ignore"):
        w = r2 ** (-power / 2.0)
    seen = hit.any(axis=1)
    w[seen] = hit[seen]  # an observed vertex: its own observation
    mesh = REF + (w @ displacement) / w.sum(axis=1, keepdims=True)
    return mesh.astype(np.float32).reshape(ROWS, COLS, 2)


class OutsideEstimator(Node):
    def __init__(self) -> None:
        super().__init__("outside_estimator")
        self._pub = self.create_publisher(PointCloud2, topics.MESH_ESTIMATE_TOPIC, qos.reliable())
        self.create_subscription(PointCloud2, topics.OBSERVATION_TOPIC, self._on_observation,
                                 qos.sensor_data())
        self.get_logger().info(f"estimating by IDW: {self.resolve_topic_name(topics.OBSERVATION_TOPIC)}"
                               f" -> {self.resolve_topic_name(topics.MESH_ESTIMATE_TOPIC)}")

    def _on_observation(self, msg: PointCloud2) -> None:
        try:
            decoded = decode_observation(msg)
        except MessageError as err:
            self.get_logger().warning(f"observation dropped: {err}", throttle_duration_sec=5.0)
            return
        if decoded.dropped:
            self.get_logger().warning(f"points dropped: {', '.join(decoded.dropped)}",
                                      throttle_duration_sec=5.0)
        obs = decoded.observation
        mesh = idw_mesh(obs.indices, obs.points)
        self._pub.publish(encode_mesh(mesh, msg.header.stamp, topics.FRAME_ID))


def main(args: list[str] | None = None) -> None:
    rclpy.init(args=args)
    node = OutsideEstimator()
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()
