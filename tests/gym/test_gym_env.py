"""The Gymnasium environments (tissue_gym): registered ids, Gymnasium's own checker on every
scenario and observation mode, vectorised (sync and async), the spaces' contents, study episodes
by reset option, sensor options, and bad input that gets Gymnasium's errors without touching the
episode."""
from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.error import InvalidAction, ResetNeeded
from gymnasium.utils.env_checker import check_env

import tissue_gym
from tissue_gym.env import OBSERVATIONS, SheetEnv
from tissue_model.exposure import exposure
from tissue_model.scenarios import get_scenario, make_episode

IDS = sorted(tissue_gym.ENV_IDS.values())


@pytest.mark.parametrize("observation", OBSERVATIONS)
@pytest.mark.parametrize("env_id", IDS)
def test_gymnasium_checker_passes(env_id, observation):
    env = gym.make(env_id, observation=observation, steps=2, render_mode="rgb_array")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # its advice on unbounded and unnormalised Boxes
        check_env(env.unwrapped, skip_render_check=False)
    frame = env.unwrapped.render()
    assert frame.dtype == np.uint8 and frame.shape == (256, 256, 3)


def test_make_finds_the_environments_by_module_prefix():
    """Gymnasium 1.x's plugin path: the id's ``module:`` prefix imports the package."""
    env = gym.make("tissue_gym:" + tissue_gym.ENV_IDS["beyond_edge"], observation="state")
    assert env.unwrapped.scenario.name == "beyond_edge"
    assert gym.spec(tissue_gym.ENV_IDS["paper"]).kwargs == {"scenario": "paper"}


@pytest.mark.parametrize("mode", ["sync", "async"])
@pytest.mark.parametrize("observation", ["points", "state", "image"])
def test_make_vec_runs(mode, observation):
    envs = gym.make_vec(tissue_gym.ENV_IDS["paper"], num_envs=2, vectorization_mode=mode,
                        observation=observation, steps=2)
    try:
        obs, info = envs.reset(seed=7)
        done = np.zeros(2, dtype=bool)
        returns = np.zeros(2)
        for _ in range(2):
            obs, reward, terminated, truncated, info = envs.step(envs.action_space.sample())
            returns += reward
            done |= terminated
        assert done.all() and np.isfinite(returns).all()
        assert envs.single_observation_space.contains(
            {k: v[0] for k, v in obs.items()} if isinstance(obs, dict) else obs[0])
    finally:
        envs.close()


def test_belief_vectorised_async():
    envs = gym.make_vec(tissue_gym.ENV_IDS["beyond_edge"], num_envs=2, vectorization_mode="async",
                        observation="belief", estimator="naive")
    try:
        obs, _ = envs.reset(seed=0)
        assert obs["mean"].shape == (2, 30, 30, 2)
        _, _, terminated, _, info = envs.step(envs.action_space.sample())
        assert terminated.all() and "belief_rmse" in info
    finally:
        envs.close()


def test_the_study_episode_and_what_the_agent_sees():
    env = SheetEnv("paper", observation="state", steps=2)
    obs, info = env.reset(options={"episode": 5, "seed": 3})
    truth = make_episode(get_scenario("paper"), 3, 5).state
    assert np.array_equal(obs, truth) and info["episode_index"] == 5 and info["world_seed"] == 3
    assert info["exposure"] == exposure(truth, env.target)
    again, _ = env.reset(options={"episode": 5, "seed": 3})
    assert np.array_equal(again, obs)
    a, _ = env.reset(seed=11)
    b, _ = env.reset(seed=11)
    c, _ = env.reset(seed=12)
    assert np.array_equal(a, b) and not np.array_equal(a, c)


def test_a_pull_moves_the_sheet_and_a_grasp_off_it_misses():
    env = SheetEnv("paper", observation="state", steps=2)
    state, info = env.reset(options={"episode": 0})
    top = state[-1, 15].astype(np.float64)  # a free-edge vertex, pulled away from the target
    state2, reward, terminated, _, info2 = env.step(np.array([*top, 0.0, -0.3]))
    assert not info2["missed_grasp"] and not terminated
    assert not np.array_equal(state2, state)
    assert reward == pytest.approx(info2["exposure"] - info["exposure"])
    state3, reward, terminated, _, info3 = env.step(np.array([1.2, 1.4, 0.0, -0.3]))
    assert info3["missed_grasp"] and info3["missed_grasps"] == 1 and terminated
    assert np.array_equal(state3, state2) and reward == 0.0


def test_sensor_options_reach_the_observation():
    env = SheetEnv("paper", observation="points", num_observed=12, noise_std=0.0)
    obs, info = env.reset(seed=0)
    truth = env.world._state.reshape(-1, 2)
    assert obs["points"].shape == (12, 2) and obs["mask"].all() and info["observed"] == 12
    assert np.allclose(obs["points"], truth[obs["indices"]])
    faulty = SheetEnv("paper", observation="points", outlier_share=0.5, noise_std=0.0)
    obs, _ = faulty.reset(seed=0)
    truth = faulty.world._state.reshape(-1, 2)
    off = np.hypot(*(obs["points"] - truth[obs["indices"]]).T) > 1e-6
    assert off.sum() == 20
    multi = SheetEnv("paper", observation="belief", estimator="gaussian", frames_per_step=3)
    _, info = multi.reset(options={"episode": 0})
    single = SheetEnv("paper", observation="belief", estimator="gaussian")
    _, info1 = single.reset(options={"episode": 0})
    assert multi.tracker.frames == 3 and info["belief_rmse"] < info1["belief_rmse"]


