"""The environment gives the study's numbers: with the sampling planner as the policy
(``tissue_gym.policies.PlannerPolicy``) on the ``belief`` observation, the exposures of 50
episodes of each scenario, at 1 and 2 pulls, are the in-process loop's
(``tissue_study.graphs.inprocess.run_inprocess``) bit for bit, and the returns its improvements.
Also the heuristic baseline's rule on hand-made points."""
from __future__ import annotations

import numpy as np
import pytest

from tissue_contract.target import Target
from tissue_estimator.registry import make_estimator
from tissue_gym.env import SheetEnv
from tissue_gym.policies import HeuristicPolicy, PlannerPolicy, heuristic_pull
from tissue_model.scenarios import get_scenario
from tissue_planner.config import paper_budget
from tissue_planner.planner import Planner
from tissue_study.graphs.inprocess import run_inprocess

EPISODES, SEED = 50, 0


@pytest.mark.parametrize("steps", [1, 2])
@pytest.mark.parametrize("scenario", ["paper", "beyond_edge"])
def test_planner_policy_returns_are_the_studys_improvements(scenario, steps):
    target = get_scenario(scenario).target
    study = run_inprocess(scenario, seed=SEED, episodes=EPISODES, steps=steps,
                          estimator=make_estimator("gaussian", scenario),
                          planner=Planner(target, paper_budget()))
    env = SheetEnv(scenario, observation="belief", steps=steps, estimator="gaussian")
    policy = PlannerPolicy(target)
    for record in study:
        obs, info = env.reset(options={"episode": record.index, "seed": SEED})
        exposures, ret, terminated = [info["exposure"]], 0.0, False
        while not terminated:
            obs, reward, terminated, truncated, info = env.step(policy(obs))
            exposures.append(info["exposure"])
            ret += reward
            assert not truncated
        assert exposures == record.exposures, f"episode {record.index}"
        assert ret == pytest.approx(record.improvement, abs=1e-12)
    assert len({r.improvement for r in study}) > 5  # the episodes differ: a real comparison


def test_heuristic_grasps_the_point_nearest_the_target_and_pulls_away():
    target = Target(0.4, 0.6, 1.0, 1.2)
    points = np.array([[0.0, 0.0], [0.5, 0.9], [0.7, 0.99], [0.45, 1.05], [0.52, 1.1]])
    grasp, displacement = heuristic_pull(points, target, 0.3)
    assert grasp.tolist() == [0.52, 1.1]  # inside the target, nearest its centre
    assert displacement.tolist() == [0.0, -0.3]
    grasp, _ = heuristic_pull(points[:3], target, 0.3)
    assert grasp.tolist() == [0.5, 0.9]  # 0.1 below the target beats 0.1 right of and below it
    grasp, displacement = heuristic_pull(np.zeros((0, 2)), target)
    assert not displacement.any()  # a blind frame: a pull that moves nothing


def test_heuristic_policy_reads_only_the_masked_points():
    env = SheetEnv("paper", observation="points", blind_probability=1.0)
    obs, info = env.reset(seed=3)
    assert info["observed"] == 0 and not obs["mask"].any()
    action = HeuristicPolicy(env.target)(obs)
    assert not action[2:].any()
    obs, reward, terminated, _, info = env.step(action)
    assert reward == 0.0 and terminated
