"""The in-process loop set up from a condition's parameters (``graphs.inprocess.run_from_params``):
the same world, frames, episodes and fusion as the graph's nodes would read from that file, and
so the same records as the loop given the same values by hand."""
from __future__ import annotations

from pathlib import Path

import pytest

from tissue_estimator.registry import make_estimator
from tissue_model.scenarios import get_scenario
from tissue_planner.planner import Planner, paper_budget
from tissue_record.params_file import RUNNER_NODE, SIM_NODE, node_params
from tissue_sim.faults import SensorFaults
from tissue_sim.world_params import block_reader, declare_frames_per_step, declare_world
from tissue_study.configure import condition_params, consistent, load_params
from tissue_study.graphs.inprocess import run_inprocess, run_from_params
from tissue_study.study import FAULTY, SENSOR_FAULTS, Condition

EPISODES = 2


def _planner() -> Planner:
    return Planner(get_scenario("paper").target, paper_budget())


def test_a_conditions_parameters_run_the_loop_it_describes(tmp_path: Path):
    condition = Condition(method="gaussian", steps=2, sensor=FAULTY, frames=2, observed=20,
                          noise=0.05)
    params = consistent(condition_params(load_params(), "paper", 3, EPISODES, condition),
                        tmp_path)
    by_hand = run_inprocess("paper", seed=3, episodes=EPISODES, steps=2,
                            estimator=make_estimator("gaussian", "paper", noise_std=0.05),
                            planner=_planner(), num_observed=20, noise_std=0.05,
                            faults=SensorFaults(**SENSOR_FAULTS[FAULTY]), frames_per_step=2)
    from_params = run_from_params(params, make_estimator("gaussian", "paper", noise_std=0.05),
                             _planner())
    assert len(from_params) == EPISODES
    assert [r.exposures for r in from_params] == [r.exposures for r in by_hand]
    # Not the paper's sensor: the values were read, not defaulted.
    paper = run_inprocess("paper", seed=3, episodes=EPISODES, steps=2,
                          estimator=make_estimator("gaussian", "paper"), planner=_planner())
    assert [r.exposures for r in paper] != [r.exposures for r in by_hand]


def test_the_world_is_read_as_the_simulator_node_declares_it():
    world = declare_world(block_reader({"seed": 4, "num_observed": 12, "camera": True,
                                        "pulls_per_episode": 3, "swap_share": 0.2}))
    assert (world.seed, world.num_observed, world.pulls_per_episode) == (4, 12, 3)
    assert world.camera is not None and world.faults.swap_share == 0.2
    defaults = declare_world(block_reader({}))
    assert defaults.camera is None and defaults.scenario.name == "paper"
    assert declare_frames_per_step(block_reader({"frames_per_step": 4})) == 4
    with pytest.raises(ValueError, match="frames_per_step"):
        declare_frames_per_step(block_reader({"frames_per_step": 0}))
    with pytest.raises(ValueError, match="pulls_per_episode"):
        declare_world(block_reader({"pulls_per_episode": -1}))


def test_the_episode_shape_is_the_runners_alone(tmp_path: Path):
    """The runner's steps and frames_per_step, never a simulator block's: consistent writes
    them nowhere else, and the loop overrides a simulator block's as the runner does."""
    condition = Condition(method="gaussian", steps=2, frames=2)
    params = consistent(condition_params(load_params(), "paper", 0, EPISODES, condition), tmp_path)
    sim = node_params(params, SIM_NODE)
    assert "pulls_per_episode" not in sim and "frames_per_step" not in sim
    expected = run_from_params(params, make_estimator("gaussian", "paper"), _planner())
    assert [len(r.exposures) for r in expected] == [3] * EPISODES  # two pulls
    sim.update(pulls_per_episode=1, frames_per_step=3)
    again = run_from_params(params, make_estimator("gaussian", "paper"), _planner())
    assert [r.exposures for r in again] == [r.exposures for r in expected]
    node_params(params, RUNNER_NODE)["frames_per_step"] = 0
    with pytest.raises(ValueError, match="frames_per_step"):
        run_from_params(params, make_estimator("gaussian", "paper"), _planner())