@pytest.mark.parametrize("action", [np.array([0.5, 0.9, 0.0, 0.4]),  # dy beyond the box
                                    np.array([np.nan, 0.9, 0.0, -0.1]),
                                    np.array([0.5, 0.9, -0.1]),
                                    "pull"])
def test_a_bad_action_is_refused_and_the_episode_goes_on(action):
    env = SheetEnv("paper", observation="state", steps=1)
    state, info = env.reset(options={"episode": 2})
    with pytest.raises(InvalidAction):
        env.step(action)
    assert np.array_equal(env.world._state, state)  # untouched
    _, _, terminated, _, after = env.step(np.array([0.5, 0.9, 0.0, -0.1]))
    assert terminated and after["step"] == 1


def test_a_step_after_termination_or_before_reset_needs_a_reset():
    env = SheetEnv("paper", observation="state", steps=1)
    with pytest.raises(ResetNeeded):
        env.step(np.zeros(4))
    env.reset(seed=0)
    env.step(np.array([0.5, 0.9, 0.0, -0.1]))
    final = env.world._state.copy()
    with pytest.raises(ResetNeeded):
        env.step(np.array([0.5, 0.9, 0.0, -0.1]))
    assert np.array_equal(env.world._state, final)
    env.reset(seed=0)  # and a reset starts afresh
    env.step(np.array([0.5, 0.9, 0.0, -0.1]))


def test_a_long_displacement_inside_the_box_is_shortened_to_the_maximum():
    env = SheetEnv("paper", observation="state", steps=1)
    state, _ = env.reset(options={"episode": 0})
    top = state[-1, 15].astype(np.float64)
    _, _, _, _, info = env.step(np.array([*top, -0.3, -0.3]))  # 0.42 long: 0.30 applied
    assert not info["missed_grasp"]


@pytest.mark.parametrize("kwargs, words", [
    ({"observation": "pixels"}, "observation must be one of"),
    ({"steps": 0}, "steps"), ({"frames_per_step": 0}, "frames_per_step"),
    ({"scenario": "lung"}, "unknown scenario"), ({"num_observed": 0}, "num_observed"),
    ({"noise_std": -1.0}, "noise_std"),
    ({"outlier_share": 2.0}, "outlier_share"), ({"render_mode": "human"}, "render_mode"),
    ({"max_displacement": 0.5}, "max_displacement"), ({"image_size": 4}, "image_size"),
])
def test_bad_settings_say_what_is_wrong(kwargs, words):
    with pytest.raises(ValueError, match=words):
        SheetEnv(**({"observation": "state"} | kwargs))


def test_bad_reset_options_say_what_is_wrong():
    env = SheetEnv("paper", observation="state")
    with pytest.raises(ValueError, match="unknown reset option"):
        env.reset(options={"epsiode": 1})
    with pytest.raises(ValueError, match="episode index"):
        env.reset(options={"episode": -1})


@pytest.mark.graph
def test_the_shipped_policy_runs_without_the_training_libraries(tmp_path):
    """numpy and safetensors only: neither stable_baselines3 nor torch is imported."""
    import json
    import subprocess
    import sys
    code = ("import json, sys\n"
            "from tissue_gym.env import SheetEnv\n"
            "from tissue_gym.learned import LearnedPolicy\n"
            "env = SheetEnv('paper', observation='belief', estimator='naive')\n"
            "obs, _ = env.reset(options={'episode': 0})\n"
            "action = LearnedPolicy(env.target)(obs)\n"
            "print(json.dumps([action.tolist(), sorted(m for m in sys.modules "
            "if m.split('.')[0] in ('torch', 'stable_baselines3'))]))\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    action, loaded = json.loads(proc.stdout.splitlines()[-1])
    assert loaded == [] and len(action) == 4 and np.hypot(*action[2:]) <= 0.3 + 1e-12


def test_the_learned_action_map_is_centred_on_the_heuristic():
    from tissue_gym.learned import pull_of
    from tissue_gym.policies import heuristic_pull
    mean = make_episode(get_scenario("beyond_edge"), 0, 1).state
    target = get_scenario("beyond_edge").target
    grasp, displacement = heuristic_pull(mean.reshape(-1, 2), target)
    assert np.allclose(pull_of(np.zeros(4), mean, target), [*grasp, *displacement])
    shorter = pull_of(np.array([0.0, 0.0, 0.0, -1.0]), mean, target)
    assert np.hypot(*shorter[2:]) == pytest.approx(0.15)


def test_a_corrupt_or_foreign_policy_file_says_so(tmp_path):
    from safetensors.numpy import save_file

    from tissue_gym.learned import LearnedPolicy
    target = get_scenario("paper").target
    bad = tmp_path / "bad.safetensors"
    bad.write_bytes(b"not a safetensors file")
    with pytest.raises(ValueError, match="does not load"):
        LearnedPolicy(target, bad)
    foreign = tmp_path / "foreign.safetensors"
    save_file({"weight0": np.zeros((4, 7), np.float32), "bias0": np.zeros(4, np.float32)},
              str(foreign))
    with pytest.raises(ValueError, match="not an MLP"):
        LearnedPolicy(target, foreign)
    with pytest.raises(FileNotFoundError, match="tissue-gym-train"):
        LearnedPolicy(target, tmp_path / "none.safetensors")
