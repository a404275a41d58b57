"""The gaussian estimator: exact conditioning, covariances on the wire, fusion across pulls,
calibration (pure modules, no ROS graph)."""
from __future__ import annotations

import numpy as np
import pytest
from sensor_msgs.msg import PointField

from tissue_contract.codecs import (COVARIANCE_FIELDS, MessageError, decode_mesh,
                                    decode_mesh_covariance, encode_mesh, ns_to_stamp)
from tissue_contract.observation import Observation
from tissue_estimator.belief import (ZERO_PROCESS_NOISE, Belief, condition, observed_coordinates,
                                     propagate)
from tissue_estimator.calibration import inside_ellipse
from tissue_estimator.fusion import BeliefFilter
from tissue_estimator.gaussian import GaussianEstimator
from tissue_estimator.gaussian_prior import fit_prior, load_gaussian
from tissue_estimator.registry import make_estimator
from tissue_estimator.training.gaussian_prior import GaussianConfig, fit_gaussian
from tissue_model.observation import observe_batch
from tissue_model.physics import NOMINAL_RELAXATION, pull
from tissue_model.scenarios import get_scenario, sample_states
from tissue_planner.planner import Planner
from tissue_sim.world import SheetWorld

SIGMA = 0.02


@pytest.fixture(scope="module")
def small_prior():
    states = sample_states(get_scenario("beyond_edge"), np.random.default_rng(3), 400).states
    return fit_prior(states, rank=24)


def _brute_force(prior, indices, points):
    """Textbook conditioning of N(mean, F F^T + diag(residual)) with the full covariance."""
    cov = prior.covariance()
    obs = observed_coordinates(indices)
    s = cov[np.ix_(obs, obs)] + SIGMA**2 * np.eye(obs.size)
    gain = np.linalg.solve(s, cov[obs, :]).T
    mean = prior.mean + gain @ (points.reshape(-1) - prior.mean[obs])
    return mean, cov - gain @ cov[obs, :]


def test_conditioning_equals_brute_force(small_prior):
    truths = sample_states(get_scenario("beyond_edge"), np.random.default_rng(4), 3).states
    indices, points = observe_batch(truths, np.random.default_rng(5), 40, SIGMA)
    for idx, pts in zip(indices, points):
        post = condition(small_prior.belief(), idx, pts, SIGMA)
        mean, cov = _brute_force(small_prior, idx, pts)
        np.testing.assert_allclose(post.posterior_mean(), mean, atol=1e-12)
        got = post.vertex_covariances().reshape(-1, 3).astype(np.float64)
        want = np.stack([np.diag(cov)[0::2], cov[0::2, 1::2].diagonal(), np.diag(cov)[1::2]], 1)
        # float32 output; the cross term of z and the observed residual is left out (tiny).
        np.testing.assert_allclose(got, want, atol=2e-6 * want.max())


def test_conditioning_on_nothing_is_the_prior(small_prior):
    belief = small_prior.belief()
    assert condition(belief, np.zeros(0, np.intp), np.zeros((0, 2)), SIGMA) is belief
    with pytest.raises(ValueError, match="noise_std"):
        condition(belief, np.array([5]), np.array([[0.1, 0.2]]), 0.0)


def test_propagation_is_the_nominal_pull_exactly(small_prior):
    rng = np.random.default_rng(6)
    z = rng.normal(size=small_prior.rank)
    state = (small_prior.mean + small_prior.factor @ z).reshape(30, 30, 2)
    belief = Belief(offset=small_prior.mean, factor=small_prior.factor, z_mean=z,
                    z_cov=np.zeros((small_prior.rank,) * 2), noise=small_prior.residual)
    displacement = np.array([0.04, -0.12])
    after = propagate(belief, 745, displacement, ZERO_PROCESS_NOISE)
    want = pull(state.astype(np.float32), 745, displacement, NOMINAL_RELAXATION)
    np.testing.assert_allclose(after.mesh(), want, atol=2e-6)


def test_covariance_fields_round_trip_and_xyz_readers_still_decode():
    rng = np.random.default_rng(7)
    mesh = rng.random((30, 30, 2)).astype(np.float32)
    a = rng.random((30, 30, 2)).astype(np.float32)
    cov = np.stack([a[..., 0] ** 2 + 1e-4, a[..., 0] * a[..., 1] * 0.5, a[..., 1] ** 2 + 1e-4], -1)
    msg = encode_mesh(mesh, ns_to_stamp(9), "tissue", cov)
    assert [f.name for f in msg.fields] == ["x", "y", "z", *COVARIANCE_FIELDS]
    assert msg.point_step == 24 and all(f.datatype == PointField.FLOAT32 for f in msg.fields)
    np.testing.assert_array_equal(decode_mesh(msg), mesh)  # what an x/y/z-only reader sees
    np.testing.assert_array_equal(decode_mesh_covariance(msg), cov)
    # Without the fields: no covariance, not an error.
    assert decode_mesh_covariance(encode_mesh(mesh, ns_to_stamp(9), "tissue")) is None
    # A plain reader of point_step-wide records (as Foxglove) finds x, y, z where they were.
    raw = np.frombuffer(bytes(msg.data), dtype="<f4").reshape(30, 30, 6)
    np.testing.assert_array_equal(raw[..., :2], mesh)
    bad = cov.copy()
    bad[3, 4, 0] = -1.0
    with pytest.raises(MessageError, match="positive semi-definite"):
        decode_mesh_covariance(encode_mesh(mesh, ns_to_stamp(9), "tissue", bad))
    partial = encode_mesh(mesh, ns_to_stamp(9), "tissue", cov)
    partial.fields = partial.fields[:4]
    with pytest.raises(MessageError, match="not all of"):
        decode_mesh_covariance(partial)


