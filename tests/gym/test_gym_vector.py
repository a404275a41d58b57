"""The native vector environment (tissue_gym.vector.SheetVectorEnv) equals Gymnasium's own
vectorisation of N SheetEnv (SyncVectorEnv, SAME_STEP autoreset), bit for bit: observations,
rewards, terminations and infos (final_obs and final_info included), over episodes with pulls
that move the sheet, missed grasps, zero pulls and over-long pulls; plus its batched parts
against their single-state references, make_vec's route to it, and bad input."""
from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.error import InvalidAction, ResetNeeded
from gymnasium.vector import AutoresetMode, SyncVectorEnv

import tissue_gym
from tissue_gym import batch
from tissue_gym.env import SheetEnv
from tissue_gym.render import render_sheet, render_sheets, sheet_masks, sheet_masks_reference
from tissue_gym.vector import SheetVectorEnv
from tissue_model.exposure import exposure_batch_pixelwise
from tissue_model.physics import pull
from tissue_model.scenarios import get_scenario, make_episode

N = 6


def _actions(rng: np.random.Generator, states: np.ndarray) -> np.ndarray:
    """Per sub-environment: mostly grasps near a true vertex, some off the sheet, some zero
    displacement, some longer than the maximum (shortened)."""
    n = states.shape[0]
    vertex = rng.integers(300, 900, size=n)
    grasp = states.reshape(n, -1, 2)[np.arange(n), vertex] + rng.uniform(-0.02, 0.02, (n, 2))
    kind = rng.integers(0, 6, size=n)
    grasp[kind == 0] = rng.uniform([-0.25, 1.3], [1.25, 1.5], ((kind == 0).sum(), 2))  # off
    disp = rng.uniform(-0.3, 0.3, (n, 2))
    disp[kind == 1] = 0.0
    disp[kind == 2] = 0.3 * np.sign(disp[kind == 2])  # diagonal: longer than 0.3, shortened
    actions = np.concatenate([grasp, disp], axis=1)
    low, high = np.array([-0.25, -0.25, -0.3, -0.3]), np.array([1.25, 1.5, 0.3, 0.3])
    return np.clip(actions, low, high)


def _assert_same(a, b, where=""):
    if isinstance(a, tuple):
        assert len(a) == len(b), where
        for k, (x, y) in enumerate(zip(a, b)):
            _assert_same(x, y, f"{where}[{k}]")
    elif isinstance(a, dict):
        assert set(a) == set(b), where
        for key in a:
            _assert_same(a[key], b[key], f"{where}.{key}")
    elif isinstance(a, np.ndarray) and a.dtype == object:
        assert a.shape == b.shape, where
        for x, y in zip(a, b):
            assert (x is None) == (y is None), where
            if x is not None:
                _assert_same(x, y, where)
    else:
        a, b = np.asarray(a), np.asarray(b)
        assert a.shape == b.shape and a.dtype == b.dtype, (where, a.dtype, b.dtype)
        np.testing.assert_array_equal(a, b, err_msg=where)


@pytest.mark.parametrize("observation,steps,scenario,extra", [
    ("state", 1, "paper", {}),
    ("state", 3, "beyond_edge", {}),
    ("points", 2, "paper", {"num_observed": 25, "blind_probability": 0.3, "outlier_share": 0.1,
                            "frames_per_step": 2}),
    ("image", 2, "beyond_edge", {"image_size": 48}),
])
def test_vector_env_equals_n_sheet_envs(observation, steps, scenario, extra):
    kwargs = dict(scenario=scenario, observation=observation, steps=steps, **extra)
    native = SheetVectorEnv(N, **kwargs)
    reference = SyncVectorEnv([lambda: SheetEnv(**kwargs) for _ in range(N)],
                              autoreset_mode=AutoresetMode.SAME_STEP)
    rng = np.random.default_rng(3)
    for reset in ({"seed": 11}, {"options": {"episode": 40, "seed": 2}}):
        _assert_same(native.reset(**reset), reference.reset(**reset), f"reset {reset}")
        ended = 0
        for t in range(2 * steps + 1):
            states = np.stack([env.unwrapped.world._state for env in reference.envs])
            actions = _actions(rng, states)
            got, want = native.step(actions), reference.step(actions)
            for name, a, b in zip(("obs", "reward", "terminated", "truncated", "info"), got, want):
                _assert_same(a, b, f"step {t} {name}")
            ended += int(got[2].sum())
        assert ended >= N  # autoreset ran
        assert (got[4]["missed_grasps"] >= 0).all()
    firsts = np.arange(100, 100 + N)  # one study episode per sub-environment
    obs, info = native.reset(options={"episode": firsts, "seed": 2})
    for i, e in enumerate(firsts):
        one, one_info = reference.envs[i].reset(options={"episode": int(e), "seed": 2})
        _assert_same(obs[i] if not isinstance(obs, dict) else {k: v[i] for k, v in obs.items()},
                     one, f"episode {e}")
        assert info["exposure"][i] == one_info["exposure"]
    native.close()
    reference.close()


