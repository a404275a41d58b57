"""tissue-estimator as a process over DDS, next to tissue-sim: every method answers every
observation with its stamp, malformed clouds are named and survived, a bad model stops start-up.

The catalogue of malformed clouds is also checked without DDS (the reason each one is refused).
"""
from __future__ import annotations

import time

import numpy as np
import pytest
from sensor_msgs.msg import PointCloud2, PointField
from std_srvs.srv import Trigger
from nav_msgs.msg import Path

from std_msgs.msg import Header

from tissue_contract import qos, topics
from tissue_contract.codecs import (MessageError, decode_mesh, decode_mesh_covariance,
                                    decode_observation, encode_observation, encode_pull,
                                    ns_to_stamp, stamp_to_ns)
from tissue_contract.grid import REFERENCE
from tissue_contract.observation import Observation
from tissue_estimator.registry import METHODS, default_model_path, make_estimator
from tissue_estimator.fusion import BeliefFilter


pytestmark = pytest.mark.graph
"""Starts node processes or studies: the graph tier (tests/conftest.py)."""


def _good(n: int = 8, stamp_ns: int = 1) -> PointCloud2:
    idx = (np.arange(n, dtype=np.uint32) * 37) % 900
    obs = Observation(indices=idx, points=REFERENCE.reshape(-1, 2)[idx] + np.float32(0.01))
    return encode_observation(obs, ns_to_stamp(stamp_ns), "tissue")


def _mutated(change, n: int = 8) -> PointCloud2:
    msg = _good(n)
    change(msg)
    return msg


def _points(change) -> PointCloud2:
    """A cloud whose points (not layout) are bad: edit indices / coordinates, then encode."""
    msg = _good()
    obs = decode_observation(msg).observation
    idx, pts = obs.indices.copy(), obs.points.copy()
    change(idx, pts)
    return encode_observation(Observation(indices=idx, points=pts), msg.header.stamp, "tissue")


def _set(name: str, value):
    return lambda msg: setattr(msg, name, value)


def _drop_field(name: str):
    return lambda msg: setattr(msg, "fields", [f for f in msg.fields if f.name != name])


def _empty(msg: PointCloud2) -> None:
    msg.width, msg.row_step, msg.data = 0, 0, []


def _too_many() -> PointCloud2:
    """901 points: more than there are vertices (the encoder does not check, a sender might not)."""
    idx = (np.arange(901) % 900).astype(np.uint32)
    obs = Observation(indices=idx, points=np.zeros((901, 2), np.float32))
    return encode_observation(obs, ns_to_stamp(1), "tissue")


def _float64_xy() -> PointCloud2:
    """Hand-built: x, y as FLOAT64 (a legal PointCloud2, the wrong datatype for us)."""
    rec = np.zeros(4, dtype=[("x", "<f8"), ("y", "<f8"), ("vertex_index", "<u4")])
    rec["vertex_index"] = [1, 2, 3, 4]
    fields = [PointField(name="x", offset=0, datatype=PointField.FLOAT64, count=1),
              PointField(name="y", offset=8, datatype=PointField.FLOAT64, count=1),
              PointField(name="vertex_index", offset=16, datatype=PointField.UINT32, count=1)]
    return PointCloud2(height=1, width=4, fields=fields, is_bigendian=False, point_step=20,
                       row_step=80, data=rec.tobytes(), is_dense=True)


