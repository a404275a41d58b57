"""``tissue-experiment``: the paper's study through the ROS graph, then the report.

For each scenario (``paper``, then ``beyond_edge``) and on the same seeded episodes: every
estimator (``tissue_estimator.estimators.METHODS``), single- and two-step, 200 candidates; the
two-step conditions of the estimators that fuse with fusion off as well; the best estimator
(``study.BEST_METHOD``) with each planner objective; and the oracle with 500, 1,000 and 2,000
candidates (single step). ``tissue_runner.study`` defines them. Each condition is one runner
process, with its bag and metrics under ``bags/<run>/<scenario>/<condition>/``, served by a
simulator, an estimator and a planner that each worker keeps running across a scenario's
conditions (``session``;
``--fresh-graphs``: a whole graph per condition); the report is ``bags/<run>/report.md``.

A single-step condition whose two-step twin is in the plan is not run: its episodes are the
twin's first steps (``study.longer_twin`` says why), so its folder is written from the twin's
once that has run (``prefix``: metrics.json and params.yaml; the twin's bag holds its messages).
``--run-every-condition`` runs it in a graph of its own instead.

``--shard I/N`` runs only shard I of N of those runs (``tissue_runner.shard``: numbered from 1,
the same split on every machine); ``tissue-report --merge`` puts the N shard folders together.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import signal
import threading
import time
from collections.abc import Callable
from datetime import datetime
from pathlib import Path
from typing import Any

from tqdm import tqdm

from .graph import interrupt_on_signal, run_graph
from .session import Session
from .metrics import METRICS_FILE
from .params import condition_params, load_params, params_digest
from .prefix import PREFIX_KEY, split_plan, write_prefix_condition
from .report import build_report
from .report.load import LOAD_WORKERS
from .report.preload import BackgroundLoader
from .shard import SHARD_KEY, Run, Shard, parse_shard, run_key, shard_plan, shard_record
from .study import SCENARIO_ORDER, Condition, condition_names, conditions


def cpu_probe() -> float:
    """Milliseconds a fixed pure-Python loop takes here now: how fast this (shared, virtual)
    machine runs at the moment, so two runs' times can be compared (recorded in
    experiment.json at the start and the end of the study)."""
    started = time.perf_counter()
    total = 0
    for i in range(1_000_000):
        total += i & 7
    return round((time.perf_counter() - started) * 1e3, 1)


def machine() -> str:
    model = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    mem = ""
    try:
        kb = int(Path("/proc/meminfo").read_text().split()[1])
        mem = f", {kb / 2**20:.0f} GiB"
    except (OSError, ValueError, IndexError):
        pass
    return f"{os.cpu_count()} cores, {model}{mem}, {platform.system()} {platform.release()}"


def _completed(folder: Path) -> int:
    try:
        return len(json.loads((folder / METRICS_FILE).read_text())["episode_records"])
    except (OSError, ValueError, KeyError):
        return 0


def plan_runs(scenarios: list[str], chosen: list[Condition], prefixes: bool = True
              ) -> tuple[list[Run], list[Run], dict[Run, Run]]:
    """The plan (each scenario with each chosen condition), the runs of it that need a graph,
    and each other run's source run (``prefix.split_plan``; with ``prefixes`` False, none)."""
    plan = [(s, c) for s in scenarios for c in chosen]
    graph_runs, sources = split_plan(plan) if prefixes else (list(plan), {})
    return plan, graph_runs, sources


