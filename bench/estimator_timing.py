"""Estimator latency for bench_estimators.py: in process, and through a tissue-estimator process
over DDS (a cloud published -> its estimate received, one at a time)."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

from tissue_contract.observation import Observation
from tissue_estimator.registry import make_estimator
from tissue_estimator.training.rollouts import Rollouts


def percentiles(samples: list[float], scale: float, unit: str) -> dict:
    arr = np.asarray(samples) * scale
    return {"unit": unit, "n": int(arr.size), "p50": round(float(np.percentile(arr, 50)), 4),
            "p99": round(float(np.percentile(arr, 99)), 4), "mean": round(float(arr.mean()), 4),
            "max": round(float(arr.max()), 4)}


def latency_in_process(methods: list[str], observations: list[Observation], truths: np.ndarray,
                       repeats: int) -> dict:
    """``estimate_full`` (mesh and covariances, what the node publishes), one BLAS thread as in
    the node."""
    out = {}
    with threadpool_limits(1):
        for method in methods:
            est = make_estimator(method, "paper")
            for o, t in zip(observations[:50], truths[:50]):  # warm caches and allocators
                est.estimate_full(o, t)
            samples = []
            for r in range(repeats):
                o, t = observations[r % len(observations)], truths[r % len(truths)]
                start = time.perf_counter_ns()
                est.estimate_full(o, t)
                samples.append(time.perf_counter_ns() - start)
            out[method] = percentiles(samples, 1e-3, "us")
    return out


def latency_fused(methods: list[str], rolled: Rollouts, repeats: int) -> dict:
    """A fused step-2 estimate: the pull pushed through the belief, then the conditioning."""
    out = {}
    n = len(rolled.observations[0])
    with threadpool_limits(1):
        for method in methods:
            est = make_estimator(method, "paper")
            firsts = [est.estimate_full(rolled.observations[0][k]).belief for k in range(n)]
            propagate, condition = [], []
            for r in range(repeats):
                k = r % n
                start = time.perf_counter_ns()
                prior = est.propagate(firsts[k], rolled.grasp_points[0][k],  # type: ignore[attr-defined]
                                      rolled.grasp_points[0][k] + rolled.displacements[0][k])
                mid = time.perf_counter_ns()
                est.estimate_full(rolled.observations[1][k], None, prior)
                end = time.perf_counter_ns()
                propagate.append(mid - start)
                condition.append(end - mid)
            out[method] = {"propagate": percentiles(propagate, 1e-3, "us"),
                           "estimate": percentiles(condition, 1e-3, "us"),
                           "total": percentiles(np.add(propagate, condition).tolist(), 1e-3, "us")}
    return out


def latency_node(methods: list[str], observations: list[Observation], truths: np.ndarray,
                 round_trips: int) -> dict:
    """Start one tissue-estimator per method and time publish -> estimate received."""
    os.environ.setdefault("ROS_DOMAIN_ID", str(150 + os.getpid() % 80))
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from sensor_msgs.msg import PointCloud2

    from tissue_contract import qos, topics
    from tissue_contract.codecs import encode_mesh, encode_observation, ns_to_stamp, stamp_to_ns

    exe = str(Path(sys.executable).parent / "tissue-estimator")
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node("bench_estimators", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    obs_pub = node.create_publisher(PointCloud2, topics.OBSERVATION_TOPIC, qos.reliable())
    mesh_pub = node.create_publisher(PointCloud2, topics.MESH_TRUE_TOPIC, qos.reliable())
    received: dict[int, int] = {}
    node.create_subscription(
        PointCloud2, topics.MESH_ESTIMATE_TOPIC,
        lambda m: received.setdefault(stamp_to_ns(m.header.stamp), time.perf_counter_ns()),
        qos.reliable())

    def spin_until(done, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while not done():
            if time.monotonic() > deadline:
                return False
            executor.spin_once(timeout_sec=0.001)
        return True

    out = {}
    stamp_ns = 1
    try:
        for method in methods:
            proc = subprocess.Popen([exe, "--ros-args", "-p", f"method:={method}"],
                                    stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            try:
                if not spin_until(lambda: obs_pub.get_subscription_count() > 0
                                  and node.count_publishers(topics.MESH_ESTIMATE_TOPIC) > 0, 30):
                    raise RuntimeError(f"tissue-estimator ({method}) did not join the graph")
                time.sleep(0.5)  # let discovery settle before timing
                samples, lost = [], 0
                for r in range(round_trips + 20):
                    stamp_ns += 1
                    stamp = ns_to_stamp(stamp_ns)
                    k = r % len(observations)
                    msg = encode_observation(observations[k], stamp, "tissue")
                    truth_msg = encode_mesh(truths[k], stamp, "tissue")
                    start = time.perf_counter_ns()
                    obs_pub.publish(msg)
                    if method == "oracle":
                        mesh_pub.publish(truth_msg)
                    if not spin_until(lambda key=stamp_ns: key in received, 2.0):
                        lost += 1
                        continue
                    if r >= 20:  # the first round trips warm up DDS and the node
                        samples.append(received[stamp_ns] - start)
                out[method] = {**percentiles(samples, 1e-6, "ms"), "lost": lost}
            finally:
                # SIGINT: rclpy handles it itself, so an idle node stops at once.
                proc.send_signal(signal.SIGINT)
                try:
                    proc.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()
            while node.count_publishers(topics.MESH_ESTIMATE_TOPIC) > 0:
                executor.spin_once(timeout_sec=0.05)
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    return out

