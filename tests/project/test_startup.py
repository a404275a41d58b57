"""Start-up that neither loses nor hides (issue 30): a missing node is named (tissue-doctor, the
runner's one FATAL line within startup_timeout), and the first episode after a cold start of
every node, with no warm-up, gets its estimate and its pull (discovery.MatchedPublisher)."""
from __future__ import annotations

import pytest

import subprocess
import time

from conftest import executable

from tissue_contract import roles, topics


pytestmark = pytest.mark.graph
"""Starts node processes or studies: the graph tier (tests/conftest.py)."""


def _doctor(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([executable("tissue-doctor"), *args], capture_output=True, text=True,
                          timeout=60)


def test_a_missing_planner_is_named_by_the_doctor_and_the_runner(start_node, tmp_path):
    start_node("tissue-sim")
    start_node("tissue-estimator", "--ros-args", "-p", "method:=naive")
    missing = roles.missing_line(roles.PLANNER)
    doctor = _doctor("--wait", "4")
    assert doctor.returncode == 1, doctor.stdout + doctor.stderr
    assert [line for line in doctor.stdout.splitlines() if line.startswith("no planner")] == [
        missing]
    assert "/tissue/observation: publishers /tissue_sim [reliable]" in doctor.stdout

    timeout = 6.0
    started = time.monotonic()
    runner = start_node("tissue-runner", "--ros-args", "-p", f"startup_timeout:={timeout}",
                        "-p", f"output:={tmp_path / 'run'}", "-p", "progress:=false")
    runner.proc.wait(timeout=60)
    took = time.monotonic() - started
    log = runner.log()
    assert runner.proc.returncode == 1, log
    fatal = [line for line in log.splitlines() if "FATAL" in line or "ERROR" in line]
    assert len(fatal) == 1 and fatal[0].endswith(f"cannot start: {missing}"), log
    assert "WARN" not in log and "Traceback" not in log, log
    assert took <= timeout + 5.0, took

    planner = start_node("tissue-planner", "--ros-args", "-p", "num_candidates:=50")
    deadline = time.monotonic() + 60
    while "target x" not in planner.log() and time.monotonic() < deadline:  # it is up
        time.sleep(0.2)
    full = _doctor("--wait", "4")
    assert full.returncode == 0, full.stdout + full.stderr
    assert "nothing is missing" in full.stdout.splitlines()
    # The runner is optional (a real system runs without one), said as such.
    assert full.stdout.splitlines()[-1] == roles.missing_line(roles.RUNNER)


ROUNDS, GRAPHS = 4, 5
"""Cold starts: GRAPHS graphs at once (each in its own namespace), ROUNDS times: 20 in all."""


def test_the_first_episode_after_a_cold_start_gets_its_estimate_and_pull(start_node, client):
    """Every node started at once, then one reset as soon as the graph is complete, as a runner
    without warm-up does: the episode's first estimate and its pull arrive, every time."""
    from nav_msgs.msg import Path
    from sensor_msgs.msg import PointCloud2
    from std_srvs.srv import Trigger

    from tissue_contract import qos
    from tissue_contract.runtime import discovery
    from tissue_contract.codecs import decode_reset_reply, stamp_to_ns

    node = client.node
    started = time.monotonic()
    got = []
    for round_ in range(ROUNDS):
        names = [f"/cold{round_}_{g}" for g in range(GRAPHS)]
        received: dict[str, dict[str, set[int]]] = {ns: {"estimate": set(), "pull": set()}
                                                    for ns in names}
        subs, resets, graphs = [], {}, {ns: [] for ns in names}
        for ns in names:
            subs.append(node.create_subscription(
                PointCloud2, topics.resolve(topics.MESH_ESTIMATE_TOPIC, ns),
                lambda m, got=received[ns]: got["estimate"].add(stamp_to_ns(m.header.stamp)),
                qos.reliable()))
            subs.append(node.create_subscription(
                Path, topics.resolve(topics.PULL_COMMAND_TOPIC, ns),
                lambda m, got=received[ns]: got["pull"].add(stamp_to_ns(m.header.stamp)),
                qos.reliable()))
            resets[ns] = node.create_client(Trigger, topics.resolve(topics.RESET_SERVICE, ns))
            for exe, *args in (("tissue-sim", "-p", "pulls_per_episode:=1"),
                               ("tissue-estimator", "-p", "method:=naive"),
                               ("tissue-planner", "-p", "num_candidates:=50", "-p",
                                "fast_scoring:=false")):
                graphs[ns].append(start_node(exe, "--ros-args", "-r", f"__ns:={ns}", *args))
        pending = {}
        for ns in names:  # as the runner: reset once every role is there and matched us
            reset = resets[ns]

            def complete(ns=ns, reset=reset, subs=subs) -> bool:
                return (not discovery.missing(node, ns, roles.ROLES[:4])
                        and reset.service_is_ready() and discovery.endpoints_matched(node, subs))

            client.spin_until(discovery.Steady(complete), 120, f"the graph in {ns}")
            pending[ns] = resets[ns].call_async(Trigger.Request())
        for ns, future in pending.items():
            client.spin_until(future.done, 30, f"the reset reply in {ns}")
            first = decode_reset_reply(future.result().message).stamp
            try:
                client.spin_until(lambda got=received[ns], first=first: first in got["estimate"]
                                  and first in got["pull"], 10,
                                  f"the first estimate and pull in {ns} (got {received[ns]})")
            except AssertionError as err:  # what each of that graph's nodes said
                said = "\n".join(f"{p.name}: {line}" for p in graphs[ns] for line in
                                 p.log().splitlines() if "WARN" in line or "ERROR" in line)
                raise AssertionError(f"{err}; their warnings:\n{said or 'none'}") from None
            got.append(ns)
        for sub in subs:
            node.destroy_subscription(sub)
        for proc in (p for graph in graphs.values() for p in graph):
            proc.stop()
    print(f"{len(got)} cold starts in {time.monotonic() - started:.0f} s")
    assert len(got) == ROUNDS * GRAPHS


def test_a_normal_graph_start_warns_of_nothing_and_ctrl_c_says_what_it_kept(tmp_path):
    """`tissue-graph` as a user starts it: no WARN and no "failed" line at start-up (a missed
    grasp is the simulator's report of a pull, not start-up), the runner's last line gives the
    mean improvement and success rate; a second graph stopped by Ctrl-C says what it kept."""
    import signal

    from tissue_record.metrics import load_metrics

    cmd = [executable("tissue-graph"), "--episodes", "3", "--steps", "1", "--method", "gaussian"]
    run = subprocess.run([*cmd, "--output", str(tmp_path / "run")], capture_output=True,
                         text=True, timeout=180)
    out = run.stdout + run.stderr
    assert run.returncode == 0, out[-3000:]
    lines = out.splitlines()
    assert not [line for line in lines if ("WARN" in line and "missed grasp" not in line)
                or "failed" in line.replace("0 failed", "")], out
    last = [line for line in lines if "[tissue_runner]" in line][-1]
    assert "3 episodes, 0 failed" in last and "mean improvement" in last and "success rate" in last

    proc = subprocess.Popen([*cmd[:2], "1000", *cmd[3:], "--output", str(tmp_path / "long")],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    metrics = tmp_path / "long" / "metrics.json"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        try:
            if len(load_metrics(metrics)[1]) >= 2:
                break
        except (OSError, ValueError):
            pass
        time.sleep(0.2)
    proc.send_signal(signal.SIGINT)
    output, _ = proc.communicate(timeout=60)
    assert proc.returncode == 130, output[-3000:]
    kept = len(load_metrics(metrics)[1])
    assert (f"stopped: kept {kept} episode(s) ({kept} completed) in {metrics} and "
            f"{tmp_path / 'long' / 'bag'}") in output, output[-3000:]
