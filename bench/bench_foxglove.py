"""What watching a run in Foxglove costs the graph: episode throughput with no bridge, with an
idle ``tissue-foxglove`` (no client), with a client subscribed to every channel, and with one
subscribed to every channel but ``/tissue/markers`` (which the runner draws only for a
subscriber: that cost is the runner's, not the bridge's).

Each condition is one ``tissue_study.graphs.graph.run_graph`` (four node processes over DDS, the bag
recorded as in the study); the conditions run back to back, interleaved, ``--repeats`` times.
Steady throughput counts from the first recorded episode's reset to its last episode's last
message (start-up, discovery and warm-up excluded), as bench_throughput.py does. The CPU cost:
every CPU second an episode took in the graph's four processes (start-up included), the bridge
and the client, against the graph's alone without a bridge; on this CPU-bound 2-core machine it
is what the throughput would lose if the machine's speed held still (the throughput itself
swings by 10-20% from run to run with the shared host). The client is
``tissue_foxglove.wsclient`` in a thread of this process (it reads and counts every frame, it
decodes nothing), on the same 2 cores as the graph. Writes bench/results/foxglove.json. Usage:
    .venv/bin/python bench/bench_foxglove.py [--episodes 300] [--steps 2] [--method gaussian]
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from tissue_foxglove.wsclient import FoxgloveClient, MessageData
from tissue_record.bag.steplog import StepLog
from tissue_record.metrics import load_metrics
from tissue_study.configure import load_params
from tissue_study.experiment.host import kernel_record, machine
from tissue_study.graphs.graph import run_graph


CONDITIONS = ("no_bridge", "idle_bridge", "all_channels", "all_but_markers")


def cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def children_cpu_seconds() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


class Viewer(threading.Thread):
    """A Foxglove client reading everything it subscribed to until ``stop``."""

    def __init__(self, url: str, skip: set[str]) -> None:
        super().__init__(daemon=True)
        self.client = FoxgloveClient(url)
        self.client.wait_for(lambda: len(self.client.channels) >= 9, 10, "channels")
        self.client.subscribe(c for c, ch in self.client.channels.items() if ch["topic"] not in skip)
        self.messages: dict[str, int] = {}
        self.bytes = 0
        self.stop = threading.Event()

    def run(self) -> None:
        while not self.stop.is_set():
            msg = self.client.recv(0.2)
            if isinstance(msg, MessageData):
                topic = self.client.topic_of(msg)
                self.messages[topic] = self.messages.get(topic, 0) + 1
                self.bytes += len(msg.payload)
        self.client.close()


def run(condition: str, args: argparse.Namespace) -> dict:
    params = load_params()
    params["tissue_runner"]["ros__parameters"].update(episodes=args.episodes, steps=args.steps,
                                                      progress=False)
    params["tissue_estimator"]["ros__parameters"]["method"] = args.method
    bridge = viewer = None
    with tempfile.TemporaryDirectory() as tmp:
        try:
            if condition != "no_bridge":
                with socket.socket() as s:
                    s.bind(("127.0.0.1", 0))
                    port = s.getsockname()[1]
                bridge = subprocess.Popen(
                    [str(Path(sys.executable).parent / "tissue-foxglove"), "--ros-args", "-p",
                     f"port:={port}"],
                    stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
                deadline = time.monotonic() + 20
                while True:
                    try:
                        with socket.create_connection(("127.0.0.1", port), timeout=1):
                            break
                    except OSError:
                        if time.monotonic() > deadline:
                            raise
                        time.sleep(0.1)
                if condition != "idle_bridge":
                    skip = {"/tissue/markers"} if "but_markers" in condition else set()
                    viewer = Viewer(f"ws://127.0.0.1:{port}", skip)
                    viewer.start()
            load = os.getloadavg()[0]
            bridge_cpu_before = cpu_seconds(bridge.pid) if bridge is not None else 0.0
            client_cpu_before = time.process_time()  # this process: the client's thread
            # The graph's four node processes, once run_graph has waited for them (the bridge,
            # still running, is not among them).
            graph_cpu_before = children_cpu_seconds()
            start = time.perf_counter()
            code = run_graph(params, Path(tmp) / "run", quiet=True)
            wall = time.perf_counter() - start
            client_cpu = time.process_time() - client_cpu_before
            graph_cpu = children_cpu_seconds() - graph_cpu_before
            bridge_cpu = cpu_seconds(bridge.pid) - bridge_cpu_before if bridge is not None else None
            _, records = load_metrics(Path(tmp) / "run" / "metrics.json")
            log = StepLog.from_bag(Path(tmp) / "run" / "bag")
        finally:
            if viewer is not None:
                viewer.stop.set()
                viewer.join(10)
            if bridge is not None and bridge.poll() is None:
                os.killpg(bridge.pid, signal.SIGINT)
                bridge.wait(20)
    assert code == 0, f"{condition}: graph run failed with {code}"
    last = max(t for per_topic in log.received.values() for t in per_topic.values())
    first_reset = records[0].reset_ns
    assert first_reset is not None
    span = (last - first_reset) / 1e9
    out = {"condition": condition, "steady_episodes_per_s": round(len(records) / span, 2),
           "steady_s": round(span, 2), "wall_s": round(wall, 2), "load_1min_before": round(load, 2),
           # CPU seconds while the graph ran (start-up included): the bridge process, and this
           # process (its client thread; run_graph itself only waits).
           "graph_cpu_s": round(graph_cpu, 2),
           "graph_cpu_ms_per_episode": round(1e3 * graph_cpu / len(records), 2),
           "bridge_cpu_s": None if bridge_cpu is None else round(bridge_cpu, 2),
           "bench_process_cpu_s": round(client_cpu, 2)}
    if viewer is not None:
        out["client_messages"] = dict(sorted(viewer.messages.items()))
        out["client_mb"] = round(viewer.bytes / 1e6, 1)
        out["client_mb_per_s"] = round(viewer.bytes / 1e6 / span, 1)
    return out


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--episodes", type=int, default=300)
    parser.add_argument("--steps", type=int, default=2)
    parser.add_argument("--method", default="gaussian")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--conditions", nargs="+", choices=CONDITIONS, default=list(CONDITIONS))
    parser.add_argument("--out", type=Path,
                        default=Path(__file__).parent / "results" / "foxglove.json")
    args = parser.parse_args()
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    # A domain of its own (as the tests; above the few a study's workers take): another graph on
    # this machine must not join the runs. Should one share it all the same, the runner refuses
    # to run (a second simulator) and the run is tried again.
    os.environ.setdefault("ROS_DOMAIN_ID", str(40 + os.getpid() % 60))
    runs = []
    for repeat in range(args.repeats):
        for condition in args.conditions:
            failures = []
            while True:
                try:
                    result = run(condition, args)
                    break
                except AssertionError as err:
                    failures.append(str(err))
                    print(f"{condition}: {err}; trying again", flush=True)
                    if len(failures) == 3:
                        raise SystemExit(f"{condition} failed three times") from None
            result["repeat"], result["failed_tries"] = repeat, failures
            runs.append(result)
            print(json.dumps(result), flush=True)
    summary = {}
    base = statistics.median(r["steady_episodes_per_s"] for r in runs if r["condition"] == "no_bridge") \
        if "no_bridge" in args.conditions else None
    def cpu_per_episode(r: dict) -> float:
        """All the CPU an episode cost: the graph's, the bridge's and the client's."""
        extra = (r["bridge_cpu_s"] or 0.0) + (r["bench_process_cpu_s"] if r.get("client_mb")
                                              else 0.0)
        return 1e3 * (r["graph_cpu_s"] + extra) / args.episodes

    base_cpu = statistics.median(cpu_per_episode(r) for r in runs
                                 if r["condition"] == "no_bridge") \
        if "no_bridge" in args.conditions else None
    for condition in args.conditions:
        rates = [r["steady_episodes_per_s"] for r in runs if r["condition"] == condition]
        median = statistics.median(rates)
        cpu = statistics.median(cpu_per_episode(r) for r in runs if r["condition"] == condition)
        summary[condition] = {"episodes_per_s": rates, "median": median,
                              "drop_vs_no_bridge_pct": None if base is None
                              else round(100 * (1 - median / base), 1),
                              "cpu_ms_per_episode_median": round(cpu, 2),
                              "cpu_vs_no_bridge_pct": None if base_cpu is None
                              else round(100 * (cpu / base_cpu - 1), 1)}
        print(f"{condition:16s} median {median:6.2f} ep/s  runs {rates}  "
              f"drop {summary[condition]['drop_vs_no_bridge_pct']}%  CPU {cpu:.1f} ms/episode "
              f"({summary[condition]['cpu_vs_no_bridge_pct']:+}%)")
    results = {"machine": machine(), "kernels": kernel_record(), "episodes": args.episodes,
               "steps": args.steps, "method": args.method, "repeats": args.repeats,
               "summary": summary, "runs": runs}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
