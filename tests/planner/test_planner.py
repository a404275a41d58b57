"""The planner as a pure module: candidates, prediction, choice, determinism, no-op."""
from __future__ import annotations

import dataclasses
import json
import subprocess
import sys

import numpy as np
import pytest

from tissue_contract.grid import COLS, NUM_VERTICES, PINNED_ROW, REFERENCE, ROWS
from tissue_contract.target import Target
from tissue_model.exposure import exposure, exposure_batch
from tissue_model.physics import NOMINAL_RELAXATION, pull, pull_batch
from tissue_model.scenarios import get_scenario, make_episode
from tissue_planner.objectives import (OBJECTIVES, REGISTRY, Objective, get_objective,
                                       objective_names, register_objective)
from tissue_planner.planner import NOOP_VERTEX, PROPOSALS, Planner, PlannerConfig
from tissue_planner.scoring import NOOP, Choice, Scoring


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


# --- objectives: the registry -------------------------------------------------------------------

def test_the_registry_lists_mean_and_expected_in_order():
    assert OBJECTIVES == ("mean", "expected") == objective_names()[:2]
    assert list(REGISTRY)[:2] == ["mean", "expected"]
    assert all(REGISTRY[name].name == name and get_objective(name) is REGISTRY[name]
               for name in OBJECTIVES)
    for name in OBJECTIVES:
        assert Planner(PAPER.target, PlannerConfig(objective=name)).config.objective == name


@pytest.mark.graph  # starts interpreters (tests/conftest.py, tiers)
def test_the_config_imports_no_objective_and_the_scoring_not_the_registry():
    """The imports run one way: objectives -> scoring -> config (a fresh interpreter each; in
    the fast tier test_study_params.py's cycle check fails if config imports the registry)."""
    def loaded(module: str) -> set[str]:
        code = (f"import json, sys, {module}; "
                "print(json.dumps(sorted(m for m in sys.modules if m.startswith('tissue_planner'))))")
        return set(json.loads(subprocess.run([sys.executable, "-c", code], capture_output=True,
                                              text=True, check=True).stdout))

    config = loaded("tissue_planner.config")
    assert "tissue_planner.config" in config
    assert not config & {"tissue_planner.objectives", "tissue_planner.scoring"}
    scoring = loaded("tissue_planner.scoring")
    assert "tissue_planner.config" in scoring and "tissue_planner.objectives" not in scoring


def test_an_unknown_objective_is_a_clear_error():
    # A config is data; the planner made of it refuses an objective the registry lacks.
    config = PlannerConfig(objective="nope")
    with pytest.raises(ValueError, match=r"unknown objective 'nope'; known: mean, expected"):
        Planner(PAPER.target, config)
    with pytest.raises(ValueError, match=r"unknown objective 'nope'; known: mean, expected"):
        get_objective("nope")
    with pytest.raises(ValueError, match="already registered"):
        register_objective(Objective("mean", REGISTRY["expected"].score))
    with pytest.raises(TypeError):
        register_objective(lambda scoring: NOOP)
    with pytest.raises(ValueError):
        register_objective(Objective("", REGISTRY["mean"].score))
    # A registered objective that is gone by the time of the plan: the same error.
    register_objective(Objective("gone", REGISTRY["mean"].score))
    planner = Planner(PAPER.target, PlannerConfig(objective="gone"))
    del REGISTRY["gone"]
    with pytest.raises(ValueError, match="unknown objective 'gone'; known: mean, expected"):
        planner.plan(improvable_states(PAPER, 1)[0])


@pytest.fixture
def least_exposure():
    """A custom objective, registered for one test: the candidate with the lowest predicted
    exposure on the mean (what no built-in would choose)."""

    def score(scoring: Scoring) -> Choice:
        return Choice(int(np.argmin(scoring.predict().predicted)))

    objective = register_objective(Objective("least_exposure", score, "the worst candidate"))
    yield objective
    del REGISTRY[objective.name]


