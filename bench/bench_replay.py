"""The highest rate at which ``tissue-replay`` drives a live estimator without drops.

Records a seeded graph run, starts one ``tissue-estimator`` on remapped topics, then replays the
bag's observations at increasing ``--rate`` and counts the estimates that come back (the
estimator subscribes with sensor-data QoS, best effort, as for a real sensor: what it cannot
take in time is dropped). Writes bench/results/replay.json. Usage:
    .venv/bin/python bench/bench_replay.py [--episodes 40] [--method learned]
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
from rosbags.highlevel import AnyReader

from tissue_record.bag.typestore import TYPESTORE
from tissue_study.configure import load_params
from tissue_study.experiment.host import machine
from tissue_study.graphs.graph import run_graph


RATES = (1, 2, 5, 10, 20, 50, 100, 200, 500, 1000)
OBS, EST = "/bench/observation", "/bench/estimate"


def _exe(name: str) -> str:
    return str(Path(sys.executable).parent / name)


def observation_times(bag: Path) -> list[int]:
    with AnyReader([bag], default_typestore=TYPESTORE) as reader:
        conns = [c for c in reader.connections if c.topic == "/tissue/observation"]
        return [t for _, t, _ in reader.messages(connections=conns)]


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--episodes", type=int, default=40)
    parser.add_argument("--steps", type=int, default=2)
    parser.add_argument("--method", default="learned")
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "replay.json")
    args = parser.parse_args()
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    os.environ.setdefault("ROS_DOMAIN_ID", str(1 + os.getpid() % 100))
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import PointCloud2

    results: dict = {"machine": machine(), "episodes": args.episodes, "steps": args.steps,
                     "method": args.method, "rates": {}}
    with tempfile.TemporaryDirectory() as tmp:
        params = load_params()
        params["tissue_runner"]["ros__parameters"].update(episodes=args.episodes, steps=args.steps,
                                                          progress=False)
        assert run_graph(params, Path(tmp) / "run", quiet=True) == 0
        bag = Path(tmp) / "run" / "bag"
        times = np.array(observation_times(bag))
        gaps = np.diff(times) / 1e6
        results["observations"] = len(times)
        results["recorded_gap_ms"] = {"p50": round(float(np.median(gaps)), 2),
                                      "min": round(float(gaps.min()), 3)}
        rclpy.init()
        node = rclpy.create_node("bench_replay")
        received: list[int] = []
        node.create_subscription(PointCloud2, EST, lambda m: received.append(m.header.stamp.nanosec),
                                 QoSProfile(history=HistoryPolicy.KEEP_ALL,
                                            reliability=ReliabilityPolicy.RELIABLE))
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        stop = threading.Event()
        spinner = threading.Thread(target=lambda: [executor.spin_once(timeout_sec=0.05)
                                                   for _ in iter(stop.is_set, True)], daemon=True)
        spinner.start()
        estimator = subprocess.Popen([_exe("tissue-estimator"), "--ros-args", "-p",
                                      f"method:={args.method}", "-r", f"/tissue/observation:={OBS}",
                                      "-r", f"/tissue/mesh_estimate:={EST}"],
                                     stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            deadline = time.monotonic() + 60
            while node.count_publishers(EST) == 0 and time.monotonic() < deadline:
                time.sleep(0.1)
            for rate in RATES:
                received.clear()
                start = time.monotonic()
                proc = subprocess.run([_exe("tissue-replay"), str(bag), "--topics",
                                       "/tissue/observation", "--remap",
                                       f"/tissue/observation:={OBS}", "--rate", str(rate),
                                       "--wait", "10"], capture_output=True, text=True, timeout=300)
                assert proc.returncode == 0, proc.stderr[-2000:]
                time.sleep(1.0)  # the last estimates
                lost = len(times) - len(received)
                span = (times[-1] - times[0]) / 1e9 / rate
                results["rates"][str(rate)] = {
                    "received": len(received), "dropped": lost,
                    "observations_per_s": round(len(times) / span, 1),
                    "replay_wall_s": round(time.monotonic() - start, 2)}
                print(rate, results["rates"][str(rate)])
        finally:
            estimator.terminate()
            estimator.wait(timeout=10)
            stop.set()
            spinner.join(timeout=2)
            node.destroy_node()
            rclpy.try_shutdown()
    clean = [r for r in RATES if results["rates"][str(r)]["dropped"] == 0]
    highest = max((r for r in RATES if all(q in clean for q in RATES if q <= r)), default=None)
    results["highest_rate_without_drops"] = highest
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, indent=1))
    print(json.dumps({k: v for k, v in results.items() if k != "rates"}, indent=1))


if __name__ == "__main__":
    main()
