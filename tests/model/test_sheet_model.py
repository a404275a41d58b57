"""The sheet model's physics, exposure, scenarios and observation model."""
from __future__ import annotations

import numpy as np
import pytest

from tissue_contract.grid import (COLS, NEIGHBOUR_COUNT, NUM_VERTICES, PINNED_ROW, REFERENCE, ROWS,
                                  TRIANGLES, vertex_index)
from tissue_contract.target import Target
from tissue_model.exposure import (Raster, exposure, exposure_batch, exposure_batch_pixelwise,
                                   exposure_batch_planar)
from tissue_model.observation import observe
from tissue_model.physics import (HOLD_WEIGHT, NOMINAL_RELAXATION, LinearPulls, Relaxation,
                                  patch_responses, pull, pull_batch, pull_weights, relax)
from tissue_model.scenarios import SCENARIOS, get_scenario, make_episode, sample_states

from fixtures.adversarial_states import adversarial_states

FINE = Raster(600, 600)


def test_grid_layout():
    assert REFERENCE.shape == (ROWS, COLS, 2)
    k = vertex_index(3, 7)
    assert k == 97
    np.testing.assert_allclose(REFERENCE.reshape(-1, 2)[k], [7 / 29, 3 / 29], rtol=1e-6)
    assert TRIANGLES.shape == (2 * 29 * 29, 3)
    assert TRIANGLES.max() == NUM_VERTICES - 1


@pytest.mark.parametrize("raster", [Raster(), Raster(40, 40)])
def test_exposure_of_known_configurations(raster):
    flat = REFERENCE.copy()
    # The flat sheet covers y <= 1: a target half below, half above the edge is half exposed.
    assert exposure(flat, Target(0.2, 0.8, 0.9, 1.1), raster) == pytest.approx(0.5, abs=1e-9)
    # Entirely beyond the sheet: fully exposed; entirely on it: fully covered.
    assert exposure(flat, Target(0.2, 0.8, 1.01, 1.2), raster) == 1.0
    assert exposure(flat, Target(0.2, 0.8, 0.2, 0.6), raster) == 0.0
    # Shift the sheet up by 0.05 over a target [0.96, 1.11]: covered up to 1.05 -> 0.6 of 0.15.
    shifted = flat + np.array([0.0, 0.05], dtype=np.float32)
    assert exposure(shifted, Target(0.35, 0.65, 0.96, 1.11), raster) == pytest.approx(0.4, abs=0.02)


def test_exposure_of_a_sheared_sheet_matches_the_triangle_area():
    # Shear the top so the free edge is the line y = 1 + 0.2 (x - 0.5) within the target's
    # columns: covered area of target [0.4, 0.6] x [0.95, 1.05] is an exact trapezoid.
    state = REFERENCE.copy()
    state[..., 1] += 0.2 * (state[..., 0] - 0.5) * state[..., 1]
    target = Target(0.4, 0.6, 0.95, 1.05)
    xs = np.linspace(0.4, 0.6, 200001)
    top = 1 + 0.2 * (xs - 0.5)
    covered = np.clip(top - 0.95, 0, 0.1).mean() / 0.1
    assert exposure(state, target) == pytest.approx(1 - covered, abs=0.005)


def test_folded_sheet_counts_overlap_once():
    state = REFERENCE.copy()
    # Fold the top three rows back down over the rows below: the union is smaller, never negative.
    state[-3:, :, 1] = state[-7:-4, :, 1][::-1]
    target = Target(0.2, 0.8, 0.8, 1.1)
    e = exposure(state, target)
    assert 0.0 <= e <= 1.0
    assert e == pytest.approx(exposure(state, target, FINE), abs=0.01)


def test_raster_error_is_within_the_stated_bound():
    # The stated resolution error (docs/sheet-world.md): mean <= 0.002, p99 <= 0.01 against a 600x600 raster.
    for name, scenario in SCENARIOS.items():
        states = sample_states(scenario, np.random.default_rng(7), 150).states
        err = np.abs(exposure_batch(states, scenario.target) - exposure_batch(states, scenario.target, FINE))
        assert err.mean() <= 0.002, name
        assert np.quantile(err, 0.99) <= 0.01, name