def test_the_batched_parts_equal_their_single_state_references():
    scenario = get_scenario("beyond_edge")
    episodes = [make_episode(scenario, 5, e) for e in range(40)]
    drawn = batch.initial_states(scenario, np.full(40, 5), np.arange(40))
    np.testing.assert_array_equal(drawn.states, np.stack([e.state for e in episodes]))
    assert [(float(a), int(s)) for a, s in zip(drawn.alpha, drawn.steps)] == \
        [(e.relaxation.alpha, e.relaxation.steps) for e in episodes]
    rng = np.random.default_rng(0)
    vertices = rng.integers(0, 900, 40)
    disp = rng.uniform(-0.3, 0.3, (40, 2))
    pulled = batch.pull_states(drawn.states, vertices, disp, drawn.alpha, drawn.steps)
    np.testing.assert_array_equal(pulled, np.stack([
        pull(e.state, int(v), d, e.relaxation) for e, v, d in zip(episodes, vertices, disp)]))
    both = np.concatenate([drawn.states, pulled])
    np.testing.assert_array_equal(batch.state_exposures(both, scenario.target),
                                  exposure_batch_pixelwise(both, scenario.target))
    images = render_sheets(both, scenario.target, 84)
    for k in range(0, 80, 13):
        np.testing.assert_array_equal(images[k], render_sheet(both[k], scenario.target, 84))
    assert (images == np.array([40, 200, 80], dtype=np.uint8)).all(-1).any()  # some exposed
    # The compiled splat is its numpy reference, bit for bit, also on stretched, folded and
    # off-view sheets.
    odd = both[:8] * rng.uniform(0.5, 2.5, (8, 1, 1, 1)).astype(np.float32) - 0.3
    for size in (84, 48, 128):
        for states in (both, odd):
            np.testing.assert_array_equal(sheet_masks(states, size),
                                          sheet_masks_reference(states, size))


def test_make_vec_reaches_the_native_vector_env():
    envs = gym.make_vec(tissue_gym.ENV_IDS["paper"], num_envs=4,
                        vectorization_mode="vector_entry_point", observation="state")
    assert isinstance(envs, SheetVectorEnv) and envs.num_envs == 4
    obs, info = envs.reset(seed=0)
    assert obs.shape == (4, 30, 30, 2) and envs.observation_space.contains(obs)
    obs, reward, terminated, truncated, info = envs.step(envs.action_space.sample())
    assert terminated.all() and info["_final_obs"].all() and np.isfinite(reward).all()


def test_bad_input_gets_gymnasium_errors_and_leaves_the_episodes():
    envs = SheetVectorEnv(3, observation="state", steps=2)
    with pytest.raises(ResetNeeded):
        envs.step(np.zeros((3, 4)))
    obs, _ = envs.reset(seed=1)
    good = np.array([[0.5, 0.9, 0.0, 0.1]] * 3)
    for bad in (good[:2], np.where(np.eye(3, 4, dtype=bool), np.nan, good),
                good + [0, 0, 1.0, 0], "pull"):
        with pytest.raises(InvalidAction):
            envs.step(bad)
    np.testing.assert_array_equal(envs._states, obs)
    assert (envs._step == 0).all()
    with pytest.raises(ValueError, match="belief"):
        SheetVectorEnv(2, observation="belief")
    with pytest.raises(ValueError, match="episode"):
        envs.reset(options={"episode": -1})