def test_fusion_lowers_the_step_two_error_and_a_reset_goes_back_to_the_prior():
    scenario = get_scenario("beyond_edge")
    estimator = make_estimator("gaussian", "beyond_edge")
    planner = Planner(scenario.target)
    errors = {True: [], False: []}
    for fuse in (True, False):
        world = SheetWorld(scenario, seed=11, pulls_per_episode=1)
        tracker = BeliefFilter(estimator, fuse)
        stamp = 0
        for _ in range(12):
            step = world.reset()
            stamp += 1
            tracker.reset(stamp)  # what the simulator's tissue/reset_belief says
            stamp += 1
            first = tracker.on_observation(stamp, step.observation)
            assert not tracker.fused_last  # a reset: the scenario prior
            np.testing.assert_array_equal(first.mesh, estimator.estimate(step.observation))
            plan = planner.plan(first.mesh)
            step = world.apply_pull(plan.grasp_point, plan.release_point)
            assert tracker.on_pull(stamp, plan.grasp_point, plan.release_point) is None
            stamp += 1
            second = tracker.on_observation(stamp, step.observation)
            assert tracker.fused_last == fuse  # a no-op too: the previous posterior stands
            errors[fuse].append(((second.mesh - step.state) ** 2).sum(-1).mean())
    fused, plain = np.sqrt(np.mean(errors[True])), np.sqrt(np.mean(errors[False]))
    assert fused < 0.85 * plain, (fused, plain)


def test_tracker_ignores_pulls_that_answer_nothing():
    estimator = make_estimator("gaussian", "paper")
    tracker = BeliefFilter(estimator)
    obs = Observation(indices=np.arange(40, dtype=np.uint32) * 20,
                      points=np.zeros((40, 2), np.float32) + 0.5)
    grasp, release = np.array([0.5, 0.9]), np.array([0.5, 0.8])
    assert "answers no estimate" in tracker.on_pull(5, grasp, release)  # before any estimate
    tracker.on_observation(10, obs)
    assert tracker.on_pull(10, grasp, release) is None
    assert "taken already" in tracker.on_pull(10, grasp, release)
    assert "answers no estimate" in tracker.on_pull(9, grasp, release)  # stale
    # An older observation (out of order) is refused, not estimated.
    assert "not newer than the newest taken" in tracker.stale(8)
    # The stale pull may have moved the sheet: the next frame starts from the prior.
    tracker.on_observation(11, obs)
    assert not tracker.fused_last
    # A second frame of that state is conditioned on the first one's belief.
    tracker.on_observation(12, obs)
    assert tracker.fused_last
    # A gap: the observation the pull answered was never estimated here.
    assert "answers no estimate" in tracker.on_pull(13, grasp, release)
    tracker.on_observation(14, obs)
    assert not tracker.fused_last


def test_shipped_gaussian_is_calibrated_on_a_modest_sample():
    estimator = make_estimator("gaussian", "paper")
    assert isinstance(estimator, GaussianEstimator)
    truths = sample_states(get_scenario("paper"), np.random.default_rng([9100, 1]), 120).states
    indices, points = observe_batch(truths, np.random.default_rng([9100, 2]), 40, SIGMA)
    inside = []
    for truth, idx, pts in zip(truths, indices, points):
        result = estimator.estimate_full(Observation(idx.astype(np.uint32), pts))
        inside.append(inside_ellipse(result.mesh - truth, result.covariance))
    assert 0.92 <= np.mean(inside) <= 0.98


def test_fit_and_file_round_trip(tmp_path):
    config = GaussianConfig(scenario="paper", prior_states=300, rank=8, noise_rollouts=4,
                            noise_bins=6, calibration_states=20)
    model = fit_gaussian(config, log=lambda _: None)
    model.save(tmp_path / "g.safetensors")
    back = load_gaussian(tmp_path / "g.safetensors")
    np.testing.assert_array_equal(back.prior.factor, model.prior.factor)
    np.testing.assert_array_equal(back.process_noise.profile, model.process_noise.profile)
    assert back.covariance_scale == model.covariance_scale and back.config["rank"] == 8
    assert (model.process_noise.profile >= 0).all() and model.process_noise.profile.max() > 0
    (tmp_path / "bad.safetensors").write_bytes(b"not a model")
    with pytest.raises(ValueError, match="bad.safetensors"):
        load_gaussian(tmp_path / "bad.safetensors")
    with pytest.raises(FileNotFoundError, match="missing"):
        load_gaussian(tmp_path / "missing.safetensors")
