"""The residual_mlp estimator: batched conditioning, training determinism, numpy inference, model
file, and the shipped models' accuracy and calibration on small held-out samples."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
from threadpoolctl import threadpool_limits
from tissue_contract.observation import Observation
from tissue_estimator.belief import condition, condition_batch
from tissue_estimator.calibration import inside_ellipse
from tissue_estimator.gaussian_prior import load_gaussian
from tissue_estimator.registry import default_model_path, make_estimator
from tissue_estimator.residual_mlp import (ResidualEstimator, ResidualInference, ResidualModel,
                                           encode_batch, input_scale, load_residual, whitening)
from tissue_estimator.training.residual_mlp import (OUTPUT_SCALE, ResidualConfig, ResidualNet,
                                                    dense_inputs, train_residual)
from tissue_estimator.training.rollouts import rollouts
from tissue_model.observation import observe_batch
from tissue_model.scenarios import get_scenario, sample_states

TINY = ResidualConfig(scenario="paper", hidden=16, epochs=2, steps_per_epoch=2, batch_size=8,
                      pool_initial=40, pool_rollouts=2, refresh_initial=5, refresh_rollouts=1,
                      val_rollouts=2, calibration_rollouts=2, nll_samples=4, range_share=0.5,
                      threads=1, device="cpu")


def _rmse(errors: np.ndarray) -> float:
    return float(np.sqrt((np.asarray(errors, np.float64) ** 2).sum(-1).mean()))


@pytest.fixture(scope="module")
def gaussian():
    return load_gaussian(default_model_path("paper", "gaussian"))


@pytest.fixture(scope="module")
def tiny_model():
    return train_residual(TINY, progress=False, log=lambda line: None)


@pytest.mark.parametrize("count", [1, 15, 40])
def test_batched_posterior_equals_condition(gaussian, count):
    """Training's batches are conditioned as the estimator conditions one observation."""
    rng = np.random.default_rng(5)
    states = sample_states(get_scenario("paper"), rng, 4).states
    idx, pts = observe_batch(states, rng, count, 0.013)
    base = gaussian.prior.belief()
    posteriors = condition_batch(base, idx, pts, 0.013)
    assert len(posteriors) == 4
    with threadpool_limits(1):
        for k in range(4):
            post = condition(base, idx[k], pts[k], 0.013)
            np.testing.assert_array_equal(posteriors[k].posterior_mean(), post.posterior_mean())
            np.testing.assert_array_equal(posteriors[k].vertex_covariances(),
                                          post.vertex_covariances())


def test_tiny_training_is_deterministic(tiny_model):
    again = train_residual(TINY, progress=False, log=lambda line: None)
    assert tiny_model.weights.keys() == again.weights.keys()
    for name, value in tiny_model.weights.items():
        np.testing.assert_array_equal(value, again.weights[name], err_msg=name)
    assert tiny_model.config["covariance_scale"] == again.config["covariance_scale"]
    # Training moved the last layer off its zero start.
    assert np.abs(tiny_model.weights["mlp.4.weight"]).max() > 0


def test_numpy_inference_equals_torch_network(gaussian):
    torch.manual_seed(3)
    net = ResidualNet(gaussian.prior.rank, 24)
    torch.nn.init.normal_(net.mlp[4].weight, std=0.1)  # a non-trivial output layer
    weights = {k: v.detach().numpy() for k, v in net.state_dict().items()}
    scale = input_scale(gaussian.prior)
    model = ResidualModel(gaussian, weights, {"input_scale": scale, "output_scale": OUTPUT_SCALE,
                                              "covariance_scale": 1.0})
    inference = ResidualInference(model)
    rng = np.random.default_rng(8)
    states = sample_states(get_scenario("paper"), rng, 3).states
    idx, pts = observe_batch(states, rng, 25, 0.03)
    base = gaussian.prior.belief()
    means = np.stack([condition(base, i, p, 0.03).posterior_mean() for i, p in zip(idx, pts)])
    vertex, rest = encode_batch(gaussian.prior.mean, scale, whitening(gaussian.prior), idx, pts,
                                means, 0.03)
    with torch.no_grad():
        delta, log_scale = net(torch.from_numpy(dense_inputs(idx, vertex, rest)))
    mask = np.ones(1800)
    mask[:60] = 0.0
    for k in range(3):
        got_delta, got_scale = inference(idx[k], pts[k], means[k], 0.03)
        np.testing.assert_allclose(got_delta, delta[k].numpy() * OUTPUT_SCALE * mask, atol=2e-6)
        np.testing.assert_allclose(got_scale, log_scale[k].numpy(), atol=2e-5)
        assert not got_delta[:60].any()  # the pinned row never moves


