"""Planning under uncertainty: the miss risk, coherent samples, the posterior modes on the wire,
and the planner without uncertainty exactly as before."""
from __future__ import annotations

import numpy as np
import pytest
from builtin_interfaces.msg import Time

from tissue_contract.codecs import (MessageError, decode_mesh, decode_mesh_covariance,
                                    decode_mesh_modes, encode_mesh)
from tissue_contract.grid import COLS, NUM_VERTICES, REFERENCE, ROWS, SPACING, vertex_index
from tissue_contract.target import Target
from tissue_estimator.registry import make_estimator
from tissue_estimator.belief import _psd_cholesky
from tissue_model.exposure import DEFAULT_RASTER, exposure
from tissue_model.observation import observe
from tissue_model.physics import NOMINAL_RELAXATION, nearest_vertex, pull
from tissue_model.scenarios import get_scenario, make_episode, observation_rng
from tissue_planner.scoring import EXPECTED_WITHOUT_MODES
from tissue_planner.planner import NOOP_VERTEX, Planner, PlannerConfig
from tissue_planner.uncertainty import draw_samples, miss_flags, sample_gains


BEYOND = get_scenario("beyond_edge")
PAPER = get_scenario("paper")


def isotropic(std_of_vertex: np.ndarray) -> np.ndarray:
    """(ROWS, COLS, 3) covariance with per-vertex std (ROWS, COLS)."""
    var = np.asarray(std_of_vertex, dtype=np.float64) ** 2
    return np.stack([var, np.zeros_like(var), var], axis=-1).astype(np.float32)


def gaussian_estimates(scenario, count: int):
    est = make_estimator("gaussian", scenario.name)
    out = []
    for k in range(count):
        state = make_episode(scenario, 0, k).state
        out.append(est.estimate_full(observe(state, observation_rng(0, k, 0))))
    return out


def reference_plan(planner: Planner, mesh: np.ndarray):
    """The planner as it was before uncertainty: the best candidate on the mean, or the no-op."""
    grasp, disp = planner.candidates(mesh)
    predicted = planner.predict(mesh, grasp, disp)
    current = exposure(mesh, planner.target)
    best = int(np.argmax(predicted))
    if predicted[best] > current:
        return int(grasp[best]), disp[best]
    return NOOP_VERTEX, np.zeros(2)


# --- the miss risk ------------------------------------------------------------------------------