# Whole-cloud faults: dropped, the warning names the reason.
DROPPED = {
    "no x": (lambda: _mutated(_drop_field("x")), "missing field 'x'"),
    "no y": (lambda: _mutated(_drop_field("y")), "missing field 'y'"),
    "no vertex_index": (lambda: _mutated(_drop_field("vertex_index")), "missing field 'vertex_index'"),
    "float64 coordinates": (_float64_xy, "field 'x' has datatype 8"),
    "big-endian": (lambda: _mutated(_set("is_bigendian", True)), "big-endian"),
    "no points, short point_step": (lambda: _mutated(lambda m: (_empty(m), _set("point_step", 4)(m))),
                                    "point_step 4 too small"),
    "more points than vertices": (_too_many, "more than the 900 vertices"),
    "short data": (lambda: _mutated(lambda m: setattr(m, "data", m.data[:-3])), "data length"),
    "only NaN": (lambda: _points(lambda i, p: p.fill(np.nan)), "no valid point left"),
}
# A cloud without points is a blind step: answered (with the prior), not dropped.
BLIND = {"no points": lambda: _mutated(_empty)}
# Point faults: those points dropped, the rest used.
REDUCED = {
    "NaN coordinate": (lambda: _points(lambda i, p: p.__setitem__((1, 0), np.nan)), "1 non-finite"),
    "infinite coordinate": (lambda: _points(lambda i, p: p.__setitem__((2, 1), np.inf)), "1 non-finite"),
    "index >= 900": (lambda: _points(lambda i, p: i.__setitem__(3, 900)), "vertex_index >= 900"),
    "repeated index": (lambda: _points(lambda i, p: i.__setitem__(4, i[0])), "1 repeated vertex_index"),
}


@pytest.mark.parametrize("name", sorted(DROPPED))
def test_malformed_clouds_are_dropped_with_the_documented_reason(name):
    build, reason = DROPPED[name]
    with pytest.raises(MessageError, match=reason):
        decode_observation(build())


@pytest.mark.parametrize("name", sorted(REDUCED))
def test_bad_points_reduce_the_cloud_to_its_valid_part(name):
    build, reason = REDUCED[name]
    decoded = decode_observation(build())
    assert decoded.observation.indices.size == 7 and reason in ", ".join(decoded.dropped)


# ---- over DDS -------------------------------------------------------------------------------
# Several tissue-estimator processes share one executable name, hence one stdout log file in the
# start_node fixture; each gets its own ROS_LOG_DIR and the test reads the ROS log files instead.

def _start_estimator(start_node, log_dir, *params: str):
    return start_node("tissue-estimator", "--ros-args", *params, env={"ROS_LOG_DIR": str(log_dir)})


def _ros_log(log_dir) -> str:
    return "".join(p.read_text(errors="replace") for p in sorted(log_dir.glob("*.log")))



def _estimate_topic(method: str) -> str:
    return f"/test/estimate_{method}"


