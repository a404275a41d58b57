"""The estimator as a recursive filter (issue 22): frames of a static sheet add up, an executed
pull is matched to the frame it answered and pushes that belief through, a reset returns to the
scenario prior; stale frames and unplaceable pulls are refused saying why. In process."""
from __future__ import annotations

import numpy as np
import pytest

from tissue_estimator.fusion import LATE_RESET_FRAMES, BeliefFilter
from tissue_estimator.registry import make_estimator
from tissue_model.observation import observe
from tissue_model.scenarios import get_scenario, make_episode, observation_rng
from tissue_planner.planner import Planner
from tissue_sim.world import SheetWorld


def rmse(estimate: np.ndarray, truth: np.ndarray) -> float:
    return float(np.sqrt(((estimate - truth) ** 2).sum(-1).mean()))


@pytest.fixture(scope="module")
def estimator():
    return make_estimator("residual_mlp", "beyond_edge")  # the node's default method


def frames(world: SheetWorld, count: int, start: int = 0) -> list:
    return [world.frame(k) for k in range(start, start + count)]


def test_thirty_frames_of_a_static_sheet_halve_the_error_at_least(estimator):
    ratios = []
    for episode in range(8):
        world = SheetWorld(get_scenario("beyond_edge"), seed=4, first_episode=episode)
        world.reset()
        belief = BeliefFilter(estimator)
        errors = [rmse(belief.on_observation(k + 1, step.observation).mesh, step.state)
                  for k, step in enumerate(frames(world, 30))]
        assert belief.frames == 30 and belief.fused_last
        ratios.append(errors[-1] / errors[0])
    assert max(ratios) <= 0.5, ratios


def test_one_frame_per_step_is_the_fusion_across_pulls_it_always_was(estimator):
    """Lockstep with one frame: the first frame on the scenario prior, the next on the first
    posterior pushed through the pull (what the estimator did before frames)."""
    world = SheetWorld(get_scenario("beyond_edge"), seed=2, pulls_per_episode=1)
    step = world.reset()
    belief = BeliefFilter(estimator)
    belief.reset(1)
    first = belief.on_observation(2, step.observation)
    np.testing.assert_array_equal(first.mesh, estimator.estimate_full(step.observation).mesh)
    plan = Planner(get_scenario("beyond_edge").target).plan(first.mesh)
    after = world.apply_pull(plan.grasp_point, plan.release_point)
    assert belief.on_pull(2, plan.grasp_point, plan.release_point) is None
    fused = belief.on_observation(3, after.observation)
    prior = estimator.propagate(first.belief, plan.grasp_point, plan.release_point)
    np.testing.assert_array_equal(
        fused.mesh, estimator.estimate_full(after.observation, None, prior).mesh)
    assert belief.fused_last and belief.frames == 1


def test_a_pull_is_matched_to_its_frame_though_frames_came_meanwhile(estimator):
    """A real arm: frames keep coming while it pulls. The belief of the frame the plan was made
    on is pushed through the pull; the frames after it are not re-applied; the frames of the
    new state then add up."""
    scenario = get_scenario("beyond_edge")
    ratios = []
    for episode in range(6):
        world = SheetWorld(scenario, seed=7, first_episode=episode)
        world.reset()
        belief = BeliefFilter(estimator)
        stamp = 0
        for step in frames(world, 10):
            stamp += 1
            planned_on = belief.on_observation(stamp, step.observation)
        plan_stamp = stamp
        plan = Planner(scenario.target).plan(planned_on.mesh)
        for step in frames(world, 20, start=10):  # the arm moves; the camera goes on
            stamp += 1
            belief.on_observation(stamp, step.observation)
        world.apply_pull(plan.grasp_point, plan.release_point)
        assert belief.on_pull(plan_stamp, plan.grasp_point, plan.release_point) is None
        assert belief.frames == 0
        errors = []
        for step in frames(world, 30):
            stamp += 1
            errors.append(rmse(belief.on_observation(stamp, step.observation).mesh, step.state))
        ratios.append(errors[29] / errors[0])
    assert max(ratios) <= 0.8, ratios


def test_a_reset_returns_to_a_fresh_estimators_estimate(estimator):
    world = SheetWorld(get_scenario("beyond_edge"), seed=5)
    world.reset()
    belief = BeliefFilter(estimator)
    for k, step in enumerate(frames(world, 5)):
        belief.on_observation(k + 1, step.observation)
    belief.reset(10)
    assert belief.stale(9) is not None  # a frame of the old tissue still in flight
    world.reset()
    step = world.frame(0)
    first = belief.on_observation(11, step.observation)
    np.testing.assert_array_equal(first.mesh, BeliefFilter(estimator).on_observation(
        1, step.observation).mesh)
    assert belief.frames == 1 and not belief.fused_last


def test_stale_frames_and_pulls_that_cannot_be_placed_are_refused_saying_why(estimator):
    state = make_episode(get_scenario("paper"), 0, 0).state
    belief = BeliefFilter(estimator, history=3)
    for stamp in (10, 20, 30, 40, 50):
        belief.on_observation(stamp, observe(state, observation_rng(0, 0, 0, stamp)))
    assert "not newer than the newest taken, 50" in belief.stale(45)
    assert "not newer" in belief.stale(50) and belief.dropped == 2
    assert belief.stale(51) is None
    grasp, release = np.array([0.5, 0.9]), np.array([0.5, 1.0])
    # Older than the three frames held: the belief returns to the prior, said.
    reason = belief.on_pull(20, grasp, release)
    assert "answers no estimate this filter holds (held: 30..50)" in reason
    assert "scenario prior" in reason and belief.frames == 0
    belief.on_observation(60, observe(state, observation_rng(0, 0, 0, 60)))
    assert not belief.fused_last
    assert belief.on_pull(60, grasp, release) is None
    assert "taken already" in belief.on_pull(60, grasp, release)


