"""The planner's fast scoring (``PlannerConfig.fast_scoring``, ``tissue_planner.fast``): its
kernels equal the numpy path and the reference bit for bit, and its plans equal the reference
planner's on 800 benchmark states at three budgets.

The reference plans of the 800 states are a saved fixture (planning them takes ~2 min at the
largest budget); a sample of them is re-planned by the reference here, so the fixture cannot go
stale unnoticed. Regenerate it with
``PYTHONPATH=tests .venv/bin/python tests/planner/test_planner_fast.py --write``.
"""
from __future__ import annotations

import dataclasses
import hashlib
import multiprocessing
import sys
from concurrent.futures import ProcessPoolExecutor

# The kernels pinned before numpy loads (tissue_contract.runtime.blas), in script mode too.
import tissue_contract  # noqa: F401

import numpy as np
import pytest

from tissue_contract.runtime import blas
from tissue_contract.grid import COLS, NUM_VERTICES, ROWS
from tissue_estimator.registry import make_estimator
from tissue_model.exposure import Raster, exposure_batch_pixelwise, exposure_batch_planar
from tissue_model.observation import observe
from tissue_model.physics import NOMINAL_RELAXATION, LinearPulls, patch_responses, pull
from tissue_model.scenarios import SCENARIOS, get_scenario, make_episode, observation_rng
from tissue_planner import fast, fast_pulls
from tissue_planner.planner import Plan, Planner, PlannerConfig, paper_budget, warm_up_kernels
from tissue_planner.uncertainty import NEAREST_WINDOW, window_indices

from conftest import REPO
from fixtures.adversarial_states import adversarial_states

pytestmark = pytest.mark.skipif(not fast.AVAILABLE, reason="numba is not installed")

FIXTURE = REPO / "tests" / "fixtures" / "planner_fast_reference.npz"
EPISODES = 200
"""Per scenario; two states each (first- and second-step estimates): 800 states."""
REFERENCE_SCORING = paper_budget(PlannerConfig(fast_scoring=False))
"""The paper's budget (200 x 16 x 16) with the numpy reference scoring."""
BUDGETS = {"200x16x16": REFERENCE_SCORING,
           "1000x32x32": dataclasses.replace(REFERENCE_SCORING, num_candidates=1000,
                                             num_samples=32, top_k=32),
           "1000x64x64": dataclasses.replace(REFERENCE_SCORING, num_candidates=1000,
                                             num_samples=64, top_k=64)}
"""The three budgets (candidates x samples x top_k) the fast plans are checked at, as the
reference scores them: the paper's, the planner's default (tested equal to PlannerConfig's
below), and twice its samples."""
PAPER_KEY = "200x16x16"
"""The fixture's plans at the paper's budget: the second-step states follow them."""
LIVE_EVERY = 40
"""Every LIVE_EVERY-th state is re-planned by the reference here (20 of 800 per budget)."""


# --- the kernels ----------------------------------------------------------------------------

def test_kernel_exposure_equals_the_numpy_path_and_the_reference_exactly():
    rng = np.random.default_rng(6)
    for name, scenario in SCENARIOS.items():
        t = scenario.target
        batch = adversarial_states(scenario, rng)
        planar = np.ascontiguousarray(np.moveaxis(batch, -1, 1))
        for raster in (Raster(), Raster(40, 40), Raster(64, 17), Raster(7, 3)):
            reference = exposure_batch_pixelwise(batch, t, raster)
            np.testing.assert_array_equal(fast.exposures(planar, t, raster), reference,
                                          err_msg=f"{name} {raster}")
            np.testing.assert_array_equal(exposure_batch_planar(planar, t, raster), reference)
        # beyond 64 rows: the numpy reference
        np.testing.assert_array_equal(fast.exposures(planar[:20], t, Raster(30, 70)),
                                      exposure_batch_pixelwise(batch[:20], t, Raster(30, 70)))


def test_kernel_exposure_of_states_from_parts_equals_the_made_states():
    rng = np.random.default_rng(7)
    response = patch_responses(NOMINAL_RELAXATION)
    for name, scenario in SCENARIOS.items():
        batch = np.ascontiguousarray(np.moveaxis(adversarial_states(scenario, rng), -1, 1))
        n = 3 * batch.shape[0]
        index = rng.integers(0, batch.shape[0], n)
        which = rng.integers(-1, NUM_VERTICES, n)  # -1: the base as it is
        disp = rng.uniform(-0.25, 0.25, (n, 2)).astype(np.float32)
        made = batch[index].copy()
        moved = which >= 0
        made[moved] = made[moved] + response[which[moved]][:, None] * disp[moved][:, :, None, None]
        got = fast.exposures(batch, scenario.target, Raster(), index, response, which, disp)
        np.testing.assert_array_equal(got, exposure_batch_planar(made, scenario.target), err_msg=name)
        # and LinearPulls' parts are its states
        ep = make_episode(scenario, 0, 3)
        grasp = rng.integers(0, NUM_VERTICES, 64)
        grasp[::4] = grasp[0]
        pulls = LinearPulls(ep.state, grasp, NOMINAL_RELAXATION)
        bases, which_base, responses = pulls.parts()
        assert not bases.flags.writeable and not which_base.flags.writeable
        np.testing.assert_array_equal(
            fast.exposures(bases, scenario.target, Raster(), which_base, responses, grasp,
                           disp[:64]),
            exposure_batch_planar(pulls.states(disp[:64], planar=True), scenario.target))