def test_miss_probability_is_high_at_the_free_edge_and_zero_inside():
    std = np.full((ROWS, COLS), 0.06)
    samples = draw_samples(np.random.default_rng(0), 400, 0)
    edge, inner = vertex_index(ROWS - 1, COLS // 2), vertex_index(ROWS // 2, COLS // 2)
    p = miss_flags(REFERENCE, np.array([edge, inner]), samples, 0.05, isotropic(std), None).mean(1)
    # A rigid shift of the edge outward by more than the tolerance leaves the grasp point off the
    # sheet: P(N(0, 0.06) > 0.05) is 0.20 along the normal, more with the corners.
    assert 0.15 < p[0] < 0.45
    assert p[1] < 0.02  # inside, a neighbour always comes within reach
    tiny = miss_flags(REFERENCE, np.array([edge]), samples, 0.05,
                      isotropic(np.full((ROWS, COLS), 1e-4)), None)
    assert not tiny.any()


def test_coherent_modes_give_the_miss_risk_too():
    # One mode: the whole sheet moves by 0.06 in y (coherently); no covariance given.
    mode = np.zeros((1, ROWS, COLS, 2), dtype=np.float32)
    mode[0, ..., 1] = 0.06
    samples = draw_samples(np.random.default_rng(1), 400, 1)
    edge, inner = vertex_index(ROWS - 1, 3), vertex_index(ROWS // 2, 3)
    p = miss_flags(REFERENCE, np.array([edge, inner]), samples, 0.05, None, mode).mean(1)
    # The sheet sinks by more than 0.05 below the edge grasp point with P(N(0,1) > 0.83) = 0.20.
    assert 0.13 < p[0] < 0.28 and p[1] == 0.0
    # With a covariance equal to the mode's, nothing is left to add: the same flags.
    cov = np.zeros((ROWS, COLS, 3), dtype=np.float32)
    cov[..., 2] = 0.06**2
    np.testing.assert_array_equal(
        miss_flags(REFERENCE, np.array([edge, inner]), samples, 0.05, cov, mode),
        miss_flags(REFERENCE, np.array([edge, inner]), samples, 0.05, None, mode))


def test_a_grasp_with_large_covariance_at_the_edge_is_avoided():
    # Sheets over the target beyond the free edge: the mean's best pull grasps the free edge.
    # Make the vertices around that grasp very uncertain, the rest of the sheet certain.
    checked = 0
    for k in range(20):
        mesh = make_episode(BEYOND, 0, k).state
        mean_plan = Planner(BEYOND.target).plan(mesh)
        g = mean_plan.grasp_vertex
        if mean_plan.is_noop or g // COLS != ROWS - 1:
            continue
        std = np.full((ROWS, COLS), 1e-3)
        rows, cols = np.ogrid[:ROWS, :COLS]
        std[(abs(rows - g // COLS) <= 2) & (abs(cols - g % COLS) <= 2)] = 0.08
        cov = isotropic(std)
        risk = miss_flags(mesh, np.array([g]), draw_samples(np.random.default_rng(0), 400, 0),
                          0.05, cov, None).mean()
        assert risk > 0.2  # an edge vertex that may lie 0.08 off: often beside the sheet
        limited = Planner(BEYOND.target, PlannerConfig(max_miss_probability=0.05)).plan(mesh, cov)
        assert limited.is_noop or (limited.grasp_vertex != g and limited.miss_probability <= 0.05)
        # The expected objective discounts the risky grasp's gain by its miss probability.
        expected = Planner(BEYOND.target, PlannerConfig(objective="expected",
                                                        miss_discount=True)).plan(mesh, cov)
        assert expected.is_noop or expected.miss_probability < risk
        checked += 1
    assert checked >= 3


def test_in_a_sample_the_pull_moves_the_vertex_nearest_the_grasp_point():
    # One mode: the whole sheet shifted by three row spacings beyond its free edge. In that
    # sample the vertex under the grasp point (the mean's free-edge vertex g) is three rows into
    # the sheet, and the simulator's gripper closes on it. A rigid shift passes through the relaxation
    # unchanged, so the sample's predicted gain is exactly what the simulator does to it.
    mode = np.zeros((1, ROWS, COLS, 2), dtype=np.float32)
    mode[0, ..., 1] = 3 * SPACING
    eps = np.ones((1, 1))
    target = Target(0.3, 0.7, 0.95, 1.1)
    g = vertex_index(ROWS - 1, COLS // 2)
    shifted = REFERENCE + mode[0]
    u, distance = nearest_vertex(shifted, REFERENCE.reshape(-1, 2)[g])
    assert u == g - 3 * COLS and distance < 1e-6
    disp = np.array([[0.0, -0.2], [0.1, -0.15], [-0.12, -0.2], [0.0, -0.25]])
    grasp = np.full(disp.shape[0], g)
    miss = np.zeros((disp.shape[0], 1), dtype=bool)
    args = (REFERENCE, mode, eps, grasp, disp, miss, target, NOMINAL_RELAXATION, DEFAULT_RASTER)
    nearest, held = sample_gains(*args, nearest=True)[:, 0], sample_gains(*args)[:, 0]
    before = exposure(shifted, target)
    for k, d in enumerate(disp):
        simulated = exposure(pull(shifted, u, d, NOMINAL_RELAXATION), target) - before
        assert nearest[k] == pytest.approx(simulated, abs=2 / 4096)  # a pixel or two
    # Pulling g's patch instead (the free edge) predicts other gains.
    assert np.abs(nearest - held).max() > 0.01


def test_refinement_keeps_the_grasp_and_never_lowers_the_expected_gain():
    cfg = PlannerConfig()
    changed = 0
    for e in gaussian_estimates(BEYOND, 8):
        refined = Planner(BEYOND.target, cfg).plan(e.mesh, e.covariance, e.modes)
        plain = Planner(BEYOND.target, PlannerConfig(refine=False)).plan(e.mesh, e.covariance,
                                                                         e.modes)
        assert refined.is_noop == plain.is_noop
        if plain.is_noop:
            continue
        assert refined.grasp_vertex == plain.grasp_vertex
        assert refined.expected_gain >= plain.expected_gain
        length = float(np.hypot(*refined.displacement))
        assert cfg.min_displacement - 1e-6 <= length <= cfg.max_displacement + 1e-6
        changed += not np.array_equal(refined.release_point, plain.release_point)
    assert changed >= 1  # a turned or rescaled pull did better somewhere


# --- without uncertainty: as before ------------------------------------------------------------

@pytest.mark.parametrize("scenario", [PAPER, BEYOND])
def test_without_uncertainty_the_plan_is_the_means(scenario):
    configs = [PlannerConfig(), PlannerConfig(objective="expected", max_miss_probability=0.1,
                                              miss_discount=True),
               PlannerConfig(objective="mean")]
    for estimate in gaussian_estimates(scenario, 4):
        plans = [Planner(scenario.target, c).plan(estimate.mesh) for c in configs]
        grasp, disp = reference_plan(Planner(scenario.target), estimate.mesh)
        for plan in plans:
            assert plan.grasp_vertex == grasp
            np.testing.assert_array_equal(plan.displacement, disp)
            np.testing.assert_array_equal(plan.grasp_point, plans[0].grasp_point)
            assert plan.predicted_exposure == plans[0].predicted_exposure
            assert plan.miss_probability is None
        # The mean objective without a limit ignores the uncertainty it is given.
        same = Planner(scenario.target, PlannerConfig(objective="mean")).plan(
            estimate.mesh, estimate.covariance, estimate.modes)
        np.testing.assert_array_equal(same.release_point, plans[2].release_point)
        # Expected without modes (no miss discount, no limit): the mean's plan too.
        cov_only = Planner(scenario.target, PlannerConfig(objective="expected")).plan(
            estimate.mesh, estimate.covariance)
        np.testing.assert_array_equal(cov_only.release_point, plans[2].release_point)


def _same_plan(a, b) -> None:
    assert a.grasp_vertex == b.grasp_vertex
    np.testing.assert_array_equal(a.grasp_point, b.grasp_point)
    np.testing.assert_array_equal(a.release_point, b.release_point)
    assert (a.predicted_exposure, a.current_exposure) == (b.predicted_exposure, b.current_exposure)
    assert (a.miss_probability, a.expected_gain) == (b.miss_probability, b.expected_gain)


@pytest.mark.parametrize("scenario", [PAPER, BEYOND], ids=lambda s: s.name)
def test_expected_without_modes_is_the_means_plan_and_says_so(scenario):
    estimates = gaussian_estimates(scenario, 3)
    for extra in ({}, {"max_miss_probability": 0.1}):
        mean = Planner(scenario.target, PlannerConfig(objective="mean", **extra))
        expected = Planner(scenario.target, PlannerConfig(objective="expected", **extra))
        for args in [(e.mesh,) for e in estimates] + [(e.mesh, e.covariance) for e in estimates]:
            a, b = expected.plan(*args), mean.plan(*args)
            _same_plan(a, b)
            assert a.objective_used == "mean" and a.note == EXPECTED_WITHOUT_MODES
            assert b.objective_used == "mean" and b.note is None
        # with modes: the expected objective itself, and no note
        e = estimates[0]
        sampled = expected.plan(e.mesh, e.covariance, e.modes)
        assert sampled.objective_used == "expected" and sampled.note is None
        assert mean.plan(e.mesh, e.covariance, e.modes).note is None
    # the no-op (a target the flat sheet leaves fully exposed) is said too
    noop = Planner(BEYOND.target).plan(REFERENCE.copy(), estimates[0].covariance)
    assert noop.is_noop and noop.note == EXPECTED_WITHOUT_MODES
    # miss_discount (covariance, no modes): the mean's gain discounted, and the note says that
    e = estimates[0]
    discounted = Planner(scenario.target, PlannerConfig(miss_discount=True)).plan(e.mesh,
                                                                               e.covariance)
    assert discounted.objective_used == "mean"
    assert discounted.note == EXPECTED_WITHOUT_MODES + "'s gain times (1 - miss probability)"
    assert discounted.is_noop or discounted.expected_gain is not None
    plain = Planner(scenario.target, PlannerConfig(miss_discount=True)).plan(e.mesh)
    assert plain.note == EXPECTED_WITHOUT_MODES  # nothing to discount by without a covariance


def test_plans_are_pure_functions_of_the_estimate():
    estimates = gaussian_estimates(BEYOND, 3)
    cfg = PlannerConfig(objective="expected", max_miss_probability=0.1)
    first = [Planner(BEYOND.target, cfg).plan(e.mesh, e.covariance, e.modes) for e in estimates]
    planner = Planner(BEYOND.target, cfg)
    again = [planner.plan(e.mesh, e.covariance, e.modes) for e in reversed(estimates)][::-1]
    for a, b in zip(first, again):
        np.testing.assert_array_equal(a.grasp_point, b.grasp_point)
        np.testing.assert_array_equal(a.release_point, b.release_point)
        assert a.expected_gain == b.expected_gain and a.miss_probability == b.miss_probability
    # The candidates do not depend on the uncertainty: only the choice among them does.
    e = estimates[0]
    grasp, _ = planner.candidates(e.mesh)
    assert first[0].is_noop or first[0].grasp_vertex in grasp


def test_expected_objective_uses_the_modes_and_keeps_the_noop_rule():
    # A fully exposed target: no pull beats the mesh as it is, on the mean or on samples.
    mesh = REFERENCE.copy()
    far = PAPER.target.__class__(0.35, 0.65, 0.2, 0.4)  # on the sheet, far from the free edge
    est = gaussian_estimates(PAPER, 1)[0]
    plan = Planner(far, PlannerConfig(objective="expected")).plan(mesh, est.covariance, est.modes)
    assert plan.is_noop and plan.grasp_vertex == NOOP_VERTEX


# --- the modes: estimator and wire ------------------------------------------------------------

def test_gaussian_modes_are_the_top_of_the_posterior_covariance():
    est = make_estimator("gaussian", "beyond_edge", posterior_modes=4)
    state = make_episode(BEYOND, 0, 0).state
    e = est.estimate_full(observe(state, observation_rng(0, 0, 0)))
    assert e.modes.shape == (4, ROWS, COLS, 2) and e.modes.dtype == np.float32
    b = e.belief
    spread = b.factor @ _psd_cholesky(b.z_cov)
    w, v = np.linalg.eigh(spread @ spread.T)
    top = (v[:, -4:] * w[-4:]) @ v[:, -4:].T * est.model.covariance_scale
    m = e.modes.reshape(4, -1).astype(np.float64)
    np.testing.assert_allclose(m.T @ m, top, atol=2e-4 * np.abs(top).max())
    # The marginals are the same as without modes.
    none = make_estimator("gaussian", "beyond_edge", posterior_modes=0).estimate_full(
        observe(state, observation_rng(0, 0, 0)))
    assert none.modes is None
    np.testing.assert_array_equal(none.covariance, e.covariance)
    with pytest.raises(ValueError):
        make_estimator("gaussian", "paper", posterior_modes=65)


def test_modes_round_trip_through_the_codec():
    rng = np.random.default_rng(0)
    mesh = (REFERENCE + rng.normal(0, 0.01, REFERENCE.shape)).astype(np.float32)
    cov = isotropic(np.full((ROWS, COLS), 0.02))
    modes = rng.normal(0, 0.01, (3, ROWS, COLS, 2)).astype(np.float32)
    msg = encode_mesh(mesh, Time(sec=1), "world", cov, modes)
    assert msg.point_step == 24 + 8 * 3 and len(msg.data) == NUM_VERTICES * (24 + 24)
    np.testing.assert_array_equal(decode_mesh(msg), mesh)  # x, y, z readers unaffected
    np.testing.assert_array_equal(decode_mesh_covariance(msg), cov)
    np.testing.assert_array_equal(decode_mesh_modes(msg), modes)
    assert decode_mesh_modes(encode_mesh(mesh, Time(), "world", cov)) is None
    assert decode_mesh_modes(encode_mesh(mesh, Time(), "world")) is None
    with pytest.raises(ValueError):
        encode_mesh(mesh, Time(), "world", None, modes)
    broken = encode_mesh(mesh, Time(), "world", cov, modes)
    broken.fields = [f for f in broken.fields if f.name != "mode1_y"]
    with pytest.raises(MessageError, match="both axes"):
        decode_mesh_modes(broken)
    nan = modes.copy()
    nan[1, 2, 3, 0] = np.nan
    with pytest.raises(MessageError, match="non-finite"):
        decode_mesh_modes(encode_mesh(mesh, Time(), "world", cov, nan))


def test_wire_plans_equal_in_process_plans():
    # The node plans on what it decodes: float32 on the wire and in process, the same plan.
    e = gaussian_estimates(BEYOND, 1)[0]
    msg = encode_mesh(e.mesh, Time(sec=2), "world", e.covariance, e.modes)
    planner = Planner(BEYOND.target, PlannerConfig(objective="expected"))
    a = planner.plan(e.mesh, e.covariance, e.modes)
    b = planner.plan(decode_mesh(msg), decode_mesh_covariance(msg), decode_mesh_modes(msg))
    np.testing.assert_array_equal(a.release_point, b.release_point)
    assert a.expected_gain == b.expected_gain