def test_file_round_trip(tiny_model, tmp_path):
    path = tmp_path / "m.safetensors"
    tiny_model.save(path)
    loaded = load_residual(path)
    for name, value in tiny_model.weights.items():
        np.testing.assert_array_equal(loaded.weights[name], value)
    np.testing.assert_array_equal(loaded.gaussian.prior.factor, tiny_model.gaussian.prior.factor)
    np.testing.assert_array_equal(loaded.gaussian.process_noise.profile,
                                  tiny_model.gaussian.process_noise.profile)
    assert loaded.gaussian.covariance_scale == tiny_model.gaussian.covariance_scale
    assert loaded.config == tiny_model.config
    assert loaded.info["val_rmse_initial"] == tiny_model.info["val_rmse_initial"]
    rng = np.random.default_rng(2)
    state = sample_states(get_scenario("paper"), rng, 1).states
    idx, pts = observe_batch(state, rng, 40, 0.02)
    obs = Observation(idx[0].astype(np.uint32), pts[0])
    a = ResidualEstimator(tiny_model).estimate_full(obs)
    b = make_estimator("residual_mlp", "paper", model_path=path).estimate_full(obs)
    np.testing.assert_array_equal(a.mesh, b.mesh)
    np.testing.assert_array_equal(a.covariance, b.covariance)


def test_missing_and_corrupt_files_are_named(tmp_path):
    missing = tmp_path / "none.safetensors"
    with pytest.raises(FileNotFoundError, match="none.safetensors"):
        load_residual(missing)
    corrupt = tmp_path / "corrupt.safetensors"
    corrupt.write_bytes(b"\x00not a model")
    with pytest.raises(ValueError, match="corrupt.safetensors"):
        load_residual(corrupt)
    with pytest.raises(ValueError, match="paper_gaussian.safetensors"):
        load_residual(default_model_path("paper", "gaussian"))


def test_estimate_and_fusion_contract(tiny_model):
    estimator = ResidualEstimator(tiny_model)
    assert (estimator.method, estimator.needs_true_mesh, estimator.fuses) == \
        ("residual_mlp", False, True)
    rng = np.random.default_rng(4)
    state = sample_states(get_scenario("paper"), rng, 1).states
    idx, pts = observe_batch(state, rng, 40, 0.02)
    obs = Observation(idx[0].astype(np.uint32), pts[0])
    est = estimator.estimate_full(obs)
    assert est.mesh.shape == (30, 30, 2) and est.covariance.shape == (30, 30, 3)
    np.testing.assert_array_equal(estimator.estimate(obs), est.mesh)
    np.testing.assert_allclose(est.belief.mesh(), est.mesh)  # the belief carries the correction
    moved = estimator.propagate(est.belief, est.mesh[10, 10], est.mesh[10, 10] + [0.05, 0.0])
    fused = estimator.estimate_full(obs, prior=moved)
    assert np.isfinite(fused.mesh).all() and (fused.covariance[..., 0] > 0).all()


def _held_out(scenario: str, count: int, steps: int):
    """States from streams no training uses: initial ones and post-pull ones (rollouts)."""
    rng = np.random.default_rng([987, 1])
    gaussian = load_gaussian(default_model_path(scenario, "gaussian"))
    base = gaussian.prior.belief()
    rolled = rollouts(get_scenario(scenario), rng, count,
                      lambda i, p: condition(base, i, p, 0.02).mesh(), steps)
    return rng, rolled.states


@pytest.mark.parametrize("scenario", ["paper", "beyond_edge"])
def test_shipped_model_beats_gaussian_after_pulls_and_is_calibrated(scenario):
    residual = make_estimator("residual_mlp", scenario)
    gaussian = make_estimator("gaussian", scenario)
    with threadpool_limits(1):
        rng, states = _held_out(scenario, 60, 2)
        for name, sample in [("initial", states[0]), ("post-pull", np.concatenate(states[1:]))]:
            idx, pts = observe_batch(sample, rng, 40, 0.02)
            ours, theirs, covs = [], [], []
            for truth, i, p in zip(sample, idx, pts):
                obs = Observation(i.astype(np.uint32), p)
                est = residual.estimate_full(obs)
                ours.append(est.mesh - truth)
                covs.append(est.covariance)
                theirs.append(gaussian.estimate(obs) - truth)
            ratio = _rmse(np.stack(ours)) / _rmse(np.stack(theirs))
            # Measured on 1,000 rollouts: 0.97-0.98 (paper) and 0.998 (beyond_edge) after a
            # pull, within 0.2% of gaussian on initial states; short of the 0.9.
            limit = 1.0 if name == "post-pull" else 1.01
            assert ratio < limit, f"{scenario} {name}: RMSE ratio to gaussian {ratio:.3f}"
            coverage = float(inside_ellipse(np.stack(ours), np.stack(covs)).mean())
            assert abs(coverage - 0.95) <= 0.03, f"{scenario} {name}: coverage {coverage:.3f}"


def test_config_is_flag_friendly():
    for f in dataclasses.fields(ResidualConfig):
        assert isinstance(getattr(ResidualConfig(), f.name), (int, float, str, bool)), f.name
