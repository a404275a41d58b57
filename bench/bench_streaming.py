"""A real sensor streams (issue 22): a tracker of ours publishes 30 Hz clouds (40 vertices,
sigma 0.02) of a static sheet to ``tissue-estimator`` (its default method) and
``tissue-planner``, with no simulator and no runner, and plays a robot: ``static`` frames of one
sheet; then a new tissue (``tissue/reset_belief``) and ``pre`` frames of it; it asks for one
plan on the latest, executes the pull 2 s later while the frames keep coming, reports it
stamped as the contract says, and streams ``after`` frames of the new state; then it sends bad
input (requests for unknown stamps, frames out of order, a reset in mid-step, a pull for a
stamp the filter no longer holds).

Measured: frames answered, frame -> estimate latency (this process's clock: publish to
receive, through DDS), RMSE against the frame index of the static sheet, of the new state after
the pull and of the new tissue's first frame (against a fresh estimator's on the same frame),
pull commands without a request, the request's answer time and stamp. ``run`` is what
tests/project/test_streaming.py runs, shorter. Writes bench/results/streaming.json. Usage:
    .venv/bin/python bench/bench_streaming.py [--static 300] [--after 90] [--rate 30]
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]


def _rmse(mesh: np.ndarray, truth: np.ndarray) -> float:
    return float(np.sqrt(((mesh - truth) ** 2).sum(-1).mean()))


def run(static: int = 300, after: int = 90, rate: float = 30.0, scenario: str = "paper",
        seed: int = 0, domain: int | None = None, log_dir: Path | None = None,
        pre: int = 10) -> dict:
    """The whole exchange; returns the figures (and the nodes' logs under ``log_dir``)."""
    if domain is not None:  # before rclpy reads it
        os.environ["ROS_DOMAIN_ID"] = str(domain)
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env = dict(os.environ)
    import rclpy
    import rclpy.executors
    from geometry_msgs.msg import PolygonStamped
    from nav_msgs.msg import Path as PathMsg
    from sensor_msgs.msg import PointCloud2
    from std_msgs.msg import Header

    from tissue_contract import qos, topics
    from tissue_contract.codecs import (decode_estimate_report, decode_mesh, decode_pull,
                                        encode_observation, encode_pull, encode_target,
                                        ns_to_stamp, stamp_to_ns)
    from diagnostic_msgs.msg import DiagnosticArray
    from tissue_estimator.registry import METHODS, make_estimator
    from tissue_model.scenarios import get_scenario
    from tissue_sim.world import SheetWorld

    log_dir = Path(log_dir or Path.cwd())
    bin_dir = Path(sys.executable).parent
    logs = {name: open(log_dir / f"{name}.log", "wb") for name in ("estimator", "planner")}
    procs = {
        "estimator": subprocess.Popen([str(bin_dir / "tissue-estimator"), "--ros-args", "-p",
                                       f"scenario:={scenario}"], env=env, stdout=logs["estimator"],
                                      stderr=subprocess.STDOUT, start_new_session=True),
        # A 1 s request timeout (the default waits 5 s) so the bad-input step sees its warning.
        "planner": subprocess.Popen([str(bin_dir / "tissue-planner"), "--ros-args", "-p",
                                     "request_timeout:=1.0"], env=env,
                                    stdout=logs["planner"], stderr=subprocess.STDOUT,
                                    start_new_session=True)}
    world = SheetWorld(get_scenario(scenario), seed=seed, pulls_per_episode=0)
    method = METHODS[0]
    fresh = make_estimator(method, scenario)
    context = rclpy.Context()  # its own: the caller (a test) may hold another
    rclpy.init(context=context)
    node = rclpy.create_node("streaming_tracker", context=context)
    executor = rclpy.executors.SingleThreadedExecutor(context=context)
    executor.add_node(node)
    estimates: dict[int, tuple[int, np.ndarray]] = {}
    reports: dict[int, object] = {}
    pulls: list[tuple[int, int, object]] = []
    node.create_subscription(PointCloud2, topics.MESH_ESTIMATE_TOPIC, lambda m: estimates.__setitem__(
        stamp_to_ns(m.header.stamp), (time.monotonic_ns(), decode_mesh(m))), qos.reliable())
    node.create_subscription(DiagnosticArray, topics.ESTIMATE_DIAGNOSTICS_TOPIC,
                             lambda m: reports.__setitem__(stamp_to_ns(m.header.stamp),
                                                           decode_estimate_report(m)),
                             qos.reliable())
    node.create_subscription(PathMsg, topics.PULL_COMMAND_TOPIC, lambda m: pulls.append(
        (time.monotonic_ns(), stamp_to_ns(m.header.stamp), m)), qos.reliable())
    obs_pub = node.create_publisher(PointCloud2, topics.OBSERVATION_TOPIC, qos.reliable())
    executed_pub = node.create_publisher(PathMsg, topics.PULL_EXECUTED_TOPIC, qos.reliable())
    reset_pub = node.create_publisher(Header, topics.RESET_BELIEF_TOPIC, qos.reliable())
    request_pub = node.create_publisher(Header, topics.PLAN_REQUEST_TOPIC, qos.reliable())
    # The target the planner plans for (latched): a real system's task publishes it too.
    target_pub = node.create_publisher(PolygonStamped, topics.TARGET_TOPIC, qos.latched())
    target_pub.publish(encode_target(get_scenario(scenario).target, ns_to_stamp(time.time_ns()),
                                     "tissue"))
    sent: dict[int, int] = {}
    period = 1.0 / rate
    clock = {"last": 0}

    def spin_for(seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=max(0.0, min(0.005, end - time.monotonic())))

    def stamp() -> int:
        now = max(time.time_ns(), clock["last"] + 1)
        clock["last"] = now
        return now

    def frame(step) -> int:
        ns = stamp()
        sent[ns] = time.monotonic_ns()
        obs_pub.publish(encode_observation(step.observation, ns_to_stamp(ns), "tissue"))
        spin_for(period)
        return ns

    def stream(count: int, first: int = 0) -> list[tuple[int, np.ndarray]]:
        """``count`` frames of the current state at the rate: (stamp, true state)."""
        return [(frame(world.frame(first + k)), world.frame(first + k).state)
                for k in range(count)]

    def header(ns: int) -> Header:
        return Header(stamp=ns_to_stamp(ns), frame_id="tissue")

    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and not (
                obs_pub.get_subscription_count() and request_pub.get_subscription_count()
                and executed_pub.get_subscription_count() and reset_pub.get_subscription_count()
                and target_pub.get_subscription_count()
                and "target x [" in (log_dir / "planner.log").read_text(errors="replace")):
            spin_for(0.1)
        world.reset()
        # Discovery: frames until one is answered (then a reset: the measured run starts clean).
        probe = 0
        while not estimates and probe < 200:
            frame(world.frame(1000 + probe))
            probe += 1
        spin_for(0.5)
        reset_at = stamp()
        reset_pub.publish(header(reset_at))
        spin_for(0.3)
        estimates.clear()
        reports.clear()
        sent.clear()
        # 1. A static sheet.
        static_frames = stream(static)
        spin_for(0.5)
        answered = [s for s, _ in static_frames if s in estimates]
        latency = [(estimates[s][0] - sent[s]) / 1e6 for s in answered]
        static_rmse = [_rmse(estimates[s][1], truth) if s in estimates else None
                       for s, truth in static_frames]
        pulls_unasked = len(pulls)
        # 2. A new tissue: the belief starts from the prior again.
        reset_at = stamp()
        reset_pub.publish(header(reset_at))
        spin_for(0.2)
        step = world.reset()
        new_stamp = frame(step)
        spin_for(0.3)
        new_rmse = _rmse(estimates[new_stamp][1], step.state) if new_stamp in estimates else None
        fresh_rmse = _rmse(fresh.estimate_full(step.observation).mesh, step.state)
        new_equal = bool(new_stamp in estimates and np.array_equal(
            estimates[new_stamp][1], fresh.estimate_full(step.observation).mesh))
        # 3. A few more frames of it, then one plan, asked on the latest frame.
        before_pull = stream(pre - 1, first=1)
        planned_on = before_pull[-1][0] if before_pull else new_stamp
        spin_for(0.1)
        asked = time.monotonic_ns()
        request_pub.publish(header(planned_on))
        spin_for(0.6)
        answer = next(((t, s, m) for t, s, m in pulls), None)
        # 4. The arm takes 2 s; frames keep coming; then it reports the executed pull.
        during = stream(int(2 * rate), first=pre)
        if answer is not None:
            grasp, release = decode_pull(answer[2])
            world.apply_pull(grasp, release)
            executed_pub.publish(encode_pull(grasp, release, ns_to_stamp(planned_on), "tissue"))
            spin_for(0.05)
        post = stream(after)
        spin_for(0.5)
        post_rmse = [_rmse(estimates[s][1], truth) if s in estimates else None for s, truth in post]
        post_frames = [reports[s].frames if s in reports else None for s, _ in post]
        # 5. Bad input.
        before = len(pulls)
        latest = post[-1][0] if post else new_stamp
        request_pub.publish(header(latest - 12345))  # an estimate never received
        request_pub.publish(header(latest + 10**10))  # one that never comes
        newer = frame(world.frame(1))
        older = newer - 1000  # out of order
        obs_pub.publish(encode_observation(world.frame(2).observation, ns_to_stamp(older), "tissue"))
        spin_for(0.2)
        reset_pub.publish(header(stamp()))  # a reset in mid-step
        executed_pub.publish(encode_pull(np.array([0.5, 0.9]), np.array([0.5, 1.0]),
                                         ns_to_stamp(planned_on), "tissue"))  # no longer held
        spin_for(1.6)
        bad_pulls = len(pulls) - before
        alive = {name: proc.poll() is None for name, proc in procs.items()}
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
        for proc in procs.values():
            if proc.poll() is None:
                os.killpg(proc.pid, 2)
        for proc in procs.values():
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, 9)
                proc.wait()
        for f in logs.values():
            f.close()
    logs_text = {name: (log_dir / f"{name}.log").read_text(errors="replace") for name in logs}
    first_post = next((r for r in post_rmse if r is not None), None)
    return {
        "method": method, "scenario": scenario, "rate_hz": rate, "static_frames": static,
        "answered_share": len(answered) / static,
        "latency_ms": {"p50": float(np.percentile(latency, 50)) if latency else None,
                       "p90": float(np.percentile(latency, 90)) if latency else None,
                       "p99": float(np.percentile(latency, 99)) if latency else None},
        "static_rmse": {str(k): static_rmse[k - 1] for k in (1, 10, 30, 100, static)
                        if k <= static},
        "static_rmse_ratio_30": (static_rmse[29] / static_rmse[0]
                                 if static >= 30 and static_rmse[0] and static_rmse[29] else None),
        "pulls_without_request": pulls_unasked,
        "request_answer_s": None if answer is None else (answer[0] - asked) / 1e9,
        "request_answer_stamp_ok": answer is not None and answer[1] == planned_on,
        "pulls_answering_the_request": len([p for p in pulls[:before] if p[1] == planned_on]),
        "frames_before_pull": pre, "frames_during_pull": len(during),
        "post_pull_rmse": {str(k): post_rmse[k - 1] for k in (1, 10, 30, after) if k <= after},
        "post_pull_ratio_30": (post_rmse[29] / first_post
                               if after >= 30 and first_post and post_rmse[29] else None),
        "post_pull_frames_in_belief": post_frames[:3] + post_frames[-1:],
        "new_tissue_first_rmse": new_rmse, "fresh_estimator_rmse": fresh_rmse,
        "new_tissue_equals_fresh": new_equal,
        "bad_input_pulls": bad_pulls, "nodes_alive": alive,
        "warnings": {
            "unknown_request": "never received" in logs_text["planner"],
            "request_timeout": "no estimate within" in logs_text["planner"],
            "out_of_order": "not newer than the newest taken" in logs_text["estimator"],
            "stale_pull": "answers no estimate this filter holds" in logs_text["estimator"]},
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--static", type=int, default=300)
    parser.add_argument("--after", type=int, default=90)
    parser.add_argument("--pre", type=int, default=10, help="frames before the pull")
    parser.add_argument("--rate", type=float, default=30.0)
    parser.add_argument("--scenario", default="paper")
    parser.add_argument("--out", type=Path,
                        default=Path(__file__).parent / "results" / "streaming.json")
    args = parser.parse_args()
    import tempfile

    from tissue_study.experiment.host import machine

    with tempfile.TemporaryDirectory() as tmp:
        result = run(args.static, args.after, args.rate, args.scenario,
                     domain=int(os.environ.get("ROS_DOMAIN_ID", "77")), log_dir=Path(tmp),
                     pre=args.pre)
    result["machine"] = machine()
    print(json.dumps(result, indent=1))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