def test_a_registered_objective_is_chosen_by_name_and_scores_the_candidates(least_exposure):
    assert "least_exposure" in objective_names() and "least_exposure" not in OBJECTIVES
    custom = Planner(PAPER.target, PlannerConfig(objective="least_exposure"))
    mean = Planner(PAPER.target, PlannerConfig(objective="mean"))
    for state in improvable_states(PAPER, 3):
        plan = custom.plan(state)
        grasp, disp = custom.candidates(state)
        predicted = custom.predict(state, grasp, disp)
        worst = int(np.argmin(predicted))
        assert plan.objective_used == "least_exposure" and plan.note is None
        assert plan.grasp_vertex == grasp[worst]
        np.testing.assert_array_equal(plan.release_point, plan.grasp_point + disp[worst])
        assert plan.predicted_exposure == predicted.min() < mean.plan(state).predicted_exposure
        assert plan.current_exposure == exposure(state, PAPER.target)
    # Without it registered, a planner of it is refused (the fixture removes it afterwards).
    del REGISTRY["least_exposure"]
    try:
        with pytest.raises(ValueError, match="unknown objective 'least_exposure'"):
            Planner(PAPER.target, PlannerConfig(objective="least_exposure"))
    finally:
        register_objective(least_exposure)


def test_an_objective_may_choose_its_own_displacement_or_the_noop():
    state = improvable_states(PAPER, 1)[0]
    step = np.array([0.0, 0.125])

    def score(scoring: Scoring) -> Choice:
        return Choice(3, displacement=step, predicted_exposure=0.5, miss_probability=0.25,
                      expected_gain=0.125, objective_used="mine", note="a note")

    for objective, check in ((Objective("own_step", score), True),
                             (Objective("never", lambda scoring: NOOP), False)):
        register_objective(objective)
        try:
            plan = Planner(PAPER.target, PlannerConfig(objective=objective.name)).plan(state)
        finally:
            del REGISTRY[objective.name]
        assert plan.current_exposure == exposure(state, PAPER.target)
        if check:
            grasp, _ = Planner(PAPER.target).candidates(state)
            assert plan.grasp_vertex == grasp[3] and not plan.is_noop
            np.testing.assert_array_equal(plan.displacement, step)
            assert (plan.predicted_exposure, plan.miss_probability, plan.expected_gain) == (
                0.5, 0.25, 0.125)
            assert (plan.objective_used, plan.note) == ("mine", "a note")
        else:
            assert plan.is_noop and plan.grasp_vertex == NOOP_VERTEX
            assert plan.predicted_exposure == plan.current_exposure
            assert plan.objective_used == "never" and plan.note is None


def test_an_objective_plugin_registers_through_its_entry_point(tmp_path, monkeypatch):
    """A package of its own names its objective in the entry-point group
    tissue_planner.objectives; the planner finds it by name, and one that does not load is left
    out with a warning."""
    from tissue_planner import objectives, scoring

    (tmp_path / "my_objectives").mkdir()
    (tmp_path / "my_objectives" / "__init__.py").write_text(
        "import numpy as np\n"
        "from tissue_planner.objectives import Objective\n"
        "from tissue_planner.scoring import Choice\n"
        "FIRST = Objective('first_candidate', lambda scoring: Choice(0), 'candidate 0')\n")
    # A plugin written against the earlier layout imports the scoring's names from objectives.
    assert (objectives.Choice, objectives.NOOP, objectives.Scoring) == (
        scoring.Choice, scoring.NOOP, scoring.Scoring)
    dist = tmp_path / "my_objectives-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: my_objectives\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text(
        f"[{objectives.PLUGIN_GROUP}]\nfirst_candidate = my_objectives:FIRST\n"
        "missing = my_objectives:NOT_THERE\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    objectives._load_plugins.cache_clear()
    try:
        with pytest.warns(RuntimeWarning, match="entry point missing = my_objectives:NOT_THERE"):
            names = objective_names()
        assert names[:2] == ("mean", "expected") and "first_candidate" in names
        assert "missing" not in names and "AttributeError" in objectives.broken_objectives()["missing"]
        state = improvable_states(PAPER, 1)[0]
        planner = Planner(PAPER.target, PlannerConfig(objective="first_candidate"))
        grasp, _ = planner.candidates(state)
        assert planner.plan(state).grasp_vertex == grasp[0]
    finally:
        REGISTRY.pop("first_candidate", None)
        objectives._BROKEN.clear()
        objectives._load_plugins.cache_clear()
        sys.modules.pop("my_objectives", None)
