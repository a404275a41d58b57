"""The wire contract: grid geometry, topic names, QoS profiles, message codecs, the observation
and target types, the estimator's reports and the reset reply, and the graph's roles.

Nothing here imports ``rclpy`` at module level or any other project package, so a sensor
driver or a third-party estimator depends on this package alone. How the project's processes
run is the ``runtime`` subpackage's (BLAS pinning, process lifetime, the node runner, graph
discovery, ``tissue-doctor``, the warning throttle); of it, ``runtime.ros_node`` and
``runtime.discovery`` import rclpy, and this ``__init__`` imports neither.

Importing it pins the numerical kernels (``runtime.blas``: OpenBLAS's Haswell kernels, numpy's
AVX2 loops) before numpy loads them, so the project computes the same bits on every x86-64-v3
machine; every other project package imports this package first for that reason.
"""
from .runtime import blas as _blas

_blas.pin()
