"""Message codecs (round trips and strict rejection) and the SheetWorld's pull handling."""
from __future__ import annotations

import numpy as np
import pytest
from nav_msgs.msg import Path
from sensor_msgs.msg import PointField

from tissue_contract.codecs import (MessageError, decode_mesh, decode_observation, decode_pull,
                                    decode_target, encode_mesh, encode_observation, encode_pull,
                                    encode_target, ns_to_stamp, stamp_to_ns)
from tissue_contract.grid import REFERENCE, vertex_index
from tissue_contract.observation import Observation
from tissue_model.scenarios import get_scenario
from tissue_sim.world import PullBudgetSpent, PullRejected, SheetWorld

STAMP = ns_to_stamp(1_234_567_890_123)


def _obs(n=5):
    idx = np.arange(n, dtype=np.uint32) * 7
    return Observation(indices=idx, points=REFERENCE.reshape(-1, 2)[idx] + 0.01)


def test_stamp_round_trip():
    assert stamp_to_ns(STAMP) == 1_234_567_890_123


def test_observation_round_trip():
    obs = _obs()
    msg = encode_observation(obs, STAMP, "tissue")
    assert (msg.height, msg.width, msg.point_step, msg.is_bigendian) == (1, 5, 16, False)
    assert [f.name for f in msg.fields] == ["x", "y", "z", "vertex_index"]
    dec = decode_observation(msg)
    np.testing.assert_array_equal(dec.observation.indices, obs.indices)
    np.testing.assert_array_equal(dec.observation.points, obs.points)
    assert dec.dropped == []


def test_mesh_round_trip():
    state = REFERENCE + np.float32(0.01)
    msg = encode_mesh(state, STAMP, "tissue")
    assert (msg.height, msg.width) == (30, 30)
    np.testing.assert_array_equal(decode_mesh(msg), state)


def _corrupt(mutate):
    msg = encode_observation(_obs(), STAMP, "tissue")
    mutate(msg)
    return msg


@pytest.mark.parametrize("mutate, reason", [
    (lambda m: setattr(m, "fields", [f for f in m.fields if f.name != "vertex_index"]),
     "missing field 'vertex_index'"),
    (lambda m: setattr(m, "fields", [f for f in m.fields if f.name != "x"]), "missing field 'x'"),
    (lambda m: setattr(m.fields[0], "datatype", PointField.FLOAT64), "datatype"),
    (lambda m: setattr(m, "is_bigendian", True), "big-endian"),
    (lambda m: (setattr(m, "width", 0), setattr(m, "row_step", 0), setattr(m, "data", []),
                setattr(m, "fields", m.fields[:3])), "missing field 'vertex_index'"),
    (lambda m: setattr(m, "width", 901), "more than the 900"),
    (lambda m: setattr(m, "data", m.data[:-3]), "data length"),
])
def test_bad_observation_clouds_are_rejected_with_a_reason(mutate, reason):
    with pytest.raises(MessageError, match=reason):
        decode_observation(_corrupt(mutate))


def test_a_cloud_without_points_is_a_blind_step():
    empty = Observation(indices=np.zeros(0, np.uint32), points=np.zeros((0, 2), np.float32))
    msg = encode_observation(empty, STAMP, "tissue")
    assert (msg.width, len(msg.data)) == (0, 0)
    dec = decode_observation(msg)
    assert dec.observation.indices.shape == (0,) and dec.observation.points.shape == (0, 2)
    assert dec.dropped == []


def test_bad_points_are_dropped_and_named():
    obs = _obs(6)
    pts = obs.points.copy()
    pts[1, 0] = np.nan
    pts[2, 1] = np.inf
    idx = obs.indices.copy()
    idx[3] = 950
    idx[5] = idx[0]
    dec = decode_observation(encode_observation(Observation(idx, pts), STAMP, "tissue"))
    np.testing.assert_array_equal(dec.observation.indices, [idx[0], idx[4]])
    text = "; ".join(dec.dropped)
    assert "2 non-finite" in text and "vertex_index >= 900" in text and "repeated" in text
    all_bad = obs.points.copy()
    all_bad[:] = np.nan
    with pytest.raises(MessageError, match="no valid point"):
        decode_observation(encode_observation(Observation(obs.indices, all_bad), STAMP, "tissue"))


def test_a_repeated_index_keeps_its_first_usable_point():
    obs = _obs(3)
    idx = np.array([5, 5, 7], dtype=np.uint32)
    pts = obs.points.copy()
    pts[0, 0] = np.nan  # the first copy of vertex 5 is unusable, the second one is fine
    dec = decode_observation(encode_observation(Observation(idx, pts), STAMP, "tissue"))
    np.testing.assert_array_equal(dec.observation.indices, [5, 7])
    np.testing.assert_array_equal(dec.observation.points, pts[1:])
    assert "repeated" not in "; ".join(dec.dropped)