def test_pinned_row_stays_put_and_grasped_vertex_moves_toward_release():
    ep = make_episode(get_scenario("paper"), seed=3, index=0)
    grasp = vertex_index(25, 15)
    d = np.array([0.05, 0.12], dtype=np.float32)
    after = pull(ep.state, grasp, d, ep.relaxation)
    np.testing.assert_array_equal(after[0], ep.state[0])
    before_pt = ep.state.reshape(-1, 2)[grasp]
    after_pt = after.reshape(-1, 2)[grasp]
    release = before_pt + d
    assert np.linalg.norm(after_pt - release) < 0.05 * np.linalg.norm(d)
    # Weight at the grasp is exactly one, so the grasped vertex lands on the release point.
    np.testing.assert_allclose(after_pt, release, atol=1e-6)


def test_pull_of_a_pinned_vertex_moves_nothing_on_the_pinned_row():
    w = pull_weights(np.array([vertex_index(0, 5)]))
    assert (w[0, 0] == 0).all()


def test_zero_pull_of_a_relaxed_flat_sheet_is_a_no_op():
    out = pull(REFERENCE, vertex_index(20, 20), np.zeros(2), NOMINAL_RELAXATION)
    np.testing.assert_allclose(out, REFERENCE, atol=1e-7)


def test_batch_equals_one_at_a_time():
    ep = make_episode(get_scenario("beyond_edge"), seed=1, index=4)
    rng = np.random.default_rng(0)
    grasp = rng.integers(0, NUM_VERTICES, 16)
    disp = rng.uniform(-0.2, 0.2, (16, 2)).astype(np.float32)
    batch = pull_batch(ep.state, grasp, disp, ep.relaxation)
    for b in range(16):
        np.testing.assert_array_equal(batch[b], pull(ep.state, grasp[b], disp[b], ep.relaxation))
    target = get_scenario("beyond_edge").target
    e_batch = exposure_batch(batch, target)
    np.testing.assert_array_equal(e_batch, [exposure(s, target) for s in batch])


def test_episodes_are_deterministic_per_seed_and_index():
    sc = get_scenario("paper")
    a, b = make_episode(sc, 5, 9), make_episode(sc, 5, 9)
    np.testing.assert_array_equal(a.state, b.state)
    assert a.relaxation == b.relaxation
    assert not np.array_equal(a.state, make_episode(sc, 5, 10).state)
    assert not np.array_equal(a.state, make_episode(sc, 6, 9).state)
    assert 0.15 <= a.relaxation.alpha <= 0.35 and 5 <= a.relaxation.steps <= 15


def test_calibration_roughly_half_start_fully_exposed():
    for scenario in SCENARIOS.values():
        states = sample_states(scenario, np.random.default_rng(11), 600).states
        e = exposure_batch(states, scenario.target)
        assert 0.35 <= (e >= 1.0).mean() <= 0.65
        assert 0.25 <= (e < 0.95).mean() <= 0.6


def test_observation_model():
    state = make_episode(get_scenario("paper"), 0, 0).state
    obs = observe(state, np.random.default_rng(2), 40, 0.02)
    assert obs.indices.shape == (40,) and len(set(obs.indices.tolist())) == 40
    err = obs.points - state.reshape(-1, 2)[obs.indices]
    assert 0.01 < err.std() < 0.03
    noiseless = observe(state, np.random.default_rng(2), 900, 0.0)
    np.testing.assert_array_equal(noiseless.points, state.reshape(-1, 2)[noiseless.indices])
    with pytest.raises(ValueError):
        observe(state, np.random.default_rng(0), 901)


def test_relaxation_parameters_matter():
    ep = make_episode(get_scenario("paper"), 0, 2)
    g, d = vertex_index(27, 14), np.array([0.0, 0.15])
    a = pull(ep.state, g, d, Relaxation(0.15, 5))
    b = pull(ep.state, g, d, Relaxation(0.35, 15))
    assert np.abs(a - b).max() > 1e-3


# --- fast paths against straightforward references --------------------------------------------


def reference_relax(u: np.ndarray, held: np.ndarray, alpha, steps) -> np.ndarray:
    """Textbook Jacobi relaxation, one field at a time (what ``physics.relax`` must equal)."""
    u = np.array(u, dtype=np.float32)
    for b in range(u.shape[0]):
        a = np.float32(np.broadcast_to(alpha, u.shape[:1])[b])
        for _ in range(int(np.broadcast_to(steps, u.shape[:1])[b])):
            nsum = np.zeros_like(u[b])
            nsum[1:] = u[b, :-1]
            nsum[:-1] += u[b, 1:]
            nsum[:, 1:] += u[b, :, :-1]
            nsum[:, :-1] += u[b, :, 1:]
            scaled = (~held[b]).astype(np.float32) * a
            gain = scaled * (np.float32(1.0) / NEIGHBOUR_COUNT)
            u[b] = u[b] * (np.float32(1.0) - scaled)[..., None] + nsum * gain[..., None]
    return u