def test_nearest_patches_equal_the_numpy_search():
    rng = np.random.default_rng(8)
    ep = make_episode(get_scenario("beyond_edge"), 0, 2)
    sampled = (np.moveaxis(ep.state, -1, 0)[None]
               + rng.normal(0, 0.03, (40, 2, ROWS, COLS))).astype(np.float32)
    sampled[:5] = np.moveaxis(ep.state, -1, 0)[:, ::-1]  # rows reversed: folds and ties
    grasp = rng.integers(0, NUM_VERTICES, 50)
    win = window_indices(grasp, NEAREST_WINDOW)
    point = ep.state.reshape(NUM_VERTICES, 2)[grasp]
    flat = sampled.reshape(40, 2, NUM_VERTICES)
    pos = flat[:, :, win]
    d2 = (pos[:, 0] - point[:, 0, None]) ** 2 + (pos[:, 1] - point[:, 1, None]) ** 2
    expected = np.take_along_axis(win, d2.argmin(-1).T, axis=1)
    np.testing.assert_array_equal(fast_pulls.nearest_patches(flat, point, win), expected)


# --- whole plans ----------------------------------------------------------------------------

def _choice(plan: Plan) -> list[float]:
    nan = float("nan")
    return [plan.grasp_vertex, *map(float, plan.grasp_point), *map(float, plan.release_point),
            plan.predicted_exposure, plan.current_exposure,
            nan if plan.expected_gain is None else plan.expected_gain,
            nan if plan.miss_probability is None else plan.miss_probability]


def benchmark_states(first_step_plans: np.ndarray | None = None) -> tuple[list, str]:
    """The 800 states: first- and second-step ``gaussian`` estimates (8 modes) of episodes
    0..199 of both scenarios, the second after the paper-budget planner's pull (from
    ``first_step_plans`` when given: the fixture's paper-budget plans of the 800 states, so no plan
    is needed here), as bench/bench_plan_speed.py; and a digest of them."""
    out, digest, j = [], hashlib.blake2b(digest_size=16), 0
    for scenario in ("paper", "beyond_edge"):
        sc = get_scenario(scenario)
        est = make_estimator("gaussian", scenario, posterior_modes=8)
        planner = Planner(sc.target, REFERENCE_SCORING)
        for k in range(EPISODES):
            episode = make_episode(sc, 0, k)
            first = est.estimate_full(observe(episode.state, observation_rng(0, k, 0)))
            if first_step_plans is None:
                c = _choice(planner.plan(first.mesh, first.covariance, first.modes))
            else:
                c = list(first_step_plans[j])
            vertex, grasp, release = int(c[0]), np.array(c[1:3]), np.array(c[3:5])
            state = (episode.state if np.array_equal(grasp, release)
                     else pull(episode.state, vertex, release - grasp, episode.relaxation))
            second = est.estimate_full(observe(state, observation_rng(0, k, 1)))
            for e in (first, second):
                out.append((scenario, e.mesh, e.covariance, e.modes))
                for a in (e.mesh, e.covariance, e.modes):
                    digest.update(np.ascontiguousarray(a).tobytes())
            j += 2
    return out, digest.hexdigest()


def _plans(states: list, config: PlannerConfig, pick=slice(None)) -> np.ndarray:
    planners = {s: Planner(get_scenario(s).target, config) for s in ("paper", "beyond_edge")}
    return np.array([_choice(planners[s].plan(m, c, md)) for s, m, c, md in states[pick]])


_FORKED: tuple[list, PlannerConfig] | None = None
"""The states and config ``_plans_forked`` plans, for its forked processes (not pickled)."""


def _plans_of_share(share: int) -> np.ndarray:
    assert _FORKED is not None
    states, config = _FORKED
    return _plans(states, config, slice(share, None, 2))


def _plans_forked(states: list, config: PlannerConfig) -> np.ndarray:
    """``_plans`` of every state, half in each of two forked processes where fork is available
    (a plan is a function of its state alone, so the split changes no plan; a second core
    halves the wait)."""
    global _FORKED
    if "fork" not in multiprocessing.get_all_start_methods():
        return _plans(states, config)
    _FORKED = (states, config)
    try:
        with ProcessPoolExecutor(2, mp_context=multiprocessing.get_context("fork")) as pool:
            even, odd = pool.map(_plans_of_share, (0, 1))
    finally:
        _FORKED = None
    out = np.empty((len(states), *even.shape[1:]), dtype=even.dtype)
    out[0::2], out[1::2] = even, odd
    return out


def _fast(config: PlannerConfig) -> PlannerConfig:
    return dataclasses.replace(config, fast_scoring=True)


