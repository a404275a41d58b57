"""One idiom for every node: a bad start-up parameter is one FATAL line and exit status 1 (no
traceback), and parameters are read-only (a change at run time is refused, not ignored)."""
from __future__ import annotations

import os
import subprocess

import pytest
from rcl_interfaces.msg import ParameterType

from conftest import executable


pytestmark = pytest.mark.graph
"""Starts node processes or studies: the graph tier (tests/conftest.py)."""


@pytest.mark.parametrize("exe, params, reason", [
    ("tissue-sim", ["scenario:=bogus"], "unknown scenario 'bogus'"),
    ("tissue-sim", ["seed:=abc"], "parameter 'seed'"),
    ("tissue-sim", ["pulls_per_episode:=-1"], "pulls_per_episode must be an integer >= 0"),
    ("tissue-planner", ["proposal:=bogus"], "unknown proposal 'bogus'"),
    ("tissue-estimator", ["method:=bogus"], "unknown method 'bogus'"),
    ("tissue-runner", ["on_failure:=bogus"], "on_failure must be continue or stop"),
])
def test_a_bad_start_up_parameter_is_one_fatal_line_and_exit_1(exe, params, reason, tmp_path):
    args = [executable(exe), "--ros-args"]
    for p in params + ([f"output:={tmp_path / 'run'}"] if exe == "tissue-runner" else []):
        args += ["-p", p]
    proc = subprocess.run(args, capture_output=True, text=True, timeout=60,
                          env={**os.environ, "ROS_LOG_DIR": str(tmp_path / "log")})
    out = proc.stdout + proc.stderr
    assert proc.returncode == 1, out
    fatal = [line for line in out.splitlines() if "FATAL" in line]
    assert len(fatal) == 1 and reason in fatal[0], out
    assert "Traceback" not in out
    assert not (tmp_path / "run").exists()  # the runner refused before creating its bag


@pytest.mark.parametrize("exe", ["tissue-planner", "tissue-runner"])
def test_an_unknown_executor_is_one_fatal_line_and_exit_1(exe, tmp_path):
    from tissue_contract.runtime import ros_node

    args = [executable(exe)] + (["--ros-args", "-p", f"output:={tmp_path / 'run'}"]
                                if exe == "tissue-runner" else [])
    proc = subprocess.run(args, capture_output=True, text=True, timeout=60,
                          env={**os.environ, "ROS_LOG_DIR": str(tmp_path / "log"),
                               ros_node.EXECUTOR_ENV: "bogus"})
    out = proc.stdout + proc.stderr
    assert proc.returncode == 1, out
    fatal = [line for line in out.splitlines() if "FATAL" in line]
    assert len(fatal) == 1 and "TISSUE_EXECUTOR='bogus'" in fatal[0], out
    assert "Traceback" not in out
    assert not (tmp_path / "run").exists()


def test_the_executor_is_the_events_one_unless_the_environment_names_another(monkeypatch):
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.experimental import EventsExecutor

    from tissue_contract.runtime import ros_node

    monkeypatch.delenv(ros_node.EXECUTOR_ENV, raising=False)
    assert ros_node.executor_class() is EventsExecutor
    monkeypatch.setenv(ros_node.EXECUTOR_ENV, "single_threaded")
    assert ros_node.executor_class() is SingleThreadedExecutor


def test_a_running_planner_takes_its_budget_and_objective_and_refuses_the_rest(start_node, client):
    start_node("tissue-planner", "--ros-args", "-p", "num_candidates:=123")

    def set_one(name: str, value):
        return client.set_parameter("tissue_planner", name, value)

    refused = set_one("seed", 7)
    assert not refused.successful and "read-only" in refused.reason
    bad = set_one("num_candidates", 0)
    assert not bad.successful and "num_candidates must be >= 1" in bad.reason
    # A refused value is not taken.
    assert client.get_parameter("tissue_planner", "num_candidates").integer_value == 123
    bogus = set_one("objective", "bogus")
    assert not bogus.successful and "unknown objective 'bogus'; known: mean, expected" in bogus.reason
    assert set_one("num_candidates", 500).successful and set_one("objective", "mean").successful
    value = client.get_parameter("tissue_planner", "num_candidates")
    assert value.type == ParameterType.PARAMETER_INTEGER and value.integer_value == 500
    # The search's size too (the study sets it per condition), checked like at start-up.
    assert set_one("num_samples", 16).successful and set_one("top_k", 16).successful
    bad = set_one("num_samples", 65)
    assert not bad.successful and "miss_samples >= num_samples" in bad.reason
    assert client.get_parameter("tissue_planner", "num_samples").integer_value == 16
    assert client.get_parameter("tissue_planner", "top_k").integer_value == 16


def test_a_running_estimator_switches_method_and_refuses_what_it_cannot_load(start_node, client):
    est = start_node("tissue-estimator", "--ros-args", "-p", "method:=gaussian")

    def set_one(name: str, value):
        return client.set_parameter("tissue_estimator", name, value)

    unknown = set_one("method", "bogus")
    assert not unknown.successful and "unknown method 'bogus'" in unknown.reason
    assert not set_one("posterior_modes", 4).successful  # read-only
    assert set_one("method", "oracle").successful and set_one("fuse_pulls", False).successful
    client.spin_for(0.5)
    assert "method oracle" in est.log() and est.alive()


def test_the_simulator_takes_pulls_per_episode_at_run_time_and_refuses_the_rest(start_node, client):
    from std_srvs.srv import Trigger

    from tissue_contract import topics
    from tissue_contract.codecs import decode_reset_reply

    start_node("tissue-sim", "--ros-args", "-p", "seed:=2")

    def set_one(name: str, value):
        return client.set_parameter("tissue_sim", name, value)

    assert decode_reset_reply(client.call(Trigger, topics.RESET_SERVICE).message).pulls_per_episode == 0
    assert set_one("pulls_per_episode", 3).successful
    refused = set_one("pulls_per_episode", -1)
    assert not refused.successful and "integer >= 0" in refused.reason
    assert not set_one("seed", 5).successful  # read-only
    reply = decode_reset_reply(client.call(Trigger, topics.RESET_SERVICE).message)
    assert (reply.episode, reply.seed, reply.pulls_per_episode) == (1, 2, 3)  # from the next reset
