"""The wire contract: grid geometry, topic names, QoS profiles, message codecs, the observation
and target types, and the warning throttle every node uses.

Nothing here imports ``rclpy`` at module level or any other project package, so a sensor
driver or a third-party estimator depends on this package alone. The one exception is
``ros_node`` (the nodes' entry helper, ROS plumbing), which this ``__init__`` does not import.

Importing it pins the numerical kernels (``kernels``: OpenBLAS's Haswell kernels, numpy's AVX2
loops) before numpy loads them, so the project computes the same bits on every x86-64-v3
machine; every other project package imports this package first for that reason.
"""
from . import kernels as _kernels

_kernels.pin()