def test_every_method_answers_every_observation_and_survives_malformed_clouds(
        start_node, client, tmp_path):
    sim = start_node("tissue-sim", "--ros-args", "-p", "seed:=5", "-p", "scenario:=beyond_edge")
    nodes = {m: _start_estimator(start_node, tmp_path / m, "-p", f"method:={m}",
                                 "-p", "scenario:=beyond_edge", "-r", f"__node:=estimator_{m}",
                                 "-r", f"{topics.MESH_ESTIMATE_TOPIC}:={_estimate_topic(m)}")
             for m in METHODS}
    observations: list[PointCloud2] = []
    truths: list[PointCloud2] = []
    estimates: dict[str, list[PointCloud2]] = {m: [] for m in METHODS}
    node = client.node
    node.create_subscription(PointCloud2, topics.OBSERVATION_TOPIC, observations.append, qos.reliable())
    node.create_subscription(PointCloud2, topics.MESH_TRUE_TOPIC, truths.append, qos.reliable())
    for m in METHODS:
        node.create_subscription(PointCloud2, _estimate_topic(m), estimates[m].append, qos.reliable())
    bad_pub = node.create_publisher(PointCloud2, topics.OBSERVATION_TOPIC, qos.reliable())

    # Wait until every estimator has joined the graph (subscribed to observations); this
    # client's own observation subscription matches bad_pub too, hence the + 1.
    client.spin_until(lambda: bad_pub.get_subscription_count() >= len(METHODS) + 1, 60,
                      "every estimator subscribed")
    client.spin_until(lambda: all(node.count_publishers(_estimate_topic(m)) for m in METHODS), 30,
                      "every estimator publishing")
    # The graph view above does not mean the simulator's writer has matched every estimator's
    # reader yet; give discovery a moment so the first reset's observation reaches them all.
    client.spin_for(2.0)

    def reset_and_collect() -> int:
        before = len(observations)
        assert client.call(Trigger, topics.RESET_SERVICE).success
        client.spin_until(lambda: len(observations) > before, 20, "observation")
        stamp = stamp_to_ns(observations[-1].header.stamp)
        client.spin_until(lambda: all(any(stamp_to_ns(e.header.stamp) == stamp for e in estimates[m])
                                      for m in METHODS), 20, f"an estimate from every method for {stamp}")
        return stamp

    stamps = [reset_and_collect() for _ in range(3)]
    for m in METHODS:
        got = [stamp_to_ns(e.header.stamp) for e in estimates[m]]
        assert got == stamps, m  # exactly one estimate per observation, in order
        msg = estimates[m][-1]
        assert (msg.height, msg.width, msg.header.frame_id) == (30, 30, "tissue")
        modes = [f"mode{j}_{a}" for j in range(8) for a in "xy"] if m in ("gaussian",
                                                                          "residual_mlp") else []
        assert [(f.name, f.datatype) for f in msg.fields] == [
            (n, 7) for n in ("x", "y", "z", "cov_xx", "cov_xy", "cov_yy", *modes)], m
        cov = decode_mesh_covariance(msg)
        # Oracle: certain. Others: uncertain off the pinned row (row 0 never moves).
        assert (cov == 0).all() if m == "oracle" else (cov[1:, :, 0] > 0).all(), m
    truth = decode_mesh(next(t for t in truths if stamp_to_ns(t.header.stamp) == stamps[-1]))
    np.testing.assert_array_equal(decode_mesh(estimates["oracle"][-1]), truth)
    for m in ("learned", "pca_map"):
        assert np.sqrt(((decode_mesh(estimates[m][-1]) - truth) ** 2).sum(-1).mean()) < 0.1

    # A burst of malformed clouds: whole-cloud faults get no answer, reduced and empty ones do.
    counts = {m: len(estimates[m]) for m in METHODS}
    answered = len(REDUCED) + len(BLIND)
    builds = [b for b, _ in [*DROPPED.values(), *REDUCED.values()]] + list(BLIND.values())
    resets = node.create_publisher(Header, topics.RESET_BELIEF_TOPIC, qos.reliable())
    client.spin_until(lambda: resets.get_subscription_count() >= len(METHODS), 30,
                      "every estimator's reset subscription")
    after = stamps[-1] + 1_000  # newer than every frame taken: not out of order
    for k, build in enumerate(builds):
        msg = build()
        msg.header.stamp = ns_to_stamp(after + k)
        if k == len(builds) - len(BLIND):  # a new tissue before the blind cloud: the prior
            resets.publish(Header(stamp=ns_to_stamp(after + k - 1), frame_id="tissue"))
            client.spin_for(0.1)
        bad_pub.publish(msg)
        client.spin_for(0.03)  # keep the best-effort readers' 5-deep queues from overflowing
    client.spin_until(lambda: len(estimates["naive"]) >= counts["naive"] + answered, 10,
                      "answers to the reduced and empty clouds")
    client.spin_for(0.5)
    for m in ("learned", "naive", "pca_map", "gaussian", "residual_mlp"):
        assert len(estimates[m]) == counts[m] + answered, m
    # The empty cloud (the last one sent, after a reset) is answered with the scenario prior.
    prior = make_estimator("gaussian", "beyond_edge").estimate_full(
        Observation(np.zeros(0, np.uint32), np.zeros((0, 2), np.float32)))
    np.testing.assert_array_equal(decode_mesh(estimates["gaussian"][-1]), prior.mesh)
    assert len(estimates["oracle"]) == counts["oracle"]  # no true mesh has those stamps

    stamps.append(reset_and_collect())  # still answers good observations afterwards
    assert sim.alive() and all(n.alive() for n in nodes.values())
    for m, proc in nodes.items():
        assert proc.stop() == 0, m  # a clean exit also flushes the ROS log file
        log = _ros_log(tmp_path / m)
        for _, reason in DROPPED.values():
            assert reason in log, (m, reason)
        for _, reason in REDUCED.values():
            assert reason in log, (m, reason)


