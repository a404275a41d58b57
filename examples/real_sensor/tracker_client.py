"""A tracker and an arm against the running estimator and planner: the whole client side of
the contract in one file, needing only ``tissue_contract`` and rclpy (docs/real-sensor.md).

What it does, in the order a real system does it:
1. publishes the target (``tissue/target``, latched: required, the planner plans on nothing
   without it);
2. waits until the graph has an estimator and a planner (``tissue_contract.runtime.discovery``; it
   names the one missing and exits 1 after ``--startup-timeout``);
3. resets the belief (``tissue/reset_belief``: a new tissue in view);
4. streams observation frames (``tissue/observation``) at ``--rate`` Hz from ``read_tracker``,
   the one function to replace with your tracker;
5. when its arm is ready (``--requests`` times, evenly over the run) asks for a plan
   (``tissue/plan_request``, zero stamp: the latest estimate), executes the pull that answers
   (``tissue/pull_command``) on its own sheet and reports it (``tissue/pull_executed``);
6. prints each estimate's error against the sheet it knows (a real tracker knows no truth:
   drop that part).

    python examples/real_sensor/tracker_client.py --frames 300 --rate 30 --requests 3

With ``--summary FILE`` it writes what it measured as JSON (the test reads it).
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import rclpy
from rclpy.executors import SingleThreadedExecutor
from geometry_msgs.msg import PolygonStamped
from nav_msgs.msg import Path as PathMsg
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import Header

from tissue_contract import grid, qos, topics
from tissue_contract.codecs import (decode_mesh, decode_pull, encode_observation,
                                    encode_target, ns_to_stamp, stamp_to_ns)
from tissue_contract.runtime.discovery import MatchedPublisher, Steady, endpoints_matched, missing
from tissue_contract.observation import Observation
from tissue_contract.roles import ESTIMATOR, PLANNER, missing_line
from tissue_contract.target import Target

TARGET = Target(0.35, 0.65, 0.96, 1.11)
"""Where the tissue must be exposed, in the sheet's frame (the ``paper`` scenario's)."""
TRACKED = 40
NOISE = 0.01
FRAME = topics.FRAME_ID


def read_tracker(sheet: np.ndarray, rng: np.random.Generator) -> Observation:
    """One camera frame: which vertices were seen and where. REPLACE THIS with your tracker:
    return the grid indices you tracked (``grid.vertex_index(row, col)``) and their (x, y) in
    the sheet's frame; an Observation with no points when it saw nothing (a blind frame)."""
    indices = rng.choice(grid.NUM_VERTICES, TRACKED, replace=False).astype(np.uint32)
    points = sheet.reshape(-1, 2)[indices] + rng.normal(0.0, NOISE, (TRACKED, 2))
    return Observation(indices=indices, points=points.astype(np.float32))


def synthetic_sheet(rng: np.random.Generator) -> np.ndarray:
    """A sheet to track: the reference grid, shifted and folded a little (rows 0 stay put)."""
    sheet = grid.REFERENCE.astype(np.float64).copy()
    rows = np.linspace(0.0, 1.0, grid.ROWS)[:, None]
    sheet[..., 0] += rng.uniform(-0.03, 0.03) * rows
    sheet[..., 1] -= 0.12 * rows ** 2 * np.cos(np.pi * (sheet[..., 0] - 0.5))
    return sheet


def execute_pull(sheet: np.ndarray, grasp: np.ndarray, release: np.ndarray) -> np.ndarray:
    """Your arm: here, the sheet near the grasp point moves with it (row 0 is attached)."""
    near = np.exp(-np.sum((sheet - grasp) ** 2, axis=-1) / (2 * 0.15 ** 2))[..., None]
    moved = sheet + near * (release - grasp)
    moved[grid.PINNED_ROW] = sheet[grid.PINNED_ROW]
    return moved


