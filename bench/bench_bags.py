"""Where a run's bag bytes go: bytes per step per topic, before (uncompressed, markers recorded)
and after (zstd chunks, markers not recorded, a checkpoint per episode, estimates rounded to the
runner's recording precision, ``tissue_runner.precision``), and the full main job's projected
size.

One seeded graph run records every topic, its own markers included (``record_markers``) and its
estimates exactly (``record_estimate_*_bits`` 23); its messages are then rewritten with
``recorder.BagRecorder`` at their recorded times in each layout, so every layout holds the same
messages. A "step" is one observation of the loop
(observation -> estimate -> pull -> true mesh); an episode of S pulls has S + 1. Writes
bench/results/bags.json. Usage:
    .venv/bin/python bench/bench_bags.py [--episodes 20] [--steps 2] [--method learned]
"""
from __future__ import annotations

import argparse
import json
import os
import tempfile
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.serialization import deserialize_message
from rosbags.highlevel import AnyReader
from sensor_msgs.msg import PointCloud2
from visualization_msgs.msg import MarkerArray

from tissue_estimator.registry import METHODS, make_estimator

from tissue_contract import qos
from tissue_contract.topics import MARKERS_TOPIC, MESH_ESTIMATE_TOPIC, OBSERVATION_TOPIC, resolve
from tissue_study.experiment.host import machine
from tissue_study.configure import load_params
from tissue_study.graphs.graph import run_graph
from tissue_record.metrics import load_metrics
from tissue_runner.precision import (DEFAULT_COVARIANCE_BITS, DEFAULT_POSITION_BITS,
                                     reduce_precision_cdr)
from tissue_record.bag.typestore import TYPESTORE
from tissue_record.bag.writer import BagRecorder
from tissue_study.twin_prefix import split_plan
from tissue_study.study import PAPER_METHOD, SCENARIO_ORDER, conditions

MARKERS, OBSERVATION = resolve(MARKERS_TOPIC), resolve(OBSERVATION_TOPIC)
ESTIMATE = resolve(MESH_ESTIMATE_TOPIC)

MAIN_JOB_EPISODES = 200
LAYOUTS = {
    "before: uncompressed, markers recorded": dict(compress=False, markers=True),
    "zstd, markers recorded": dict(compress=True, markers=True),
    "uncompressed, no markers": dict(compress=False, markers=False),
    "zstd, no markers, checkpoint per episode": dict(compress=True, markers=False,
                                                     checkpoint=True),
    "after: the same, estimates rounded": dict(compress=True, markers=False, checkpoint=True,
                                                rounded=True),
}
AFTER = "after: the same, estimates rounded"
BEFORE = "before: uncompressed, markers recorded"


def folder_bytes(folder: Path) -> int:
    return sum(p.stat().st_size for p in folder.iterdir() if p.is_file())


@contextmanager
def viewer() -> Iterator[None]:
    """A markers subscriber in this process while the graph runs, as a viewer (Foxglove) is:
    the runner draws its markers only while someone subscribes (the first steps run before it
    has discovered this one, so they have none)."""
    rclpy.init()
    node = rclpy.create_node("bench_bags_viewer")
    node.create_subscription(MarkerArray, MARKERS, lambda _: None, qos.reliable())
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    try:
        yield
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
        spinner.join(5)


def record_run(out: Path, episodes: int, steps: int, method: str, seed: int) -> None:
    """A seeded graph run of the ``paper`` scenario that records its markers too."""
    params = load_params()
    params["tissue_runner"]["ros__parameters"].update(episodes=episodes, steps=steps, seed=seed,
                                                      progress=False, record_markers=True,
                                                      record_estimate_position_bits=23,
                                                      record_estimate_covariance_bits=23)
    params["tissue_estimator"]["ros__parameters"]["method"] = method
    with viewer():
        code = run_graph(params, out, quiet=True)
    if code != 0:  # a failed episode (a slow start under load) still records what it got
        print(f"{method}: graph exit {code}, see {out}/metrics.json")


def read(bag: Path) -> tuple[dict[str, str], list[tuple[str, int, bytes]]]:
    with AnyReader([bag], default_typestore=TYPESTORE) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        return types, [(c.topic, t, bytes(d)) for c, t, d in reader.messages()]


def rewrite(folder: Path, types: dict[str, str], messages: list[tuple[str, int, bytes]],
            episode_starts: set[int], compress: bool, markers: bool,
            checkpoint: bool = False, rounded: bool = False) -> dict[str, float]:
    """Write the messages in one layout; its size and the time writing (and fsyncing) took."""
    topics = {t: m for t, m in types.items() if markers or t != MARKERS}
    start = time.perf_counter()
    rec = BagRecorder(folder, topics, compress=compress)
    for topic, stamp, data in messages:
        if topic not in topics:
            continue
        if checkpoint and topic == OBSERVATION and stamp in episode_starts:
            rec.checkpoint()  # the runner checkpoints as an episode ends
        if rounded and topic == ESTIMATE:
            data = reduce_precision_cdr(data, deserialize_message(data, PointCloud2),
                                        DEFAULT_POSITION_BITS, DEFAULT_COVARIANCE_BITS)
        rec.write(topic, stamp, data)
    rec.close()
    return {"bytes": folder_bytes(folder), "write_s": round(time.perf_counter() - start, 3)}


