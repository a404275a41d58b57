"""Sensor faults (seeded, on the simulator's steps), blind steps answered with the prior, and the
robust screens that discount inconsistent points. No DDS here."""
from __future__ import annotations

import numpy as np
import pytest

from tissue_contract.codecs import (EstimateReport, MessageError, decode_estimate_report,
                                    encode_estimate_report, ns_to_stamp)
from tissue_contract.observation import Observation
from tissue_estimator.registry import METHODS, make_estimator
from tissue_estimator.fusion import BeliefFilter
from tissue_estimator.robust import Robustness, gate
from tissue_model.observation import observe
from tissue_model.scenarios import get_scenario, observation_rng
from tissue_sim.faults import NO_FAULTS, WORKSPACE, SensorFaults, corrupt_batch, fault_counts
from tissue_sim.world import SheetWorld


EMPTY = Observation(indices=np.zeros(0, np.uint32), points=np.zeros((0, 2), np.float32))


def _steps(faults: SensorFaults, count: int = 6, seed: int = 4):
    """The first observations of ``count`` episodes of a world with ``faults``."""
    world = SheetWorld(get_scenario("paper"), seed, faults=faults)
    return [world.reset() for _ in range(count)]


def test_a_world_without_faults_draws_what_it_always_drew():
    for step in _steps(NO_FAULTS, 3):
        want = observe(step.state, observation_rng(4, step.episode, 0))
        np.testing.assert_array_equal(step.observation.indices, want.indices)
        np.testing.assert_array_equal(step.observation.points, want.points)


def test_outliers_move_their_share_of_points_into_the_workspace_indices_kept():
    clean, faulty = _steps(NO_FAULTS), _steps(SensorFaults(outlier_share=0.25))
    for a, b in zip(clean, faulty):
        np.testing.assert_array_equal(a.observation.indices, b.observation.indices)
        moved = (a.observation.points != b.observation.points).any(axis=1)
        assert moved.sum() == 10  # round(0.25 * 40)
        far = b.observation.points[moved]
        (x0, x1), (y0, y1) = WORKSPACE
        assert ((far[:, 0] >= x0) & (far[:, 0] <= x1) & (far[:, 1] >= y0) & (far[:, 1] <= y1)).all()
    again = _steps(SensorFaults(outlier_share=0.25))
    np.testing.assert_array_equal(again[2].observation.points, faulty[2].observation.points)


def test_swaps_give_points_unobserved_vertices_indices_positions_kept():
    clean, faulty = _steps(NO_FAULTS), _steps(SensorFaults(swap_share=0.1))
    for a, b in zip(clean, faulty):
        np.testing.assert_array_equal(a.observation.points, b.observation.points)
        changed = a.observation.indices != b.observation.indices
        assert changed.sum() == 4
        assert not np.isin(b.observation.indices[changed], a.observation.indices).any()
        assert np.unique(b.observation.indices).size == 40  # no repeated index to be dropped


def test_blind_steps_have_no_points_at_their_probability():
    assert all(s.observation.indices.size == 0 for s in _steps(SensorFaults(blind_probability=1.0)))
    half = [s.observation.indices.size for s in _steps(SensorFaults(blind_probability=0.5), 40)]
    assert 8 <= half.count(0) <= 32 and set(half) == {0, 40}
    assert half == [s.observation.indices.size
                    for s in _steps(SensorFaults(blind_probability=0.5), 40)]  # seeded


def test_corrupt_batch_marks_disjoint_outliers_and_swaps():
    rng = np.random.default_rng(0)
    idx = np.argsort(rng.random((50, 900)), axis=1)[:, :40]
    pts = rng.random((50, 40, 2)).astype(np.float32)
    faults = SensorFaults(outlier_share=0.1, swap_share=0.2)
    new_idx, new_pts, kind = corrupt_batch(idx, pts, faults, np.random.default_rng(1))
    assert fault_counts(40, faults) == (4, 8)
    assert ((kind == 1).sum(1) == 4).all() and ((kind == 2).sum(1) == 8).all()
    np.testing.assert_array_equal(new_idx[kind != 2], idx[kind != 2])
    np.testing.assert_array_equal(new_pts[kind != 1], pts[kind != 1])


@pytest.mark.parametrize("bad", [dict(outlier_share=1.5), dict(swap_share=-0.1),
                                 dict(outlier_share=0.6, swap_share=0.6)])
def test_fault_settings_out_of_range_are_refused(bad):
    with pytest.raises(ValueError):
        SensorFaults(**bad)


