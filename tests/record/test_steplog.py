"""StepLog: one decoder for live messages and bags; pulls judged by the simulator's own rule."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from rclpy.serialization import serialize_message

from tissue_contract.codecs import (MessageError, encode_mesh, encode_observation, encode_pull,
                                    encode_target, ns_to_stamp)
from tissue_model.grasp import PullOutcome, classify_pull
from tissue_model.observation import observe
from tissue_model.scenarios import get_scenario, make_episode
from tissue_record.bag.steplog import StepLog
from tissue_record.bag.writer import BagRecorder
from tissue_runner.precision import DEFAULT_POSITION_BITS
from tissue_sim.world import SheetWorld


SCENARIO = get_scenario("paper")
TYPES = {"mesh_true": "sensor_msgs/msg/PointCloud2", "mesh_estimate": "sensor_msgs/msg/PointCloud2",
         "pull_command": "nav_msgs/msg/Path", "target": "geometry_msgs/msg/PolygonStamped",
         "observation": "sensor_msgs/msg/PointCloud2"}


def _messages(namespace: str) -> list[tuple[str, object]]:
    """A short run's messages as a subscriber in ``namespace`` receives them: a target, two
    steps of observation, true mesh, estimate and pull, a repeated stamp and a broken mesh."""
    topic = lambda name: f"{namespace.rstrip('/')}/tissue/{name}"  # noqa: E731
    state = make_episode(SCENARIO, 0, 0).state
    out: list[tuple[str, object]] = [(topic("target"), encode_target(SCENARIO.target,
                                                                    ns_to_stamp(1), "tissue"))]
    rng = np.random.default_rng(0)
    for k, stamp_ns in enumerate((10**9, 2 * 10**9)):
        stamp = ns_to_stamp(stamp_ns)
        moved = state + np.float32(0.01 * k)
        out += [(topic("observation"), encode_observation(observe(moved, rng), stamp, "tissue")),
                (topic("mesh_true"), encode_mesh(moved, stamp, "tissue")),
                (topic("mesh_estimate"), encode_mesh(moved + np.float32(0.002), stamp, "tissue")),
                (topic("pull_command"), encode_pull(moved[29, 15].astype(float),
                                                    moved[29, 15] + [0.0, -0.1], stamp, "tissue"))]
    # The estimate of stamp 2 again (the latest wins), markers (ignored) and a broken mesh.
    out.append((topic("mesh_estimate"), encode_mesh(state, ns_to_stamp(2 * 10**9), "tissue")))
    broken = encode_mesh(state, ns_to_stamp(3 * 10**9), "tissue")
    broken.height = 1
    out.append((topic("mesh_true"), broken))
    return out


def _live(messages: list[tuple[str, object]]) -> StepLog:
    log = StepLog()
    for topic, msg in messages:
        try:
            log.add(topic, msg)
        except MessageError:
            pass
    return log


def _assert_equal(a: StepLog, b: StepLog, estimate_bits: int = 23) -> None:
    """Equal logs, except that ``b``'s estimates may be ``a``'s rounded to ``estimate_bits``
    float32 mantissa bits (the runner's recording precision)."""
    assert a.target == b.target and a.true_order == b.true_order and a.unusable == b.unusable
    for field in ("true", "estimates", "observations"):
        x, y = getattr(a, field), getattr(b, field)
        assert x.keys() == y.keys(), field
        for k in x:
            if field == "observations":
                np.testing.assert_array_equal(x[k].indices, y[k].indices)
                np.testing.assert_array_equal(x[k].points, y[k].points)
            elif field == "estimates" and estimate_bits < 23:
                assert np.all(np.abs(y[k] - x[k]) <= 2.0 ** -(estimate_bits + 1) * np.abs(x[k]))
            else:
                np.testing.assert_array_equal(x[k], y[k])
    assert a.pulls.keys() == b.pulls.keys()
    for k in a.pulls:
        np.testing.assert_array_equal(np.stack(a.pulls[k]), np.stack(b.pulls[k]))


def test_add_decodes_by_stamp_and_counts_refused_messages():
    messages = _messages("/")
    log = StepLog()
    for topic, msg in messages[:-1]:
        log.add(topic, msg)
    with pytest.raises(MessageError):
        log.add(*messages[-1])
    assert log.unusable == 1
    assert log.target == SCENARIO.target
    assert log.true_order == [10**9, 2 * 10**9] and set(log.estimates) == set(log.true)
    np.testing.assert_array_equal(log.estimates[2 * 10**9], make_episode(SCENARIO, 0, 0).state)
    assert log.true[10**9].dtype == np.float32 and log.pulls[10**9][0].dtype == np.float64
    assert log.observations[10**9].indices.size == 40
    log.add("/tissue/markers", object())  # not decoded: no error, nothing recorded
    log.clear()
    assert not (log.true or log.estimates or log.pulls or log.true_order)
    assert log.target == SCENARIO.target and log.unusable == 1


def test_contract_names_and_namespaced_names_read_alike():
    plain, namespaced = _live(_messages("/")), _live(_messages("/left_arm"))
    _assert_equal(plain, namespaced)
    relative = StepLog()
    relative.add("tissue/target", _messages("/")[0][1])
    assert relative.target == SCENARIO.target


def test_the_log_of_a_bag_equals_the_log_of_its_messages(tmp_path: Path):
    messages = _messages("/left_arm")
    rec = BagRecorder(tmp_path / "bag", {f"/left_arm/tissue/{k}": v for k, v in TYPES.items()})
    for t, (topic, msg) in enumerate(messages):
        rec.write(topic, 100 + t, serialize_message(msg))
    rec.close()
    from_bag = StepLog.from_bag(tmp_path / "bag")
    assert from_bag.unusable == 1
    _assert_equal(from_bag, _live(messages))


def test_pull_outcomes_follow_the_simulators_rule():
    world = SheetWorld(SCENARIO, seed=0, pulls_per_episode=0)
    state = world.reset().state
    grasp = state[29, 15].astype(np.float64)
    cases = {PullOutcome.MOVED: (grasp, grasp + [0.0, -0.1]),
             PullOutcome.NOOP: (grasp, grasp.copy()),
             PullOutcome.MISSED: (np.array([0.5, 3.0]), np.array([0.5, 2.9]))}
    log = StepLog(true={k: state for k in range(3)},
                  pulls={k: pull for k, pull in enumerate(cases.values())})
    for k, (expected, (g, r)) in enumerate(cases.items()):
        assert classify_pull(state, g, r) is expected
        assert log.pull_outcome(k, tolerance=0.05) == expected.value
        # The world does what the rule says: moves the sheet, leaves it, or reports a miss.
        fresh = SheetWorld(SCENARIO, seed=0)
        before = fresh.reset().state
        after = fresh.apply_pull(g, r)
        assert (after.missed_grasp is not None) == (expected is PullOutcome.MISSED)
        assert np.array_equal(after.state, before) == (expected is not PullOutcome.MOVED)
    # A tolerance wide enough turns the miss into a grasp.
    assert log.pull_outcome(2, tolerance=5.0) == "moved"
    assert log.pull_outcome(3, tolerance=0.05) == "absent"
    del log.true[0]
    assert log.pull_outcome(0, tolerance=0.05) == "absent"


def test_a_live_runs_log_equals_the_log_of_its_bag(start_node, client, tmp_path: Path):
    """A subscriber's StepLog of a graph run and StepLog.from_bag of the runner's bag agree."""
    from geometry_msgs.msg import PolygonStamped
    from nav_msgs.msg import Path as PathMsg
    from sensor_msgs.msg import PointCloud2

    from tissue_contract import qos, topics

    live = StepLog()
    classes = {topics.OBSERVATION_TOPIC: PointCloud2, topics.MESH_TRUE_TOPIC: PointCloud2,
               topics.MESH_ESTIMATE_TOPIC: PointCloud2, topics.PULL_COMMAND_TOPIC: PathMsg}
    subs = [client.node.create_subscription(cls, topic, lambda m, t=topic: live.add(t, m),
                                            qos.reliable()) for topic, cls in classes.items()]
    client.node.create_subscription(PolygonStamped, topics.TARGET_TOPIC,
                                    lambda m: live.add(topics.TARGET_TOPIC, m), qos.latched())
    start_node("tissue-sim")
    start_node("tissue-estimator", "--ros-args", "-p", "method:=naive")
    start_node("tissue-planner")
    client.spin_until(lambda: all(s.get_publisher_count() for s in subs), 30, "every publisher")
    runner = start_node("tissue-runner", "--ros-args", "-p", "episodes:=2", "-p", "steps:=2",
                        "-p", f"output:={tmp_path / 'run'}", "-p", "progress:=false")
    client.spin_until(lambda: runner.proc.poll() is not None, 120, "the runner to finish")
    assert runner.proc.returncode == 0, runner.log()
    client.spin_for(0.5)
    recorded = StepLog.from_bag(tmp_path / "run" / "bag")
    # The planner does not answer an episode's final observation (announced final).
    assert len(recorded.true) == 2 * 3 and len(recorded.pulls) == 2 * 2
    # The subscriber also saw the runner's unrecorded warm-up episode: its first, earlier steps.
    warm_up = live.true_order[:len(live.true_order) - len(recorded.true_order)]
    assert 3 <= len(warm_up) <= 3 * runner_warm_up_tries(tmp_path / "run")
    for stamp in warm_up:
        for steps in (live.true, live.estimates, live.observations, live.pulls):
            steps.pop(stamp, None)
    live.true_order = live.true_order[len(warm_up):]
    # True meshes, observations and pulls recorded exactly; estimates at the recording precision.
    _assert_equal(live, recorded, estimate_bits=DEFAULT_POSITION_BITS)
    assert any(not np.array_equal(live.estimates[k], recorded.estimates[k]) for k in live.estimates)


def runner_warm_up_tries(run: Path) -> int:
    from tissue_record.metrics import load_metrics

    info, _ = load_metrics(run / "metrics.json")
    return int(info.extra["warm_up_tries"])


def test_estimates_covariances_are_kept_the_latest_message_wins_and_a_bad_one_spares_the_mesh():
    state = make_episode(SCENARIO, 0, 0).state
    cov = np.zeros((30, 30, 3), dtype=np.float32)
    cov[..., 0] = cov[..., 2] = 4e-4
    log = StepLog()
    log.add("/tissue/mesh_estimate", encode_mesh(state, ns_to_stamp(1), "tissue", cov))
    log.add("/tissue/mesh_estimate", encode_mesh(state, ns_to_stamp(2), "tissue"))
    assert np.array_equal(log.covariances[1], cov) and 2 not in log.covariances
    log.add("/tissue/mesh_estimate", encode_mesh(state, ns_to_stamp(1), "tissue"))  # x, y, z only
    assert 1 not in log.covariances and 1 in log.estimates
    bad = cov.copy()
    bad[0, 0, 0] = -1.0  # not positive semi-definite
    log.add("/tissue/mesh_estimate", encode_mesh(state, ns_to_stamp(3), "tissue", bad))
    assert 3 in log.estimates and 3 not in log.covariances
    assert log.bad_covariances == 1 and log.unusable == 0
    log.clear()
    assert not log.covariances