def measure(tmp: Path, episodes: int, steps: int, method: str, seed: int) -> dict:
    """One graph run of ``method``: its layouts' sizes and bytes per step per topic."""
    run = tmp / f"run-{method}"
    record_run(run, episodes, steps, method, seed)
    live_bytes = folder_bytes(run / "bag")
    _, records = load_metrics(run / "metrics.json")
    types, messages = read(run / "bag")
    obs_times = [s for t, s, _ in messages if t == OBSERVATION]
    count = len(obs_times)
    # Receive time of each episode's first observation: where the runner's checkpoint falls.
    starts = {obs_times[k * (steps + 1)] for k in range(1, len(records))
              if k * (steps + 1) < count}
    layouts = {name: rewrite(tmp / f"{method}-layout{i}", types, messages, starts, **kw)
               for i, (name, kw) in enumerate(LAYOUTS.items())}
    per_topic: dict[str, dict[str, float]] = {}
    for i, topic in enumerate(sorted(types)):
        raw = [m for m in messages if m[0] == topic]
        if not raw:  # a topic with a connection but nothing recorded
            per_topic[topic] = {"messages": 0}
            continue
        alone = rewrite(tmp / f"{method}-topic{i}", {topic: types[topic]}, raw, starts,
                        compress=True, markers=True, checkpoint=True)
        empty = rewrite(tmp / f"{method}-empty{i}", {topic: types[topic]}, [], starts,
                        compress=True, markers=True)
        per_topic[topic] = {
            "messages": len(raw),
            "message_bytes": round(sum(len(d) for _, _, d in raw) / len(raw)),
            "raw_bytes_per_step": round(sum(len(d) for _, _, d in raw) / count),
            "zstd_bytes_per_step": round((alone["bytes"] - empty["bytes"]) / count)}
    return {"recorded_steps": count, "live_bag_bytes": live_bytes, "layouts": layouts,
            "bytes_per_step": {name: round(v["bytes"] / count) for name, v in layouts.items()},
            "per_topic": per_topic}


def runnable(method: str) -> bool:
    try:
        make_estimator(method, "paper")
    except Exception:  # noqa: BLE001 - a model or module not in this tree
        return False
    return True


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--steps", type=int, default=2)
    parser.add_argument("--methods", nargs="+", default=list(METHODS))
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "bags.json")
    args = parser.parse_args()
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    os.environ.setdefault("ROS_DOMAIN_ID", str(1 + os.getpid() % 100))
    # A method whose model files are missing is projected with the learned one's figures.
    proxy = {m: (m if runnable(m) else PAPER_METHOD) for m in args.methods}
    measured: dict[str, dict] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for method in sorted(set(proxy.values()), key=list(METHODS).index):
            measured[method] = measure(Path(tmp), args.episodes, args.steps, method, args.seed)
            print(f"{method}: " + ", ".join(f"{n.split(':')[0]} {b} B/step"
                                           for n, b in measured[method]["bytes_per_step"].items()))
    # The full main job: every condition of tissue_study.study in every scenario, 200 episodes,
    # less those read off a longer twin's run (tissue_study.twin_prefix), which record no bag.
    plan = [c for _, c in split_plan([(s, c) for s in SCENARIO_ORDER for c in conditions()])[0]]
    job_steps = sum(MAIN_JOB_EPISODES * (c.steps + 1) for c in plan)
    projected = {name: round(sum(MAIN_JOB_EPISODES * (c.steps + 1)
                                 * measured[proxy.get(c.method, PAPER_METHOD)]["bytes_per_step"][name]
                                 for c in plan) / 1e6, 1) for name in LAYOUTS}
    results = {"machine": machine(), "episodes": args.episodes, "steps": args.steps,
               "scenario": "paper", "seed": args.seed, "proxy": proxy, "methods": measured,
               "main_job": {"recorded_conditions": len(plan), "episodes_per_condition": MAIN_JOB_EPISODES,
                            "steps": job_steps, "projected_mb": projected,
                            "target_mb": 250, "met": projected[AFTER] <= 250}}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, indent=1))
    main_method = PAPER_METHOD if PAPER_METHOD in measured else next(iter(measured))
    print(f"{main_method}: {args.episodes} episodes x {args.steps} steps")
    print(f"{'topic':28} {'msg B':>8} {'raw B/step':>11} {'zstd B/step':>12}")
    for topic, v in measured[main_method]["per_topic"].items():
        if not v["messages"]:
            continue
        print(f"{topic:28} {v['message_bytes']:8} {v['raw_bytes_per_step']:11} "
              f"{v['zstd_bytes_per_step']:12}")
    for name in LAYOUTS:
        print(f"{name:50} main job {projected[name]:8.1f} MB")
    print(f"main job: {len(plan)} recorded conditions, {job_steps} steps; before {projected[BEFORE]} MB, "
          f"after {projected[AFTER]} MB (target 250)")


if __name__ == "__main__":
    main()