def _observed(seed: int = 3):
    state = SheetWorld(get_scenario("paper"), seed).reset().state
    return state, observe(state, np.random.default_rng(seed))


def test_the_gate_rejects_a_constructed_outlier_and_keeps_the_inliers():
    est = make_estimator("gaussian", "paper")
    state, obs = _observed()
    prior = est.model.prior.belief()
    kept, _ = gate(prior, obs.indices, obs.points, est.noise_std)
    assert kept.all()  # a clean observation: nothing discounted
    points = obs.points.copy()
    points[7] += np.float32([0.3, -0.2])
    flat = state.reshape(-1, 2)
    # A swap: point 11 carries the index of the vertex farthest from it.
    indices = obs.indices.copy()
    far = np.argmax(((flat - points[11]) ** 2).sum(1))
    indices[11] = far
    kept, d2 = gate(prior, indices, points, est.noise_std)
    assert not kept[7] and not kept[11] and kept.sum() == 38
    assert d2[7] > 25 and d2[11] > 25
    screened = est.estimate_full(Observation(indices, points))
    plain = make_estimator("gaussian", "paper", robust=False).estimate_full(Observation(indices, points))
    assert screened.discounted == 2 and plain.discounted == 0
    error = lambda e: float(np.sqrt(((e.mesh - state) ** 2).sum(-1).mean()))  # noqa: E731
    assert error(screened) < 0.5 * error(plain)


@pytest.mark.parametrize("screen", ["gate", "student_t"])
def test_both_screens_discount_the_outlier(screen):
    est = make_estimator("gaussian", "paper", robust=Robustness(screen))
    _, obs = _observed(5)
    points = obs.points.copy()
    points[2] += np.float32([-0.4, 0.3])
    result = est.estimate_full(Observation(obs.indices, points))
    assert result.discounted >= 1
    # What is left of the outlier's pull: the estimate as if the point had not been sent.
    others = np.arange(40) != 2
    without = est.estimate_full(Observation(obs.indices[others], obs.points[others]))
    assert np.abs(result.mesh - without.mesh).max() < 0.02
    plain = make_estimator("gaussian", "paper", robust=False)
    assert np.abs(plain.estimate_full(Observation(obs.indices, points)).mesh - without.mesh).max() > 0.1


def test_without_the_screen_conditioning_is_what_it_was():
    _, obs = _observed()
    plain = make_estimator("gaussian", "paper", robust=False)
    belief = plain.model.prior.belief()
    from tissue_estimator.belief import condition

    want = condition(belief, obs.indices, obs.points, plain.noise_std)
    np.testing.assert_array_equal(plain.estimate_full(obs).mesh, want.mesh())


@pytest.mark.parametrize("method", METHODS)
def test_every_method_answers_a_blind_step_with_its_prior(method):
    est = make_estimator(method, "paper")
    state, _ = _observed()
    result = est.estimate_full(EMPTY, state)
    assert result.mesh.shape == (30, 30, 2) and np.isfinite(result.covariance).all()
    if method in ("gaussian", "residual_mlp"):
        prior = make_estimator("gaussian", "paper").model.prior
        np.testing.assert_allclose(result.mesh.reshape(-1), prior.mean, atol=1e-6)
        assert (result.covariance[1:, :, 0] > 0).all()


@pytest.mark.parametrize("method", ["gaussian", "residual_mlp"])
def test_a_blind_step_after_a_pull_is_the_fused_prediction(method):
    est = make_estimator(method, "paper")
    _, obs = _observed()
    tracker = BeliefFilter(est)
    first = tracker.on_observation(1, obs)
    grasp = first.mesh[25, 15].astype(np.float64)
    tracker.on_pull(1, grasp, grasp + np.array([0.02, -0.15]))
    blind = tracker.on_observation(2, EMPTY)
    assert tracker.fused_last
    predicted = est.propagate(first.belief, grasp, grasp + np.array([0.02, -0.15]))  # type: ignore[attr-defined]
    np.testing.assert_array_equal(blind.mesh, predicted.mesh())


def test_estimate_reports_round_trip_through_diagnostics():
    for report in (EstimateReport(40, 3, True), EstimateReport(0, 0, False)):
        msg = encode_estimate_report(report, ns_to_stamp(5), "tissue")
        assert decode_estimate_report(msg) == report
    assert msg.status[0].level == msg.status[0].WARN
    msg.status[0].name = "other"
    with pytest.raises(MessageError):
        decode_estimate_report(msg)