def test_pull_and_target_round_trip():
    msg = encode_pull(np.array([0.5, 0.9]), np.array([0.55, 1.0]), STAMP, "tissue")
    g, r = decode_pull(msg)
    np.testing.assert_allclose(g, [0.5, 0.9])
    np.testing.assert_allclose(r, [0.55, 1.0])
    with pytest.raises(MessageError, match="two poses"):
        decode_pull(Path())
    target = get_scenario("paper").target
    assert decode_target(encode_target(target, STAMP, "tissue")) == target


def _world(**kw):
    return SheetWorld(get_scenario("paper"), seed=4, **kw)


def test_world_rejects_bad_pulls_and_keeps_state():
    world = _world()
    with pytest.raises(PullRejected, match="reset"):
        world.check_pull(np.zeros(2), np.zeros(2))
    step = world.reset()
    grasp = step.state.reshape(-1, 2)[vertex_index(28, 15)]
    for release, why in [((np.nan, 0.0), "non-finite"), (grasp + [0.4, 0.0], "exceeds")]:
        with pytest.raises(PullRejected, match=why):
            world.apply_pull(grasp, np.array(release))
    assert world.reset().step == 0 and world.reset().episode == 2
    world = _world()
    step = world.reset()
    missed = world.apply_pull(np.array([3.0, 3.0]), np.array([3.0, 3.1]))
    assert "off the sheet" in missed.missed_grasp and missed.step == 1
    np.testing.assert_array_equal(missed.state, step.state)
    after = world.apply_pull(grasp, grasp)  # zero displacement: a valid no-op pull
    assert after.step == 2 and after.missed_grasp is None
    np.testing.assert_array_equal(after.state, step.state)


def test_world_pull_budget_and_determinism():
    world = _world(pulls_per_episode=1)
    first = world.reset()
    grasp = first.state.reshape(-1, 2)[vertex_index(29, 15)]
    second = world.apply_pull(grasp, grasp + [0.0, 0.1])
    assert second.step == 1 and not np.array_equal(second.state, first.state)
    with pytest.raises(PullBudgetSpent):
        world.apply_pull(grasp, grasp)
    again = _world(pulls_per_episode=1).reset()
    np.testing.assert_array_equal(again.observation.indices, first.observation.indices)
    np.testing.assert_array_equal(again.observation.points, first.observation.points)
    assert world.reset().episode == 1


def test_world_rewind_repeats_an_episode_exactly():
    world = _world(pulls_per_episode=1)
    first = world.reset()
    grasp = first.state.reshape(-1, 2)[vertex_index(29, 15)]
    world.apply_pull(grasp, grasp + [0.0, 0.1])
    assert world.next_episode == 1
    world.rewind(0)
    again = world.reset()
    assert again.episode == 0 and again.step == 0
    np.testing.assert_array_equal(again.state, first.state)
    np.testing.assert_array_equal(again.observation.points, first.observation.points)
    assert world.reset().episode == 1
    with pytest.raises(ValueError, match=">= 0"):
        world.rewind(-1)


def test_without_modes_keeps_mean_and_covariance_bit_for_bit():
    from tissue_contract.codecs import (decode_mesh_covariance, decode_mesh_modes, encode_mesh,
                                        ns_to_stamp, without_modes)

    rng = np.random.default_rng(3)
    mesh = rng.normal(size=(30, 30, 2)).astype(np.float32)
    cov = rng.uniform(1e-4, 1e-3, size=(30, 30, 3)).astype(np.float32)
    cov[..., 1] = 0.0  # xy: positive semi-definite
    modes = rng.normal(size=(8, 30, 30, 2)).astype(np.float32)
    full = encode_mesh(mesh, ns_to_stamp(7), "tissue", cov, modes)
    stripped = without_modes(full)
    assert decode_mesh_modes(stripped) is None and stripped.point_step == 24
    assert stripped.header == full.header
    np.testing.assert_array_equal(decode_mesh(stripped), mesh)
    np.testing.assert_array_equal(decode_mesh_covariance(stripped), cov)
    assert bytes(stripped.data) == bytes(encode_mesh(mesh, ns_to_stamp(7), "tissue", cov).data)
    plain = encode_mesh(mesh, ns_to_stamp(7), "tissue", cov)
    assert without_modes(plain) is plain
