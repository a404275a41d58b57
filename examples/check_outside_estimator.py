#!/usr/bin/env python3
"""A live check of outside_estimator_node.py: start it in a namespace on an isolated domain,
wait until a probe observation is answered (discovery), publish observation clouds (three
observations, a blind step, a malformed cloud, one more observation), check the estimates that
come back (one per valid cloud, stamps copied, 30 x 30, no covariance, the mesh of
tissue_baselines' idw where that is importable), then SIGINT it and check it exits 0 within
5 s. Exit status 0 when everything holds (tests/study/test_bring_your_own.py runs it).

    .venv/bin/python examples/check_outside_estimator.py
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

os.environ["ROS_DOMAIN_ID"] = os.environ.get("CHECK_DOMAIN_ID", "57")
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"

import numpy as np  # noqa: E402
import rclpy  # noqa: E402
from builtin_interfaces.msg import Time  # noqa: E402
from sensor_msgs.msg import PointCloud2  # noqa: E402

from tissue_contract import qos, topics  # noqa: E402
from tissue_contract.codecs import (decode_mesh, decode_mesh_covariance,  # noqa: E402
                                    encode_observation, stamp_to_ns)
from tissue_contract.grid import REFERENCE  # noqa: E402
from tissue_contract.observation import Observation  # noqa: E402
from tissue_model.observation import observe  # noqa: E402
from tissue_model.scenarios import get_scenario, sample_states  # noqa: E402

NODE = Path(__file__).resolve().parent / "outside_estimator_node.py"
NAMESPACE = "/outside_check"


def main() -> int:
    failures: list[str] = []

    def check(ok: bool, what: str) -> None:
        print(("ok   " if ok else "FAIL ") + what)
        if not ok:
            failures.append(what)

    proc = subprocess.Popen([sys.executable, str(NODE), "--ros-args", "-r", f"__ns:={NAMESPACE}"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    rclpy.init(args=["--ros-args", "-r", f"__ns:={NAMESPACE}"])
    node = rclpy.create_node("outside_check_driver")
    received: dict[int, PointCloud2] = {}
    try:
        pub = node.create_publisher(PointCloud2, topics.OBSERVATION_TOPIC, qos.reliable())
        sub = node.create_subscription(
            PointCloud2, topics.MESH_ESTIMATE_TOPIC,
            lambda m: received.setdefault(stamp_to_ns(m.header.stamp), m), qos.reliable())
        deadline = time.monotonic() + 30  # both ways matched, or the first messages are lost
        while time.monotonic() < deadline and (pub.get_subscription_count() < 1 or
                                               sub.get_publisher_count() < 1):
            rclpy.spin_once(node, timeout_sec=0.1)
        check(pub.get_subscription_count() >= 1 and sub.get_publisher_count() >= 1,
              f"matched the node on {node.resolve_topic_name(topics.OBSERVATION_TOPIC)} and "
              f"{node.resolve_topic_name(topics.MESH_ESTIMATE_TOPIC)}")
        rng = np.random.default_rng(5)
        states = sample_states(get_scenario("paper"), rng, 4).states
        # Warm-up: our endpoints matching the node's does not mean its endpoints match ours yet
        # (discovery is per side), so resend a probe until its estimate comes back.
        probe = Time(sec=999)
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline and stamp_to_ns(probe) not in received:
            pub.publish(encode_observation(observe(states[0], rng), probe, topics.FRAME_ID))
            end = time.monotonic() + 0.5
            while time.monotonic() < end and stamp_to_ns(probe) not in received:
                rclpy.spin_once(node, timeout_sec=0.05)
        check(received.pop(stamp_to_ns(probe), None) is not None, "the warm-up probe was answered")
        empty = Observation(np.zeros(0, np.uint32), np.zeros((0, 2), np.float32))
        sent = [observe(states[0], rng), observe(states[1], rng), observe(states[2], rng), empty,
                "malformed", observe(states[3], rng)]
        expected: dict[int, Observation] = {}
        for n, obs in enumerate(sent):
            stamp = Time(sec=1000 + n, nanosec=123_456_789 + n)
            if isinstance(obs, Observation):
                pub.publish(encode_observation(obs, stamp, topics.FRAME_ID))
                expected[stamp_to_ns(stamp)] = obs
            else:  # a cloud without vertex_index: the node must drop it with a warning
                bad = encode_observation(sent[0], stamp, topics.FRAME_ID)
                bad.fields = bad.fields[:3]
                pub.publish(bad)
            end = time.monotonic() + 0.2
            while time.monotonic() < end:
                rclpy.spin_once(node, timeout_sec=0.05)
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and len(received) < len(expected):
            rclpy.spin_once(node, timeout_sec=0.1)
        end = time.monotonic() + 1.0  # anything extra (an answer to the malformed cloud)?
        while time.monotonic() < end:
            rclpy.spin_once(node, timeout_sec=0.1)
        check(set(received) == set(expected),
              f"one estimate per valid cloud, stamps copied ({len(received)} of {len(expected)}, "
              "none for the malformed one)")
        try:
            from tissue_baselines.idw import make
            reference_idw = make("paper")
        except ImportError:
            reference_idw = None
        for ns, msg in sorted(received.items()):
            mesh = decode_mesh(msg)
            obs = expected.get(ns)
            check(mesh.shape == (30, 30, 2) and (msg.height, msg.width) == (30, 30)
                  and msg.header.frame_id == topics.FRAME_ID and decode_mesh_covariance(msg) is None
                  and msg.point_step == 12, f"stamp {ns}: organised 30x30 x,y,z, frame tissue, no cov")
            if obs is not None and obs.indices.size == 0:
                check(np.array_equal(mesh, REFERENCE), f"stamp {ns}: blind step -> the reference")
            elif obs is not None:
                flat = mesh.reshape(-1, 2)
                check(np.allclose(flat[obs.indices], obs.points, atol=1e-6),
                      f"stamp {ns}: observed vertices at their observations")
                if reference_idw is not None:
                    gap = float(np.abs(mesh - reference_idw.estimate(obs)).max())
                    check(gap < 1e-5, f"stamp {ns}: equals tissue_baselines idw (max gap {gap:.1e})")
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
        t0 = time.monotonic()
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
        try:
            code = proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.kill()
            code = proc.wait()
            failures.append("the node did not exit within 5 s of SIGINT (killed)")
        took = time.monotonic() - t0
        out = proc.stdout.read() if proc.stdout else ""
        print("---- node output ----\n" + out.rstrip() + "\n---------------------")
    check(code == 0, f"the node exited {code} {took:.2f} s after SIGINT")
    check("observation dropped: missing field 'vertex_index'" in out,
          "the malformed cloud was logged as a warning")
    print("PASS" if not failures else f"FAILED: {len(failures)}")
    return 0 if not failures else 1


if __name__ == "__main__":
    sys.exit(main())
