"""Bytes per step across the wire when the graph is split over two hosts.

Two network namespaces joined by a veth pair (``tissue_study.graphs.netns``, needs root) stand for
the robot's host (simulator, runner) and the compute host (estimator, planner). Per estimator
method, one seeded run; the veth's byte counters are sampled after every finished episode, so
the steady figure leaves out start-up (discovery). What each topic contributes is the CDR
payload the runner recorded times the readers on the other side; the rest of the measured
bytes is RTPS, UDP, IP and Ethernet headers, fragmentation, reliable-protocol heartbeats and
acknowledgements and discovery announcements. A step is one observation -> estimate -> pull
(as in bench_bags): an episode of S pulls has S + 1. Writes bench/results/two_hosts.json. Usage:
    sudo .venv/bin/python bench/bench_two_hosts.py [--episodes 30] [--methods gaussian learned]
"""
from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from collections import Counter
from pathlib import Path

from mcap.reader import make_reader

from tissue_record.params_file import RUNNER_NODE, node_params, write_params
from tissue_study.configure import load_params, with_overrides
from tissue_study.experiment.host import machine
from tissue_study.graphs.netns import HostPair, graph_on_two_hosts


FUSING = ("gaussian", "residual_mlp")
"""Methods whose estimator subscribes the executed pulls (fusion on by default)."""


def crossing_readers(method: str, runner_on_robot: bool) -> dict[str, tuple[str, int]]:
    """Topic -> (direction, readers on the other host): a = the simulator's host, b = the
    estimator's and planner's; the runner on a or b. User data goes unicast, one copy to each
    matched reader (Fast DDS's default; assumed, not measured apart)."""
    r = 0 if runner_on_robot else 1    # the runner reads every topic
    readers = {"/tissue/observation": ("a->b", 1 + r),          # estimator (+ runner)
               "/tissue/mesh_estimate": ("b->a", 1 - r),        # runner, where it is on a
               "/tissue/pull_command": ("b->a", 2 - r),         # simulator (+ runner)
               "/tissue/target": ("a->b", 1 + r),               # planner (+ runner), once
               "/tissue/mesh_true": ("a->b", r + (method == "oracle")),  # (runner, oracle)
               "/tissue/pull_executed": ("a->b", r + (method in FUSING))}  # (runner, estimator)
    return {topic: rd for topic, rd in readers.items() if rd[1] > 0}


def payload(bag: Path) -> tuple[Counter, Counter]:
    sizes: Counter = Counter()
    counts: Counter = Counter()
    with open(next(bag.glob("*.mcap")), "rb") as f:
        for _, channel, message in make_reader(f).iter_messages():
            sizes[channel.topic] += len(message.data)
            counts[channel.topic] += 1
    return sizes, counts


def _completed(metrics: Path) -> int:
    try:
        return int(json.loads(metrics.read_text())["episodes_completed"])
    except (OSError, ValueError, KeyError):
        return 0


def measure(method: str, episodes: int, steps: int, transports: str | None,
            domain: str, runner_on_robot: bool = True) -> dict:
    params = with_overrides(load_params(), episodes=episodes, steps=steps, seed=0, method=method)
    node_params(params, RUNNER_NODE)["progress"] = False
    # The estimates as they crossed the wire, posterior modes included, for the byte counts.
    node_params(params, RUNNER_NODE)["record_modes"] = True
    with tempfile.TemporaryDirectory() as tmp, HostPair.create() as pair:
        write_params(params, Path(tmp) / "params.yaml")
        out = Path(tmp) / "run"
        samples: dict[int, tuple[float, dict[str, int]]] = {}

        def sample() -> None:
            done = _completed(out / "metrics.json")
            if done and done not in samples:
                samples[done] = (time.monotonic(), pair.a.counters())

        code = graph_on_two_hosts(pair, Path(tmp) / "params.yaml", out, domain_id=domain,
                                  timeout=600, poll=sample, transports=transports,
                                  runner_on_robot=runner_on_robot)
        sample()
        total = pair.a.counters()
        assert code == 0, (out / "graph.log").read_text()[-3000:]
        sizes, counts = payload(out / "bag")
    first, last = min(samples), max(samples)
    (t0, c0), (t1, c1) = samples[first], samples[last]
    span_steps = (last - first) * (steps + 1)
    wire = {"a->b": (c1["tx_bytes"] - c0["tx_bytes"]) / span_steps,
            "b->a": (c1["rx_bytes"] - c0["rx_bytes"]) / span_steps}
    run_steps = episodes * (steps + 1)
    topics = {}
    for topic, (direction, readers) in crossing_readers(method, runner_on_robot).items():
        topics[topic] = {"direction": direction, "readers_across": readers,
                         "message_bytes": round(sizes[topic] / max(counts[topic], 1)),
                         "bytes_per_step": round(sizes[topic] * readers / run_steps)}
    modelled = {d: sum(t["bytes_per_step"] for t in topics.values() if t["direction"] == d)
                for d in wire}
    return {
        "method": method, "transports": transports or "default (SHM + UDPv4)",
        "runner": "robot host (a)" if runner_on_robot else "compute host (b)",
        "episodes": episodes, "steps": steps,
        "wire_bytes_per_step": {d: round(v) for d, v in wire.items()},
        "wire_bytes_per_step_both": round(sum(wire.values())),
        "payload_bytes_per_step": modelled,
        "overhead_share": {d: round(1 - modelled[d] / wire[d], 3) for d in wire},
        "topics": dict(sorted(topics.items(), key=lambda kv: -kv[1]["bytes_per_step"])),
        "startup_bytes_both": c0["tx_bytes"] + c0["rx_bytes"],
        "run_bytes_both": total["tx_bytes"] + total["rx_bytes"],
        "packets_per_step_both": round((c1["tx_packets"] - c0["tx_packets"]
                                        + c1["rx_packets"] - c0["rx_packets"]) / span_steps, 1),
        "steps_per_s": round(span_steps / (t1 - t0), 1),
    }


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--episodes", type=int, default=30)
    parser.add_argument("--steps", type=int, default=2)
    parser.add_argument("--methods", nargs="+",
                        default=["residual_mlp", "gaussian", "learned", "oracle"])
    parser.add_argument("--udp-check", default="gaussian",
                        help="also run this method with FASTDDS_BUILTIN_TRANSPORTS=UDPv4 ('' = no)")
    parser.add_argument("--runner-check", default="gaussian",
                        help="also run this method with the runner on the compute host ('' = no)")
    parser.add_argument("--out", type=Path,
                        default=Path(__file__).parent / "results" / "two_hosts.json")
    args = parser.parse_args()
    domain = os.environ.get("ROS_DOMAIN_ID", str(1 + os.getpid() % 100))
    runs = [(m, None, True) for m in args.methods]
    runs += [(args.udp_check, "UDPv4", True)] if args.udp_check else []
    runs += [(args.runner_check, None, False)] if args.runner_check else []
    results: dict = {"machine": machine(), "load_average_before": os.getloadavg()[0],
                     "runs": []}
    for method, transports, runner_on_robot in runs:
        result = measure(method, args.episodes, args.steps, transports, domain, runner_on_robot)
        results["runs"].append(result)
        print(json.dumps({k: result[k] for k in ("method", "transports", "runner",
                                                 "wire_bytes_per_step",
                                                 "payload_bytes_per_step", "steps_per_s")}))
    results["load_average_after"] = os.getloadavg()[0]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, indent=1))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
