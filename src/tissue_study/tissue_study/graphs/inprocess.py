"""The episode loop in one process, calling the same modules as the ROS graph.

For long sweeps: no DDS, no bags. A test asserts that it gives the same exposures as the graph,
episode for episode: the data take the same float32 path (states, observations and estimates,
with their covariances and posterior modes, are float32 on the wire and here), and the planner
is a pure function of the estimate.
"""
from __future__ import annotations

from dataclasses import replace
from pathlib import Path

from tqdm import tqdm

from tissue_estimator.fusion import DEFAULT_FUSE_PULLS, BeliefFilter
from tissue_estimator.interface import Estimator
from tissue_model.exposure import exposure
from tissue_model.observation import NOISE_STD, NUM_OBSERVED
from tissue_model.scenarios import get_scenario
from tissue_planner.planner import Planner
from tissue_record.metrics import EpisodeRecord
from tissue_record.params_file import (ESTIMATOR_NODE, RUNNER_NODE, SIM_NODE, Params,
                                       node_block)
from tissue_runner.config import RunnerConfig
from tissue_sim.faults import NO_FAULTS, SensorFaults
from tissue_sim.world import SheetWorld
from tissue_sim.world_params import block_reader, declare_world


def run_inprocess(scenario: str, seed: int, episodes: int, steps: int, estimator: Estimator,
                  planner: Planner, num_observed: int = NUM_OBSERVED, noise_std: float = NOISE_STD,
                  first_episode: int = 0, progress: bool = False,
                  fuse: bool = DEFAULT_FUSE_PULLS, pull_log: list | None = None,
                  faults: SensorFaults = NO_FAULTS,
                  frames_per_step: int = 1) -> list[EpisodeRecord]:
    """Run ``episodes`` episodes of ``steps`` pulls; exposures as the graph's runner measures them.

    The filter as the estimator node runs it (``BeliefFilter``, ``fuse`` = its ``fuse_pulls``):
    reset before each episode's first frame, ``frames_per_step`` frames after each reset and
    pull (``SheetWorld.frame``), the plan made on the last, every executed pull handed over with
    the stamp of the frame it answered; stamps here are a frame counter, increasing like the
    simulator's. The episode's final observation is not estimated (nothing uses it).
    ``pull_log``, if given, gets one ``(plan, missed_grasp)`` per pull (``Step.missed_grasp``:
    why it grasped nothing, else None).
    ``faults``: the simulator's sensor faults (its ``outlier_share``, ``swap_share``,
    ``blind_probability``); a blind step's empty observation is estimated like any other, as
    the estimator node does with an empty cloud.
    """
    world = SheetWorld(get_scenario(scenario), seed, num_observed=num_observed, noise_std=noise_std,
                       pulls_per_episode=steps, first_episode=first_episode, faults=faults)
    return _run(world, episodes, steps, frames_per_step, BeliefFilter(estimator, fuse), planner,
                progress, pull_log)


def run_from_params(params: Params, estimator: Estimator, planner: Planner,
                    progress: bool = False, pull_log: list | None = None) -> list[EpisodeRecord]:
    """``run_inprocess`` set up from a graph's parameters, the file its nodes start with
    (``configure.consistent``'s, which a run records as its ``params.yaml``): the world as the
    simulator node declares it (``tissue_sim.world_params``, camera and faults included), the
    episode's shape and count as the runner's block has them (the runner sets the simulator's
    ``pulls_per_episode`` and ``frames_per_step`` in the graph too), the estimator's
    ``fuse_pulls``. ``estimator`` and ``planner`` are the ones that block describes."""
    sim = block_reader(node_block(params, SIM_NODE))
    run = node_block(params, RUNNER_NODE)
    default = RunnerConfig(output=Path())
    shape = replace(default, episodes=int(run.get("episodes", default.episodes)),
                    steps=int(run.get("steps", default.steps)),
                    frames_per_step=int(run.get("frames_per_step", default.frames_per_step)))
    world = declare_world(sim)
    world.pulls_per_episode = shape.steps
    fuse = bool(node_block(params, ESTIMATOR_NODE).get("fuse_pulls", DEFAULT_FUSE_PULLS))
    return _run(world, shape.episodes, shape.steps, shape.frames_per_step,
                BeliefFilter(estimator, fuse), planner, progress, pull_log)


def _run(world: SheetWorld, episodes: int, steps: int, frames_per_step: int,
         tracker: BeliefFilter, planner: Planner, progress: bool,
         pull_log: list | None) -> list[EpisodeRecord]:
    estimator = tracker.estimator
    target = planner.target
    stamp = 0
    records = []
    for _ in tqdm(range(episodes), disable=not progress, desc=f"{estimator.method} in-process"):
        stamp += 1
        tracker.reset(stamp)
        step = world.reset()
        record = EpisodeRecord(index=step.episode, exposures=[exposure(step.state, target)])
        for _ in range(steps):
            for frame in range(frames_per_step):
                stamp += 1
                seen = step if frame == 0 else world.frame(frame)
                estimate = tracker.on_observation(stamp, seen.observation, seen.state)
            plan = planner.plan(estimate.mesh, estimate.covariance, estimate.modes)
            step = world.apply_pull(plan.grasp_point, plan.release_point)
            if pull_log is not None:
                pull_log.append((plan, step.missed_grasp))
            tracker.on_pull(stamp, plan.grasp_point, plan.release_point)
            record.exposures.append(exposure(step.state, target))
        records.append(record)
    return records