def run_experiment(run_dir: Path, episodes: int, seed: int, scenarios: list[str],
                   jobs: int = 1, params_file: Path | None = None,
                   only: list[str] | None = None, stop: threading.Event | None = None,
                   chosen: list[Condition] | None = None, fresh_graphs: bool = False,
                   shard: Shard | None = None,
                   on_finished: Callable[[Path], None] | None = None,
                   prefixes: bool = True) -> dict:
    """Run every condition (or those named in ``only``) of every scenario; returns the
    experiment record, also written to experiment.json. ``chosen``: these conditions instead
    of the study's (a custom study, tests). ``shard``: only that shard's part of the plan
    (``shard.shard_plan``; ValueError if the plan has fewer runs than shards); the record keeps
    the full plan in ``conditions`` and the shard's runs under ``shard``. Setting ``stop``
    (Ctrl-C) stops the running graphs and starts no more. Each worker keeps its simulator,
    estimator and planner running across the conditions of a scenario (``session.Session``);
    ``fresh_graphs``: one whole graph per condition instead. ``on_finished`` is called with
    each condition's folder once its runner has ended (the report's ``BackgroundLoader``).
    ``prefixes``: a condition whose longer twin is in the plan (``study.longer_twin``) is read
    off the twin's run once it has ended (``prefix``; experiment.json's ``prefix.PREFIX_KEY``)
    instead of running a graph of its own; False: every condition runs."""
    stop = stop or threading.Event()
    base = load_params(params_file)
    chosen = [c for c in (conditions() if chosen is None else chosen)
              if only is None or c.name in only]
    plan, graph_runs, sources = plan_runs(scenarios, chosen, prefixes)
    record: dict[str, Any] = {"seed": seed, "episodes": episodes, "scenarios": scenarios,
              "conditions": {s: [c.name for c in chosen] for s in scenarios},
              "params_sha256": params_digest(base),
              "elapsed_s": {}, "exit_codes": {}, "machine": machine(),
              "started": datetime.now().isoformat(timespec="seconds"), "jobs": jobs,
              "graphs": "one per condition" if fresh_graphs else "sessions",
              "cpu_probe_ms": {"start": cpu_probe()}}
    if shard is not None:  # a read-off run goes with its source
        graph_runs = shard_plan(graph_runs, shard, episodes)
        sources = {run: source for run, source in sources.items() if source in graph_runs}
        record[SHARD_KEY] = shard_record(shard, [r for r in plan
                                                 if r in graph_runs or r in sources])
    if sources:
        record[PREFIX_KEY] = {run_key(*r): run_key(*source) for r, source in sources.items()}
    read_off = {run: [r for r, source in sources.items() if source == run] for run in graph_runs}
    run_dir.mkdir(parents=True, exist_ok=True)
    # Each concurrent graph gets its own DDS domain so their topics never mix.
    base_domain = int(os.environ.get("ROS_DOMAIN_ID", "0"))
    queue = list(graph_runs)
    lock = threading.Lock()
    active: dict[str, Path] = {}
    finished: list[int] = [0]  # episodes of finished conditions

    def worker(slot: int) -> None:
        env = {"ROS_DOMAIN_ID": str((base_domain + slot) % 101),
               "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
        session: Session | None = None
        sessions = 0
        try:
            while True:
                with lock:
                    if not queue or stop.is_set():
                        return
                    scenario, c = queue.pop(0)
                    key = f"{scenario}/{c.name}"
                    folder = run_dir / scenario / c.name
                    active[key] = folder
                start = time.monotonic()
                code = -1  # stays so if the graph could not even start
                try:
                    params = condition_params(base, scenario, seed, episodes, c)
                    with open(run_dir / "runner.log", "ab") as log:
                        if fresh_graphs:
                            code = run_graph(params, folder, quiet=True, env=env,
                                             runner_output=log.fileno(), stop=stop)
                        else:
                            if session is None or not session.serves(params):
                                if session is not None:
                                    session.close()
                                sessions += 1
                                session = Session(params, run_dir / "sessions" /
                                                  f"{scenario}-worker{slot}-{sessions}", env)
                            code = session.run(params, folder, log.fileno(), stop)
                            if code != 0:  # a node may be wedged: the next condition starts anew
                                session.close()
                                session = None
                except Exception as err:  # noqa: BLE001 - recorded, and the run fails at the end
                    record.setdefault("errors", {})[key] = repr(err)
                finally:
                    with lock:
                        record["elapsed_s"][key] = round(time.monotonic() - start, 1)
                        record["exit_codes"][key] = code
                        del active[key]
                        finished[0] += _completed(folder)
                    if on_finished is not None and (folder / METRICS_FILE).exists():
                        on_finished(folder)
                    for run in read_off[(scenario, c)]:
                        read_prefix(run, folder, code)
        finally:
            if session is not None:
                session.close()

    def read_prefix(run: tuple[str, Condition], source: Path, code: int) -> None:
        """Write a read-off run's folder from its source's; its exit code is the source's."""
        key, folder, start = run_key(*run), run_dir / run[0] / run[1].name, time.monotonic()
        try:
            write_prefix_condition(source, folder, run[1], base, run[0], seed, episodes)
        except (OSError, ValueError, KeyError, TypeError) as err:
            code = -1
            with lock:
                record.setdefault("errors", {})[key] = f"read off {source.name}: {err!r}"
        with lock:
            record["elapsed_s"][key] = round(time.monotonic() - start, 1)
            record["exit_codes"][key] = code
            finished[0] += _completed(folder)
        if on_finished is not None and code != -1:
            on_finished(folder)

    start = time.monotonic()
    threads = [threading.Thread(target=worker, args=(slot,)) for slot in range(jobs)]
    for t in threads:
        t.start()
    try:
        with tqdm(total=(len(graph_runs) + len(sources)) * episodes, unit="ep",
                  desc="experiment", dynamic_ncols=True) as bar:
            while any(t.is_alive() for t in threads):
                with lock:
                    done = finished[0] + sum(_completed(f) for f in active.values())
                    bar.set_postfix_str(", ".join(active) or "", refresh=False)
                bar.update(done - bar.n)
                time.sleep(0.5)
            bar.update(finished[0] - bar.n)
    finally:
        # Ctrl-C: tell the workers, which stop their graphs (every process, bags closed).
        if any(t.is_alive() for t in threads):
            stop.set()
        for t in threads:
            t.join()
    record["planned"] = len(graph_runs) + len(sources)
    order = [run_key(*r) for r in plan]  # plan order, not the order the runs ended in
    for key in ("elapsed_s", "exit_codes"):
        record[key] = {k: record[key][k] for k in order if k in record[key]}
    record["total_elapsed_s"] = round(time.monotonic() - start, 1)
    record["cpu_probe_ms"]["end"] = cpu_probe()
    (run_dir / "experiment.json").write_text(json.dumps(record, indent=1))
    return record


def _shard_argument(text: str) -> Shard:
    try:
        return parse_shard(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err)) from None


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--quick", action="store_true", help="a short run: 10 episodes")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--scenarios", nargs="+", default=list(SCENARIO_ORDER), choices=SCENARIO_ORDER)
    parser.add_argument("--run", help="run name (default: experiment-<time>)")
    parser.add_argument("--root", type=Path, default=Path("bags"), help="where run folders go")
    parser.add_argument("--jobs", type=int, default=2, help="conditions run concurrently")
    parser.add_argument("--params", type=Path, help="graph params YAML (default: the shipped one)")
    parser.add_argument("--conditions", nargs="+", choices=condition_names(),
                        help="run only these conditions (default: all)")
    parser.add_argument("--fresh-graphs", action="store_true",
                        help="start a whole graph per condition (default: each worker keeps its "
                             "simulator, estimator and planner across a scenario's conditions)")
    parser.add_argument("--run-every-condition", action="store_true",
                        help="run each one-step condition in a graph of its own (default: read "
                             "it off its two-step twin's first steps, the same episodes)")
    parser.add_argument("--shard", type=_shard_argument, metavar="I/N",
                        help="run only shard I of N of the plan (numbered from 1; every shard "
                             "with the same other arguments); `tissue-report --merge` puts the "
                             "N shard folders together")
    args = parser.parse_args(argv)
    episodes = 10 if args.quick else args.episodes
    try:
        load_params(args.params)  # a bad file is one error line, before any graph starts
    except (OSError, ValueError) as err:
        parser.error(str(err))
    names = set(args.conditions or condition_names())
    runs = len(plan_runs(list(dict.fromkeys(args.scenarios)),
                         [c for c in conditions() if c.name in names],
                         not args.run_every_condition)[1])
    if args.shard and args.shard.count > runs:
        parser.error(f"--shard {args.shard}: the plan has {runs} graph run(s) (scenarios x "
                     f"conditions, less those read off a longer twin), so at most {runs} shards")
    suffix = f"-shard{args.shard.index}of{args.shard.count}" if args.shard else ""
    run_dir = args.root / (args.run or f"experiment-{datetime.now():%Y%m%d-%H%M%S}{suffix}")
    if run_dir.exists() and any(run_dir.iterdir()):
        parser.error(f"{run_dir} exists and is not empty; choose another --run")
    signal.signal(signal.SIGTERM, interrupt_on_signal)
    loader = BackgroundLoader()  # reads each finished condition's folder while the rest run
    try:
        try:
            record = run_experiment(run_dir, episodes, args.seed, args.scenarios, args.jobs,
                                    args.params, args.conditions, fresh_graphs=args.fresh_graphs,
                                    shard=args.shard, on_finished=loader.submit,
                                    prefixes=not args.run_every_condition)
        except KeyboardInterrupt:
            print(f"interrupted; what ran is in {run_dir}")
            raise SystemExit(130) from None
        started = time.monotonic()
        # The study's processes have all ended, though the load average shows them for a
        # minute yet: every core the report may use is free.
        build_report(run_dir, workers=LOAD_WORKERS, preloaded=loader)
    finally:
        loader.close()
    failed = {k: v for k, v in record["exit_codes"].items() if v != 0}
    print(f"report: {run_dir / 'report.md'} (study {record['total_elapsed_s']:.0f} s, "
          f"report {time.monotonic() - started:.0f} s)")
    if failed or len(record["exit_codes"]) < record["planned"]:
        print(f"conditions with failed episodes or errors: {failed} {record.get('errors', '')}")
        raise SystemExit(1)


if __name__ == "__main__":
    main()
