"""The planner as a pure module: candidates, prediction, choice, determinism, no-op."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from tissue_contract.grid import COLS, NUM_VERTICES, PINNED_ROW, REFERENCE, ROWS
from tissue_contract.target import Target
from tissue_model.exposure import exposure, exposure_batch
from tissue_model.physics import NOMINAL_RELAXATION, pull, pull_batch
from tissue_model.scenarios import get_scenario, make_episode
from tissue_planner.planner import NOOP_VERTEX, PROPOSALS, Planner, PlannerConfig

PAPER = get_scenario("paper")
BEYOND = get_scenario("beyond_edge")


def improvable_states(scenario, count: int, seed: int = 0) -> list[np.ndarray]:
    """The first ``count`` episode states of ``seed`` that a pull can improve."""
    states, k = [], 0
    while len(states) < count:
        state = make_episode(scenario, seed, k).state
        if exposure(state, scenario.target) < 0.95:
            states.append(state)
        k += 1
    return states


@pytest.mark.parametrize("proposal", PROPOSALS)
def test_candidates_are_valid_pulls(proposal):
    cfg = PlannerConfig(num_candidates=500, proposal=proposal)
    grasp, disp = Planner(PAPER.target, cfg).candidates(improvable_states(PAPER, 1)[0])
    assert grasp.shape == (500,) and disp.shape == (500, 2) and disp.dtype == np.float64
    assert ((grasp >= COLS * (PINNED_ROW + 1)) & (grasp < NUM_VERTICES)).all()  # never the pinned row
    length = np.hypot(*disp.T)
    assert (length >= cfg.min_displacement - 1e-6).all() and (length <= cfg.max_displacement + 1e-6).all()
    # float32-exact, so the simulator executes exactly the predicted pull
    np.testing.assert_array_equal(disp, disp.astype(np.float32))
    # groups of displacements_per_grasp candidates share a grasp vertex
    groups = grasp.reshape(-1, cfg.displacements_per_grasp)
    assert (groups == groups[:, :1]).all()


def test_target_weighted_concentrates_near_the_target():
    state = improvable_states(PAPER, 1)[0]
    t = PAPER.target
    near = []
    for proposal in PROPOSALS:
        grasp, _ = Planner(t, PlannerConfig(num_candidates=2000, proposal=proposal)).candidates(state)
        pos = state.reshape(-1, 2)[grasp]
        dist = np.hypot(np.maximum(np.maximum(t.x_min - pos[:, 0], pos[:, 0] - t.x_max), 0),
                        np.maximum(np.maximum(t.y_min - pos[:, 1], pos[:, 1] - t.y_max), 0))
        near.append((dist < 0.2).mean())
    uniform, weighted = near
    assert weighted > 0.8 > 0.3 > uniform


def test_prediction_is_the_batch_model_with_nominal_relaxation():
    planner = Planner(BEYOND.target, PlannerConfig(num_candidates=300))
    for state in improvable_states(BEYOND, 3):
        grasp, disp = planner.candidates(state)
        reference = exposure_batch(pull_batch(state, grasp, disp, NOMINAL_RELAXATION), BEYOND.target)
        # Linear prediction equals the direct batch within float32 rounding: a pixel at most.
        np.testing.assert_allclose(planner.predict(state, grasp, disp), reference, atol=1.5 / 4096)


@pytest.mark.parametrize("scenario", [PAPER, BEYOND], ids=lambda s: s.name)
def test_chosen_pull_is_the_argmax_of_the_predictions(scenario):
    planner = Planner(scenario.target, PlannerConfig(num_candidates=200, seed=4))
    for state in improvable_states(scenario, 4):
        plan = planner.plan(state)
        grasp, disp = planner.candidates(state)
        predicted = planner.predict(state, grasp, disp)
        best = int(np.argmax(predicted))
        assert plan.current_exposure == exposure(state, scenario.target)
        assert not plan.is_noop  # improvable states: some candidate beats doing nothing
        assert plan.grasp_vertex == grasp[best]
        assert plan.predicted_exposure == predicted[best] == predicted.max()
        np.testing.assert_array_equal(plan.grasp_point, state.reshape(-1, 2)[grasp[best]])
        np.testing.assert_array_equal(plan.release_point, plan.grasp_point + disp[best])
        assert plan.predicted_exposure > plan.current_exposure


@pytest.mark.parametrize("proposal", PROPOSALS)
def test_more_candidates_never_lower_the_predicted_exposure(proposal):
    small = Planner(PAPER.target, PlannerConfig(num_candidates=200, proposal=proposal, seed=2))
    large = Planner(PAPER.target, PlannerConfig(num_candidates=2000, proposal=proposal, seed=2))
    for state in improvable_states(PAPER, 4, seed=1):
        g_small, d_small = small.candidates(state)
        g_large, d_large = large.candidates(state)
        # nested: the first 200 of 2,000 candidates are the 200 candidates
        np.testing.assert_array_equal(g_large[:200], g_small)
        np.testing.assert_array_equal(d_large[:200], d_small)
        # and predicted alike, whatever else is in the batch
        np.testing.assert_array_equal(large.predict(state, g_large, d_large)[:200],
                                      small.predict(state, g_small, d_small))
        assert large.plan(state).predicted_exposure >= small.plan(state).predicted_exposure


def test_plan_is_a_pure_function_of_config_target_and_mesh():
    state, other = improvable_states(PAPER, 2)
    planner = Planner(PAPER.target)
    first = planner.plan(state)
    planner.plan(other)  # call order must not matter
    again = Planner(PAPER.target).plan(state.copy())
    for field in dataclasses.fields(first):
        np.testing.assert_array_equal(getattr(first, field.name), getattr(again, field.name))
    # the seed and the mesh both change the draw
    base = planner.candidates(state)[1]
    assert not np.array_equal(base, Planner(PAPER.target, PlannerConfig(seed=1)).candidates(state)[1])
    nudged = state.copy()
    nudged[29, 29, 0] = np.nextafter(nudged[29, 29, 0], np.float32(2))
    assert not np.array_equal(base, planner.candidates(nudged)[1])


def test_no_candidate_better_gives_the_no_op():
    # Fully exposed: nothing can beat exposure 1, so the planner leaves the sheet alone.
    flat = REFERENCE.copy()
    plan = Planner(BEYOND.target).plan(flat)
    assert plan.is_noop and plan.current_exposure == plan.predicted_exposure == 1.0
    assert plan.grasp_vertex == NOOP_VERTEX
    np.testing.assert_array_equal(plan.grasp_point, flat.reshape(-1, 2)[NOOP_VERTEX])
    np.testing.assert_array_equal(plan.displacement, [0.0, 0.0])
    # Fully covered deep inside the sheet: no pull of <= 0.25 uncovers any of it.
    deep = Planner(Target(0.4, 0.6, 0.3, 0.5)).plan(flat)
    assert deep.is_noop and deep.current_exposure == 0.0


def test_plan_executed_in_the_world_with_the_true_mesh_improves():
    # The oracle loop: plan on the true state, execute with the episode's true relaxation.
    gains = []
    for k in range(12):
        ep = make_episode(PAPER, 0, k)
        plan = Planner(PAPER.target).plan(ep.state)
        after = ep.state if plan.is_noop else pull(ep.state, plan.grasp_vertex, plan.displacement,
                                                   ep.relaxation)
        gains.append(exposure(after, PAPER.target) - plan.current_exposure)
    assert np.mean(gains) > 0.05 and min(gains) > -0.05


def test_config_is_validated():
    for bad in (dict(num_candidates=0), dict(proposal="nope"), dict(min_displacement=0.0),
                dict(max_displacement=0.5), dict(min_displacement=0.3, max_displacement=0.2),
                dict(displacements_per_grasp=0), dict(grasp_spread=0.0), dict(uniform_share=1.5)):
        with pytest.raises(ValueError):
            PlannerConfig(**bad)
    with pytest.raises(ValueError):
        Planner(PAPER.target).plan(np.zeros((ROWS, COLS)))