def test_missing_or_corrupt_model_stops_start_up_naming_the_file(start_node, tmp_path):
    corrupt = tmp_path / "corrupt.safetensors"
    corrupt.write_bytes(default_model_path("paper").read_bytes()[:1000])
    procs = {name: _start_estimator(start_node, tmp_path / name, "-p", "method:=learned",
                                    "-p", f"model_path:={path}")
             for name, path in [("missing", tmp_path / "missing.safetensors"), ("corrupt", corrupt)]}
    bad_method = _start_estimator(start_node, tmp_path / "guess", "-p", "method:=guess")
    deadline = time.monotonic() + 30
    while any(p.alive() for p in [*procs.values(), bad_method]) and time.monotonic() < deadline:
        time.sleep(0.1)
    for name, proc in procs.items():
        assert proc.proc.returncode not in (None, 0), name
        assert f"{name}.safetensors" in _ros_log(tmp_path / name), name
    assert bad_method.proc.returncode not in (None, 0)
    assert "unknown method 'guess'" in _ros_log(tmp_path / "guess")


def test_fusion_over_dds_equals_the_tracker_and_survives_bad_pulls(start_node, client, tmp_path):
    """The simulator executes a pull and echoes it; a fusing estimator conditions the next
    observation on the pushed posterior (exactly what BeliefFilter gives in process), a
    non-fusing one on the prior; stale, foreign and malformed pulls are logged and survived."""
    sim = start_node("tissue-sim", "--ros-args", "-p", "seed:=3", "-p", "scenario:=beyond_edge")
    nodes = {fuse: _start_estimator(start_node, tmp_path / str(fuse), "-p", "method:=gaussian",
                                    "-p", "scenario:=beyond_edge", "-p", f"fuse_pulls:={fuse}",
                                    "-r", f"__node:=estimator_{fuse}",
                                    "-r", f"{topics.MESH_ESTIMATE_TOPIC}:=/test/estimate_{fuse}")
             for fuse in ("true", "false")}
    node = client.node
    observations: list[PointCloud2] = []
    estimates: dict[str, list[PointCloud2]] = {f: [] for f in nodes}
    node.create_subscription(PointCloud2, topics.OBSERVATION_TOPIC, observations.append, qos.reliable())
    for f in nodes:
        node.create_subscription(PointCloud2, f"/test/estimate_{f}", estimates[f].append,
                                 qos.reliable())
    commands = node.create_publisher(Path, topics.PULL_COMMAND_TOPIC, qos.reliable())
    fake_executed = node.create_publisher(Path, topics.PULL_EXECUTED_TOPIC, qos.reliable())
    # A probe publisher on the observation topic: once it has matched both estimators, the
    # simulator's (discovered at about the same time) has too, give or take a moment.
    probe = node.create_publisher(PointCloud2, topics.OBSERVATION_TOPIC, qos.reliable())
    client.spin_until(lambda: fake_executed.get_subscription_count() >= 1
                      and commands.get_subscription_count() >= 1
                      and probe.get_subscription_count() >= 3
                      and all(node.count_publishers(f"/test/estimate_{f}") for f in nodes), 60,
                      "simulator and estimators")
    client.spin_for(2.0)

    def answered(count: int) -> None:
        client.spin_until(lambda: all(len(estimates[f]) >= count for f in nodes), 40,
                          f"{count} estimate(s) from both")

    assert client.call(Trigger, topics.RESET_SERVICE).success
    answered(1)
    first = observations[-1]
    grasp = decode_mesh(estimates["true"][-1])[25, 15].astype(np.float64)
    release = grasp + np.array([0.02, -0.15])
    # Pulls that answer nothing: a stale stamp, another graph's, and a malformed one.
    fake_executed.publish(encode_pull(grasp, release, ns_to_stamp(12345), "tissue"))
    fake_executed.publish(Path(header=first.header))  # no poses
    client.spin_for(0.3)
    commands.publish(encode_pull(grasp, release, first.header.stamp, "tissue"))
    answered(2)
    second = observations[-1]
    assert stamp_to_ns(second.header.stamp) > stamp_to_ns(first.header.stamp)
    fused, plain = (decode_mesh(estimates[f][-1]) for f in ("true", "false"))

    tracker = BeliefFilter(make_estimator("gaussian", "beyond_edge"))
    tracker.on_observation(1, decode_observation(first).observation)
    tracker.on_pull(1, grasp, release)
    want = tracker.on_observation(2, decode_observation(second).observation)
    assert tracker.fused_last
    np.testing.assert_array_equal(fused, want.mesh)
    np.testing.assert_array_equal(decode_mesh_covariance(estimates["true"][-1]), want.covariance)
    assert not np.array_equal(fused, plain)
    np.testing.assert_array_equal(
        plain, make_estimator("gaussian", "beyond_edge").estimate(decode_observation(second).observation))

    # A reset: back to the prior for both.
    assert client.call(Trigger, topics.RESET_SERVICE).success
    answered(3)
    np.testing.assert_array_equal(decode_mesh(estimates["true"][-1]),
                                  decode_mesh(estimates["false"][-1]))

    # A reset that comes after the new tissue's first frame (two topics are not ordered; a
    # CI run's warm-up saw it): the pull planned on that frame is still placed, and the next
    # estimate is the one of the reset taken first.
    resets = node.create_publisher(Header, topics.RESET_BELIEF_TOPIC, qos.reliable())
    client.spin_until(lambda: resets.get_subscription_count() >= 2, 30, "the resets' readers")
    late_reset = time.time_ns() + 10**10  # newer than every frame the simulator stamped
    clouds = [decode_observation(msg).observation for msg in (first, second)]
    for offset, cloud in zip((1, 2), clouds):
        probe.publish(encode_observation(cloud, ns_to_stamp(late_reset + offset), "tissue"))
        answered(3 + offset)
    resets.publish(Header(stamp=ns_to_stamp(late_reset)))
    client.spin_for(0.5)
    fake_executed.publish(encode_pull(grasp, release, ns_to_stamp(late_reset + 2), "tissue"))
    client.spin_for(0.5)
    probe.publish(encode_observation(clouds[0], ns_to_stamp(late_reset + 3), "tissue"))
    answered(6)
    in_order = BeliefFilter(make_estimator("gaussian", "beyond_edge"))
    in_order.reset(1)
    for stamp, cloud in zip((2, 3), clouds):
        in_order.on_observation(stamp, cloud)
    assert in_order.on_pull(3, grasp, release) is None
    np.testing.assert_array_equal(decode_mesh(estimates["true"][-1]),
                                  in_order.on_observation(4, clouds[0]).mesh)

    assert sim.alive() and all(n.alive() for n in nodes.values())
    assert nodes["true"].stop() == 0
    log = _ros_log(tmp_path / "true")
    assert "answers no estimate" in log and "dropped executed pull: a pull needs" in log
    assert f"belief reset at {late_reset} came after 2 frame(s) of the new tissue" in log
    assert f"stamp {late_reset + 2} answers no estimate" not in log