@pytest.fixture(scope="module")
def reference():
    if not FIXTURE.exists():
        pytest.fail(f"{FIXTURE} is missing: PYTHONPATH=tests .venv/bin/python "
                    "tests/planner/test_planner_fast.py --write")
    saved = np.load(FIXTURE)
    states, digest = benchmark_states(saved[PAPER_KEY])
    if digest != str(saved["digest"]):
        # The estimates differ from the fixture's: the kernels are not the pinned ones here
        # (tissue_contract.runtime.blas), so the saved plans are not this machine's.
        pytest.skip(f"benchmark states differ from the fixture's ({blas.state().summary()})")
    return states, saved


@pytest.mark.parametrize("budget", list(BUDGETS))
def test_fast_plans_equal_the_reference_on_800_states(reference, budget):
    states, saved = reference
    config = BUDGETS[budget]
    assert len(states) == 4 * EPISODES == saved[budget].shape[0]
    live = slice(0, None, LIVE_EVERY)
    # the fixture is the reference's (a sample re-planned now), and the fast plans are it
    np.testing.assert_array_equal(_plans(states, config, live), saved[budget][live])
    np.testing.assert_array_equal(_plans_forked(states, _fast(config)), saved[budget],
                                  err_msg=budget)


@pytest.mark.parametrize("changes", [
    {"grasp_nearest": False, "refine": False},
    {"max_miss_probability": 0.1, "risk_aversion": 0.5, "num_candidates": 400},
    {"objective": "mean", "max_miss_probability": 0.2},
    {"proposal": "uniform", "displacements_per_grasp": 1, "top_k": 24, "num_samples": 12},
])
def test_fast_plans_equal_the_reference_in_other_configurations(changes):
    states, _ = benchmark_states_sample()
    config = dataclasses.replace(REFERENCE_SCORING, **changes)
    np.testing.assert_array_equal(_plans(states, _fast(config)), _plans(states, config))


def benchmark_states_sample() -> tuple[list, str]:
    """40 of the states, without the fixture: first-step estimates of 20 episodes each."""
    out = []
    for scenario in ("paper", "beyond_edge"):
        sc = get_scenario(scenario)
        est = make_estimator("gaussian", scenario, posterior_modes=8)
        for k in range(0, 200, 10):
            e = est.estimate_full(observe(make_episode(sc, 0, k).state, observation_rng(0, k, 0)))
            out.append((scenario, e.mesh, e.covariance, e.modes))
    return out, ""


def test_plans_without_modes_and_non_finite_inputs():
    sc = get_scenario("beyond_edge")
    states, _ = benchmark_states_sample()
    _, mesh, cov, modes = states[3]
    ref, quick = Planner(sc.target, REFERENCE_SCORING), Planner(sc.target, _fast(REFERENCE_SCORING))
    np.testing.assert_equal(_choice(quick.plan(mesh)), _choice(ref.plan(mesh)))
    np.testing.assert_equal(_choice(quick.plan(mesh, cov)), _choice(ref.plan(mesh, cov)))
    grasp, disp = ref.candidates(mesh)
    np.testing.assert_array_equal(quick.predict(mesh, grasp, disp), ref.predict(mesh, grasp, disp))
    bad = modes.copy()
    bad[0, 3, 4, 0] = np.nan  # outside the kernels' domain: the numpy path, the same result
    np.testing.assert_equal(_choice(quick.plan(mesh, cov, bad)), _choice(ref.plan(mesh, cov, bad)))


def test_fast_scoring_is_the_default_the_node_declares_it_and_warms_it_up():
    assert PlannerConfig().fast_scoring is True
    assert dataclasses.replace(BUDGETS["1000x32x32"], fast_scoring=True) == PlannerConfig()
    assert warm_up_kernels(REFERENCE_SCORING) == 0.0
    assert warm_up_kernels(PlannerConfig()) > 0.0
    source = (REPO / "src" / "tissue_planner" / "tissue_planner"
              / "planner_node.py").read_text()
    assert '"fast_scoring", defaults.fast_scoring' in source


def write_fixture() -> None:
    """Plan the 800 states with the reference planner at every budget and save the choices."""
    import time

    start = time.perf_counter()
    states, digest = benchmark_states()
    arrays: dict[str, np.ndarray] = {"digest": np.array(digest)}
    for budget, config in BUDGETS.items():
        arrays[budget] = _plans(states, config)
        print(f"{budget}: {arrays[budget].shape[0]} plans, {time.perf_counter() - start:.0f} s",
              flush=True)
    FIXTURE.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(FIXTURE, **arrays)
    print(f"wrote {FIXTURE} ({FIXTURE.stat().st_size} bytes; kernels {blas.state().summary()})")
    if not blas.state().pinned:
        raise SystemExit("the kernels were not pinned: the fixture is not the tests' reference")


if __name__ == "__main__":
    if sys.argv[1:] != ["--write"]:
        raise SystemExit("usage: PYTHONPATH=tests .venv/bin/python "
                         "tests/planner/test_planner_fast.py --write")
    from threadpoolctl import threadpool_limits

    with threadpool_limits(1):
        write_fixture()