def test_relax_equals_the_reference_bit_for_bit():
    rng = np.random.default_rng(3)
    n = 40  # more than one relaxation chunk
    u = rng.normal(0.0, 0.1, (n, ROWS, COLS, 2)).astype(np.float32)
    held = rng.random((n, ROWS, COLS)) < 0.1
    held[:, PINNED_ROW] = True
    alpha = rng.uniform(0.15, 0.35, n).astype(np.float32)
    steps = rng.integers(0, 16, n)  # mixed step counts, some zero
    np.testing.assert_array_equal(relax(u.copy(), held, alpha, steps),
                                  reference_relax(u, held, alpha, steps))


def test_pull_batch_is_the_patch_pull_then_reference_relaxation():
    ep = make_episode(get_scenario("paper"), seed=2, index=5)
    rng = np.random.default_rng(4)
    grasp = rng.integers(0, NUM_VERTICES, 37)
    disp = rng.uniform(-0.25, 0.25, (37, 2)).astype(np.float32)
    w = pull_weights(grasp)
    u = (ep.state - REFERENCE)[None] + w[..., None] * disp[:, None, None, :]
    held = w > HOLD_WEIGHT
    held[:, PINNED_ROW] = True
    expected = reference_relax(u, held, ep.relaxation.alpha, ep.relaxation.steps) + REFERENCE
    np.testing.assert_array_equal(pull_batch(ep.state, grasp, disp, ep.relaxation), expected)


def test_linear_pulls_equal_pull_batch_within_float32_rounding():
    rng = np.random.default_rng(5)
    for name, scenario in SCENARIOS.items():
        ep = make_episode(scenario, seed=1, index=3)
        grasp = rng.integers(0, NUM_VERTICES, 300)
        grasp[::3] = grasp[0]  # shared grasp vertices take the shared-relaxation path
        disp = rng.uniform(-0.25, 0.25, (300, 2))
        for relaxation in (NOMINAL_RELAXATION, ep.relaxation):
            direct = pull_batch(ep.state, grasp, disp, relaxation)
            pulls = LinearPulls(ep.state, grasp, relaxation)
            linear = pulls.states(disp)
            np.testing.assert_allclose(linear, direct, rtol=0, atol=4e-7, err_msg=name)
            planar = pulls.states(disp, planar=True)
            np.testing.assert_array_equal(np.moveaxis(planar, 1, -1), linear)
            # a slice of the pulls gives the same states as the whole batch's slice
            np.testing.assert_array_equal(pulls.states(disp[10:20], slice(10, 20)), linear[10:20])
            # the exposure it predicts differs by at most a boundary pixel, rarely
            e_direct = exposure_batch(direct, scenario.target)
            e_linear = exposure_batch(linear, scenario.target)
            assert np.abs(e_direct - e_linear).max() <= 2 / 4096 and (e_direct != e_linear).mean() < 0.05
    response = patch_responses(NOMINAL_RELAXATION)
    assert response.shape == (NUM_VERTICES, ROWS, COLS) and not response.flags.writeable
    assert (response >= 0).all() and (response <= 1).all()


def test_fast_exposure_equals_the_pixelwise_reference_exactly():
    rng = np.random.default_rng(6)
    for name, scenario in SCENARIOS.items():
        t = scenario.target
        batch = adversarial_states(scenario, rng)
        for raster in (Raster(), Raster(40, 40), Raster(64, 17), Raster(7, 3)):
            fast = exposure_batch(batch, t, raster)
            np.testing.assert_array_equal(fast, exposure_batch_pixelwise(batch, t, raster), err_msg=name)
        planar = np.ascontiguousarray(np.moveaxis(batch, -1, 1))
        np.testing.assert_array_equal(exposure_batch_planar(planar, t), exposure_batch(batch, t))


def test_fast_exposure_of_grid_aligned_targets():
    # Pixel centres exactly on the flat sheet's grid lines and vertices.
    flat = np.stack([REFERENCE, REFERENCE * np.float32(0.5), REFERENCE + np.float32(1 / 58)])
    for raster in (Raster(29, 29), Raster(58, 58), Raster(64, 64)):
        for k in range(3):
            x0, y0 = -0.5 / raster.columns + 0.01 * k, -0.5 / raster.rows + 0.013 * k
            target = Target(x0, x0 + 1.0, y0, y0 + 1.0)
            np.testing.assert_array_equal(exposure_batch(flat, target, raster),
                                          exposure_batch_pixelwise(flat, target, raster))