class TrackerClient:
    def __init__(self, node, frames: int, rate: float, requests: int, seed: int) -> None:
        self.node, self.frames, self.rate = node, frames, rate
        self.rng = np.random.default_rng(seed)
        self.sheet = synthetic_sheet(self.rng)
        pub = lambda cls, topic, profile: MatchedPublisher(node, cls, topic, profile)  # noqa: E731
        self.target_pub = node.create_publisher(PolygonStamped, topics.TARGET_TOPIC, qos.latched())
        self.reset_pub = pub(Header, topics.RESET_BELIEF_TOPIC, qos.reliable())
        self.obs_pub = pub(PointCloud2, topics.OBSERVATION_TOPIC, qos.reliable())
        self.request_pub = pub(Header, topics.PLAN_REQUEST_TOPIC, qos.reliable())
        self.executed_pub = pub(PathMsg, topics.PULL_EXECUTED_TOPIC, qos.reliable())
        self.subs = [node.create_subscription(PointCloud2, topics.MESH_ESTIMATE_TOPIC,
                                              self.on_estimate, qos.reliable()),
                     node.create_subscription(PathMsg, topics.PULL_COMMAND_TOPIC, self.on_pull,
                                              qos.reliable())]
        self.request_at = {frames * (j + 1) // (requests + 1) for j in range(requests)}
        self.truth: dict[int, np.ndarray] = {}  # frame stamp -> the sheet it saw
        self.errors: dict[int, float] = {}       # frame stamp -> its estimate's RMSE
        self.requests: list[float] = []          # when each plan request went out
        self.pull_latency: list[float] = []      # request -> its pull, seconds
        self.last_stamp = 0

    def stamp(self):
        now = max(self.node.get_clock().now().nanoseconds, self.last_stamp + 1)
        self.last_stamp = now
        return ns_to_stamp(now)

    def ready(self) -> list[str]:
        """What the graph still lacks for this client: a role in plain words, or []."""
        lacking = [missing_line(r, self.node.get_namespace())
                   for r in missing(self.node, self.node.get_namespace(), (ESTIMATOR, PLANNER))]
        if not lacking and not endpoints_matched(
                self.node, [self.obs_pub, self.request_pub, self.reset_pub, *self.subs]):
            lacking = ["endpoints not matched yet"]
        return lacking

    def frame(self) -> None:
        stamp = self.stamp()
        self.truth[stamp_to_ns(stamp)] = self.sheet.copy()
        self.obs_pub.publish(encode_observation(read_tracker(self.sheet, self.rng), stamp, FRAME))
        if len(self.truth) in self.request_at:  # the arm is ready: plan on the latest estimate
            self.requests.append(time.monotonic())
            self.request_pub.publish(Header(frame_id=FRAME))  # zero stamp: the latest

    def on_estimate(self, msg: PointCloud2) -> None:
        stamp = stamp_to_ns(msg.header.stamp)
        truth = self.truth.get(stamp)
        if truth is None or stamp in self.errors:
            return
        rmse = float(np.sqrt(np.mean(np.sum((decode_mesh(msg) - truth) ** 2, axis=-1))))
        self.errors[stamp] = rmse
        print(f"estimate {len(self.errors)}: stamp {stamp}, rmse {rmse:.4f}", flush=True)

    def on_pull(self, msg: PathMsg) -> None:
        if len(self.pull_latency) < len(self.requests):
            self.pull_latency.append(time.monotonic() - self.requests[len(self.pull_latency)])
        grasp, release = decode_pull(msg)
        self.sheet = execute_pull(self.sheet, grasp, release)
        self.executed_pub.publish(msg)  # done: the estimator places it by its stamp
        print(f"pull {len(self.pull_latency)}: grasp {np.round(grasp, 3)} -> release "
              f"{np.round(release, 3)}", flush=True)


def spin_for(executor, seconds: float, until=lambda: False) -> bool:
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        if until():
            return True
        executor.spin_once(timeout_sec=0.01)
    return until()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--frames", type=int, default=300)
    parser.add_argument("--rate", type=float, default=30.0, help="frames per second")
    parser.add_argument("--requests", type=int, default=3, help="plan requests over the run")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--startup-timeout", type=float, default=30.0)
    parser.add_argument("--summary", type=Path, help="write what was measured here (JSON)")
    args, ros_args = parser.parse_known_args(argv)
    rclpy.init(args=[sys.argv[0], *ros_args])
    node = rclpy.create_node("tracker_client")
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    client = TrackerClient(node, args.frames, args.rate, args.requests, args.seed)
    try:
        client.target_pub.publish(encode_target(TARGET, client.stamp(), FRAME))  # 1. required
        ready = Steady(lambda: not client.ready())  # held a moment: the others' side too
        if not spin_for(executor, args.startup_timeout, ready):  # 2.
            node.get_logger().fatal(f"cannot start: {'; '.join(client.ready())}")
            return 1
        client.reset_pub.publish(Header(stamp=client.stamp(), frame_id=FRAME))  # 3.
        start = time.monotonic()
        for k in range(args.frames):  # 4. and 5. (the pulls arrive in on_pull)
            spin_for(executor, start + k / args.rate - time.monotonic())
            client.frame()
        spin_for(executor, 2.0, lambda: len(client.errors) == args.frames
                 and len(client.pull_latency) == len(client.requests))
    except KeyboardInterrupt:
        return 130
    finally:
        result = {"frames": args.frames, "estimates": len(client.errors),
                  "requests": len(client.requests), "pull_latency_s": client.pull_latency,
                  "missed": [k for k, stamp in enumerate(client.truth)
                             if stamp not in client.errors],
                  "rmse_first": next(iter(client.errors.values()), None),
                  "rmse_last": list(client.errors.values())[-1] if client.errors else None}
        print(json.dumps(result), flush=True)
        if args.summary:
            args.summary.write_text(json.dumps(result))
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
