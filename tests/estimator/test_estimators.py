"""Estimators, losses, PCA, model files and training (pure modules, no ROS graph)."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch

from tissue_contract.grid import NUM_VERTICES, REFERENCE, SPACING
from tissue_contract.observation import Observation
from tissue_estimator.learned_mlp import LearnedInference, encode_batch, load_model
from tissue_estimator.pca import MapSolver, fit_pca
from tissue_estimator.registry import METHODS, Estimator, default_model_path, make_estimator
from tissue_estimator.training import losses
from tissue_estimator.training.cli import main as train_main
from tissue_estimator.training.learned_mlp import LatentNet, TrainConfig, per_vertex_rmse, train
from tissue_model.observation import observe, observe_batch
from tissue_model.scenarios import SCENARIOS, get_scenario, sample_states

H = SPACING  # reference edge length, 1/29
NUM_EDGES = 2 * 30 * 29


def _mesh(array) -> torch.Tensor:
    return torch.tensor(np.asarray(array, dtype=np.float32))[None]


# ---- loss terms against hand-computed values ------------------------------------------------

def test_reconstruction_loss_is_mean_squared_vertex_error():
    truth = REFERENCE.copy()
    pred = truth.copy()
    pred[4, 7] += [0.3, 0.4]  # one vertex off by a 3-4-5 triangle: squared error 0.25
    assert losses.reconstruction_loss(_mesh(pred), _mesh(truth)).item() == pytest.approx(0.25 / 900)


def test_smoothness_loss_is_mean_squared_neighbour_difference():
    # The reference grid: every one of the 1740 neighbour pairs is H apart.
    assert losses.smoothness_loss(_mesh(REFERENCE)).item() == pytest.approx(H**2, rel=1e-5)
    # One vertex moved by (0.1, 0) from a sheet collapsed to a point: an interior vertex has
    # 4 neighbours, so 4 pairs differ by 0.1.
    collapsed = np.zeros_like(REFERENCE)
    collapsed[5, 5] = [0.1, 0.0]
    assert losses.smoothness_loss(_mesh(collapsed)).item() == pytest.approx(4 * 0.01 / NUM_EDGES)


def test_stretch_loss_is_mean_squared_edge_length_deviation():
    assert losses.stretch_loss(_mesh(REFERENCE)).item() == pytest.approx(0.0, abs=1e-10)
    # Uniform scaling by 1.5: every edge is 1.5 H long, deviation 0.5 H.
    assert losses.stretch_loss(_mesh(1.5 * REFERENCE)).item() == pytest.approx((0.5 * H) ** 2, rel=1e-4)
    # Corner vertex (0, 0) moved by +d in x: its horizontal edge shortens to H - d, its vertical
    # edge becomes sqrt(H^2 + d^2); every other edge keeps length H.
    d = 0.01
    moved = REFERENCE.copy()
    moved[0, 0, 0] += d
    expected = (d**2 + (math.hypot(H, d) - H) ** 2) / NUM_EDGES
    assert losses.stretch_loss(_mesh(moved)).item() == pytest.approx(expected, rel=1e-3)


def test_total_loss_weights_the_terms_by_a_tenth():
    truth = _mesh(REFERENCE)
    pred = _mesh(1.2 * REFERENCE)
    terms = losses.geometry_regularised_loss(pred, truth)
    assert terms.total.item() == pytest.approx(
        terms.reconstruction.item() + 0.1 * terms.smoothness.item() + 0.1 * terms.stretch.item())
    # A collapsed edge must not produce NaN gradients (sqrt at 0).
    flat = torch.zeros(1, 30, 30, 2, requires_grad=True)
    losses.stretch_loss(flat).backward()
    assert torch.isfinite(flat.grad).all()


# ---- PCA and PCA-MAP ------------------------------------------------------------------------

@pytest.fixture(scope="module")
def small_pca():
    states = sample_states(get_scenario("paper"), np.random.default_rng(5), 400).states
    return fit_pca(states, 12)


def test_pca_round_trip(small_pca):
    pca = small_pca
    np.testing.assert_allclose(pca.components @ pca.components.T, np.eye(12), atol=1e-5)
    z = np.random.default_rng(1).normal(size=(3, 12)) * np.sqrt(pca.variances)
    states = pca.reconstruct(z)
    assert states.shape == (3, 30, 30, 2) and states.dtype == np.float32
    np.testing.assert_allclose(pca.project(states), z, atol=1e-4)
    np.testing.assert_allclose(pca.reconstruct(pca.project(states)), states, atol=1e-5)
    assert 0.5 < pca.explained_ratio < 1.0
    assert (np.diff(pca.variances) <= 0).all()


def test_pca_map_recovers_an_exact_pca_state_from_noiseless_observations(small_pca):
    pca = small_pca
    rng = np.random.default_rng(2)
    state = pca.reconstruct(rng.normal(size=12) * np.sqrt(pca.variances))[0]
    obs = observe(state, rng, 40, noise_std=0.0)
    # A tiny assumed noise and no residual term: the MAP becomes exact least squares.
    solver = MapSolver(pca, noise_std=1e-5, include_residual=False)
    np.testing.assert_allclose(pca.reconstruct(solver.latent(obs.indices, obs.points))[0], state,
                               atol=1e-4)
    # The batched and single-observation paths agree.
    idx, pts = observe_batch(np.stack([state, state]), rng, 40, 0.02)
    batch = solver.latent_batch(idx, pts)
    np.testing.assert_allclose(batch[1], solver.latent(idx[1], pts[1]), rtol=1e-10, atol=1e-12)


def test_map_solver_refuses_zero_noise(small_pca):
    with pytest.raises(ValueError, match="noise_std"):
        MapSolver(small_pca, 0.0)


# ---- the estimators -------------------------------------------------------------------------

def _observation(seed: int = 0, scenario: str = "paper"):
    rng = np.random.default_rng(seed)
    state = sample_states(get_scenario(scenario), rng, 1).states[0]
    return state, observe(state, rng)


def test_naive_puts_observed_vertices_at_their_points_and_the_rest_at_reference():
    state, obs = _observation()
    mesh = make_estimator("naive").estimate(obs)
    flat = mesh.reshape(NUM_VERTICES, 2)
    np.testing.assert_array_equal(flat[obs.indices], obs.points)
    others = np.setdiff1d(np.arange(NUM_VERTICES), obs.indices)
    np.testing.assert_array_equal(flat[others], REFERENCE.reshape(-1, 2)[others])


def test_oracle_returns_a_float32_copy_of_the_true_mesh():
    state, obs = _observation()
    oracle = make_estimator("oracle")
    assert oracle.needs_true_mesh
    mesh = oracle.estimate(obs, state.astype(np.float64))
    assert mesh.dtype == np.float32 and mesh.shape == (30, 30, 2)
    np.testing.assert_array_equal(mesh, state)
    with pytest.raises(ValueError, match="true mesh"):
        oracle.estimate(obs)


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("scenario", sorted(SCENARIOS))
def test_every_method_is_deterministic_and_well_shaped(method, scenario):
    state, obs = _observation(3, scenario)
    est = make_estimator(method, scenario)
    assert isinstance(est, Estimator) and est.method == method
    assert est.needs_true_mesh == (method == "oracle")
    first = est.estimate(obs, state)
    again = make_estimator(method, scenario).estimate(obs, state)
    assert first.shape == (30, 30, 2) and first.dtype == np.float32
    assert first.tobytes() == est.estimate(obs, state).tobytes() == again.tobytes()


def test_unknown_method_or_scenario_is_a_clear_error():
    with pytest.raises(ValueError, match="unknown method"):
        make_estimator("magic")
    with pytest.raises(ValueError, match="unknown scenario"):
        make_estimator("naive", "moon")


def test_out_of_range_indices_are_refused():
    obs = Observation(indices=np.array([900], dtype=np.uint32), points=np.zeros((1, 2), np.float32))
    with pytest.raises(ValueError, match="vertex indices"):
        make_estimator("naive").estimate(obs)


@pytest.mark.parametrize("scenario", sorted(SCENARIOS))
def test_shipped_model_loads_and_beats_naive_on_fresh_data(scenario):
    path = default_model_path(scenario)
    assert path.is_file() and path.stat().st_size < 4_000_000
    model = load_model(path)
    assert model.config["scenario"] == scenario and model.pca.num_components == 12
    assert 0.80 < model.pca.explained_ratio < 0.90
    # Fresh seeded data: a generator the training never used.
    rng = np.random.default_rng([2024, 7])
    truths = sample_states(get_scenario(scenario), rng, 200).states
    obs = [observe(s, rng) for s in truths]
    rmse = {m: per_vertex_rmse(np.stack([make_estimator(m, scenario).estimate(o) for o in obs]), truths)
            for m in ("learned", "naive", "pca_map")}
    assert rmse["learned"] < 0.6 * rmse["naive"]
    assert rmse["learned"] <= rmse["pca_map"] * 1.01


# ---- model files ----------------------------------------------------------------------------

def test_missing_or_corrupt_model_file_is_named(tmp_path):
    missing = tmp_path / "nothing.safetensors"
    with pytest.raises(FileNotFoundError, match="nothing.safetensors"):
        make_estimator("learned", model_path=str(missing))
    for name, content in [("garbage.safetensors", b"\x00not a model" * 10),
                          ("truncated.safetensors", default_model_path("paper").read_bytes()[:5000])]:
        bad = tmp_path / name
        bad.write_bytes(content)
        for method in ("learned", "pca_map"):
            with pytest.raises(ValueError, match=name):
                make_estimator(method, model_path=str(bad))


def test_a_safetensors_file_that_is_not_a_model_is_refused(tmp_path):
    from safetensors.numpy import save_file

    other = tmp_path / "other.safetensors"
    save_file({"w": np.zeros(3, np.float32)}, str(other))
    with pytest.raises(ValueError, match="other.safetensors.*format"):
        load_model(other)


# ---- training -------------------------------------------------------------------------------

TINY = TrainConfig(pca_states=120, hidden=16, epochs=2, steps_per_epoch=3, batch_size=8,
                   pool_size=40, pool_refresh=10, val_states=20, threads=1, device="cpu")


def test_training_with_the_same_seed_gives_identical_weights():
    quiet = lambda line: None  # noqa: E731
    first = train(TINY, progress=False, log=quiet)
    second = train(TINY, progress=False, log=quiet)
    other = train(dataclasses.replace(TINY, seed=1), progress=False, log=quiet)
    for key, value in first.weights.items():
        assert value.tobytes() == second.weights[key].tobytes(), key
    assert first.pca.components.tobytes() == second.pca.components.tobytes()
    assert first.info["val_rmse"] == second.info["val_rmse"]
    assert any(v.tobytes() != other.weights[k].tobytes() for k, v in first.weights.items())


@pytest.mark.parametrize("map_feature, map_skip", [(True, True), (True, False), (False, False)])
def test_numpy_inference_matches_the_torch_network(tmp_path, map_feature, map_skip):
    config = dataclasses.replace(TINY, map_feature=map_feature, map_skip=map_skip)
    model = train(config, progress=False, log=lambda line: None)
    path = tmp_path / "tiny.safetensors"
    model.save(path)
    loaded = load_model(path)
    assert loaded.config == model.config
    net = LatentNet(TrainConfig(**{f.name: loaded.config[f.name]
                                   for f in dataclasses.fields(TrainConfig)}))
    net.load_state_dict({k: torch.from_numpy(v) for k, v in loaded.weights.items()})
    inference = LearnedInference(loaded)
    state, obs = _observation(9)
    solver = MapSolver(loaded.pca, loaded.config["noise_std"])
    map_latents = solver.latent_batch(obs.indices[None], obs.points[None]) if map_feature else None
    dense = encode_batch(loaded.pca, loaded.config["input_scale"], obs.indices[None], obs.points[None],
                         map_latents)
    with torch.no_grad():
        whitened = net(torch.from_numpy(dense)).numpy()[0]
    np.testing.assert_allclose(inference.latent(obs.indices, obs.points),
                               whitened * np.sqrt(loaded.pca.variances), rtol=1e-4, atol=1e-6)


def test_tissue_train_cli_writes_a_loadable_model(tmp_path, capsys):
    out = tmp_path / "cli.safetensors"
    train_main(["--scenario", "beyond_edge", "--pca-states", "60", "--hidden", "8", "--epochs", "1",
                "--steps-per-epoch", "2", "--batch-size", "4", "--pool-size", "20",
                "--pool-refresh", "0", "--val-states", "10", "--threads", "1", "--device", "cpu",
                "--no-progress", "--out", str(out)])
    assert '"val_rmse"' in capsys.readouterr().out
    est = make_estimator("learned", "beyond_edge", model_path=str(out))
    state, obs = _observation(1, "beyond_edge")
    assert np.isfinite(est.estimate(obs)).all()