def test_process_noise_widens_the_belief_with_wall_time(estimator):
    state = make_episode(get_scenario("paper"), 0, 1).state
    observation = observe(state, observation_rng(0, 1, 0))
    spread = {}
    for q in (0.0, 1e-4):
        belief = BeliefFilter(estimator, process_noise=q)
        belief.on_observation(1, observation, now=0.0)
        spread[q] = belief.on_observation(2, observation, now=10.0).covariance.sum()
    assert spread[1e-4] > spread[0.0]
    with pytest.raises(ValueError, match="process_noise must be >= 0"):
        BeliefFilter(estimator, process_noise=-1.0)


def test_without_fusion_every_frame_stands_alone(estimator):
    world = SheetWorld(get_scenario("paper"), seed=1)
    world.reset()
    belief = BeliefFilter(estimator, fuse=False)
    for k, step in enumerate(frames(world, 3)):
        got = belief.on_observation(k + 1, step.observation).mesh
        np.testing.assert_array_equal(got, estimator.estimate_full(step.observation).mesh)
    assert not belief.fused_last and belief.frames == 0


def test_frame_zero_draws_what_a_single_frame_always_drew():
    world = SheetWorld(get_scenario("paper"), seed=3)
    step = world.reset()
    again = world.frame(0)
    np.testing.assert_array_equal(step.observation.points, again.observation.points)
    other = world.frame(1)
    assert not np.array_equal(other.observation.indices, step.observation.indices)
    np.testing.assert_array_equal(other.state, step.state)
    # frame 0's stream is the one a step had before frames
    np.testing.assert_array_equal(
        observation_rng(3, step.episode, 0, 0).random(4),
        observation_rng(3, step.episode, 0).random(4))


def _belief_arrays(estimate) -> tuple[np.ndarray, ...]:
    belief = estimate.belief
    return estimate.mesh, belief.posterior_mean(), belief.z_cov, belief.noise


def test_a_reset_that_comes_after_the_new_tissues_frames_gives_the_in_order_beliefs(estimator):
    """The reset and the first frame come on two topics (the CI's warm-up saw the frame first):
    the frames are re-derived from the prior, so the pull planned on one is placed, and the
    beliefs are those of the reset taken first."""
    world = SheetWorld(get_scenario("beyond_edge"), seed=6, pulls_per_episode=1)
    old, new = world.reset(), world.reset()
    new_frames = [new, world.frame(1)]

    def run(reset_first: bool) -> tuple[BeliefFilter, list[int], list]:
        belief = BeliefFilter(estimator)
        belief.reset(1)
        belief.on_observation(2, old.observation)
        late = [] if not reset_first else belief.reset(10)
        for stamp, step in zip((11, 12), new_frames):
            belief.on_observation(stamp, step.observation, now=float(stamp))
        if not reset_first:
            late = belief.reset(10)
        return belief, late, [belief.on_observation(13, new.observation, now=13.0)]

    in_order, no_late, [after_in_order] = run(True)
    late_reset, late, [after_late] = run(False)
    assert no_late == [] and late == [11, 12]
    for got, want in zip(_belief_arrays(after_late), _belief_arrays(after_in_order)):
        np.testing.assert_array_equal(got, want)
    assert late_reset.frames == in_order.frames == 3
    grasp, release = np.array([0.5, 0.9]), np.array([0.5, 1.0])
    assert late_reset.on_pull(12, grasp, release) is None
    assert late_reset.stale(10) is not None  # still the floor: the old tissue's frames drop


def test_a_replay_into_a_running_filter_still_starts_over(estimator):
    """A replayed bag's reset is older than the frames held: with more of them than a late
    reset can be overtaken by, or with a replayed frame older than them next, the stamps
    start over and the replay's first frame is estimated from the prior."""
    state = make_episode(get_scenario("paper"), 0, 0).state
    fresh = observe(state, observation_rng(0, 0, 0, 5))
    want = BeliefFilter(estimator).on_observation(1, fresh)
    for live_frames in (2, LATE_RESET_FRAMES + 3):
        belief = BeliefFilter(estimator)
        for stamp in range(100, 100 + live_frames):
            belief.on_observation(stamp, observe(state, observation_rng(0, 0, 0, stamp)))
        late = belief.reset(3)
        assert late == (list(range(100, 102)) if live_frames == 2 else [])
        assert belief.stale(4) is None
        first = belief.on_observation(4, fresh)
        assert not belief.fused_last and belief.frames == 1
        np.testing.assert_array_equal(first.mesh, want.mesh)
    # A reset not newer than the last one starts over too (the Gymnasium env's stamps do).
    belief = BeliefFilter(estimator)
    belief.reset(1)
    belief.on_observation(2, observe(state, observation_rng(0, 0, 0, 2)))
    assert belief.reset(1) == []
    first = belief.on_observation(2, fresh)
    assert not belief.fused_last and belief.frames == 1
    np.testing.assert_array_equal(first.mesh, want.mesh)
