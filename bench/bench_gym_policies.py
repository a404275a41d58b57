"""The policies in process, through the Gymnasium environment: the heuristic baseline, the
learned policy and the sampling planner against the oracle's gain, paired, per scenario.

Writes bench/results/gym_policies.json. Usage:
    .venv/bin/python bench/bench_gym_policies.py [--episodes 200] [--steps 1]

Episodes 0..N-1 of seed 0 (the study's), one pull each by default. Rows:
- ``oracle``: the sampling planner (the paper's search) on the true mesh (``belief`` of the
  ``oracle`` estimator): the gain recovery is measured against;
- ``heuristic``: ``HeuristicPolicy`` on the sensor's observation (``points``);
- ``learned``: the shipped ``LearnedPolicy`` on ``residual_mlp``'s belief;
- ``planner``: the sampling planner on ``residual_mlp``'s belief (the study's main condition).
Recovery = mean gain / the oracle's mean gain; paired t-tests (scipy.stats.ttest_rel) of the
learned policy against the heuristic and the planner, episode for episode.
"""
from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from scipy.stats import ttest_rel

from tissue_gym.env import SheetEnv
from tissue_gym.learned import LearnedPolicy
from tissue_gym.policies import HeuristicPolicy, PlannerPolicy
from tissue_study.experiment.host import machine

SEED = 0


def gains(env: SheetEnv, policy: Callable[[Any], np.ndarray], episodes: int) -> np.ndarray:
    out = np.zeros(episodes)
    for e in range(episodes):
        obs, _ = env.reset(options={"episode": e, "seed": SEED})
        terminated = False
        while not terminated:
            obs, reward, terminated, _, _ = env.step(policy(obs))
            out[e] += reward
    return out


def compare(a: np.ndarray, b: np.ndarray) -> dict[str, float]:
    test = ttest_rel(a, b)
    return {"mean_difference": float((a - b).mean()), "statistic": float(test.statistic),
            "pvalue": float(test.pvalue)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--steps", type=int, default=1)
    parser.add_argument("--out", type=Path,
                        default=Path(__file__).parent / "results" / "gym_policies.json")
    args = parser.parse_args()
    result: dict[str, Any] = {"machine": machine(), "seed": SEED, "episodes": args.episodes,
                              "steps": args.steps, "scenarios": {}}
    for scenario in ("paper", "beyond_edge"):
        started = time.monotonic()
        env_of = {name: SheetEnv(scenario, observation=obs, steps=args.steps, estimator=est)
                  for name, obs, est in (("oracle", "belief", "oracle"),
                                         ("heuristic", "points", "gaussian"),
                                         ("learned", "belief", "residual_mlp"),
                                         ("planner", "belief", "residual_mlp"))}
        target = env_of["oracle"].target
        policy_of = {"oracle": PlannerPolicy(target), "heuristic": HeuristicPolicy(target),
                     "learned": LearnedPolicy(target), "planner": PlannerPolicy(target)}
        g = {name: gains(env_of[name], policy_of[name], args.episodes) for name in env_of}
        oracle = g["oracle"].mean()
        result["scenarios"][scenario] = {
            "mean_gain": {k: float(v.mean()) for k, v in g.items()},
            "recovery": {k: float(v.mean() / oracle) for k, v in g.items()},
            "learned_vs_heuristic": compare(g["learned"], g["heuristic"]),
            "learned_vs_planner": compare(g["learned"], g["planner"]),
            "heuristic_vs_planner": compare(g["heuristic"], g["planner"]),
            "seconds": round(time.monotonic() - started, 1)}
        print(scenario, json.dumps(result["scenarios"][scenario], indent=1), flush=True)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")


if __name__ == "__main__":
    main()
