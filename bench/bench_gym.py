"""Pulls per second of the Gymnasium environments (tissue_gym), one process, per observation mode.

Writes bench/results/gym.json. Usage:
    .venv/bin/python bench/bench_gym.py [--pulls 300] [--scenario paper] [--num-envs 64 256]

Then the native vector environment (``SheetVectorEnv``, modes ``state``, ``points``, ``image``)
with each ``--num-envs`` N: ``--vector-pulls`` pulls in batched steps of N pulls, autoresets
(``SAME_STEP``) counted in the step's time, the same kind of pulls.

Each mode runs ``--pulls`` pulls of episodes of 1 pull (a reset per pull: the bandit setting the
learned policy trains in) and of 10 pulls (a reset per 10), after a warm-up episode, with
pulls that grasp the sheet (the observed or true vertex nearest a random point of the sheet's
top half, a random displacement up to 0.3), so every pull moves the sheet and relaxes it. The
time is everything ``reset`` and ``step`` do (the world, the sensor, the estimator in ``belief``
mode, exposure, the render in ``image`` mode); choosing the action is not counted. The load
average is recorded beside the figures: the machine is shared.
"""
from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np

from tissue_gym.env import SheetEnv
from tissue_gym.vector import SheetVectorEnv
from tissue_study.experiment.host import machine

MODES = (("state", {}), ("points", {}), ("image", {}), ("belief", {"estimator": "gaussian"}),
         ("belief", {"estimator": "residual_mlp"}))
VECTOR_MODES = ("state", "points", "image")
"""The modes ``SheetVectorEnv`` batches."""
TARGETS = {"state": 2000, "belief_gaussian": 150, "image": 1000}
"""Pulls/s the issue asks for (issue 33)."""


def run(env: SheetEnv, pulls: int, rng: np.random.Generator) -> float:
    """Pulls per second over ``pulls`` pulls (episodes of ``env.steps``)."""
    seconds, done = 0.0, 0
    truth = None
    while done < pulls:
        t = time.perf_counter()
        env.reset(seed=int(rng.integers(1 << 30)))
        seconds += time.perf_counter() - t
        terminated = False
        while not terminated and done < pulls:
            truth = env.world._state.reshape(-1, 2)  # only to aim pulls that grasp the sheet
            grasp = truth[rng.integers(450, 900)].astype(np.float64)
            angle = rng.uniform(0, 2 * np.pi)
            action = np.array([*grasp, *(rng.uniform(0.05, 0.3) * np.array([np.cos(angle),
                                                                              np.sin(angle)]))])
            action = np.clip(action, env.action_space.low, env.action_space.high)  # a vertex
            t = time.perf_counter()                                              # may lie outside
            _, _, terminated, _, _ = env.step(action)
            seconds += time.perf_counter() - t
            done += 1
    return done / seconds


def run_vector(envs: SheetVectorEnv, steps: int, rng: np.random.Generator) -> float:
    """Pulls per second of ``steps`` batched steps (N pulls each, autoresets included)."""
    envs.reset(seed=int(rng.integers(1 << 30)))
    n, seconds = envs.num_envs, 0.0
    for _ in range(steps):
        assert envs._states is not None  # only to aim pulls that grasp the sheet
        grasp = envs._states.reshape(n, -1, 2)[np.arange(n), rng.integers(450, 900, n)]
        angle = rng.uniform(0, 2 * np.pi, n)
        length = rng.uniform(0.05, 0.3, n)
        actions = np.concatenate([grasp, (length * [np.cos(angle), np.sin(angle)]).T], axis=1)
        t = time.perf_counter()
        envs.step(np.clip(actions, envs.action_space.low, envs.action_space.high))
        seconds += time.perf_counter() - t
    return n * steps / seconds


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--pulls", type=int, default=300)
    parser.add_argument("--scenario", default="paper")
    parser.add_argument("--num-envs", type=int, nargs="*", default=[64, 256],
                        help="the vector environment's sizes (none: single env only)")
    parser.add_argument("--vector-pulls", type=int, default=4096,
                        help="pulls per vector run (rounded up to whole batched steps)")
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "gym.json")
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    load_before = os.getloadavg()[0]
    rows = {}
    for mode, extra in MODES:
        name = mode + (f"_{extra['estimator']}" if extra else "")
        for steps in (1, 10):
            env = SheetEnv(args.scenario, observation=mode, steps=steps, **extra)
            run(env, steps, rng)  # warm-up: caches, the estimator's first call
            rate = run(env, args.pulls, rng)
            rows[f"{name}_{steps}step"] = round(rate, 1)
            print(f"{name:22s} {steps:2d}-pull episodes: {rate:8.1f} pulls/s", flush=True)
    vector_rows = {}
    for mode in VECTOR_MODES:
        for n in args.num_envs:
            for steps in (1, 10):
                envs = SheetVectorEnv(n, args.scenario, observation=mode, steps=steps)
                run_vector(envs, 2, rng)  # warm-up: the compiled kernels' first call
                rate = run_vector(envs, max(1, -(-args.vector_pulls // n)), rng)
                vector_rows[f"{mode}_N{n}_{steps}step"] = round(rate, 1)
                print(f"vector {mode:15s} N={n:4d} {steps:2d}-pull episodes: {rate:8.1f} pulls/s",
                      flush=True)
    result = {"machine": machine(), "load_average_before": round(load_before, 2),
              "load_average_after": round(os.getloadavg()[0], 2), "scenario": args.scenario,
              "pulls_per_mode": args.pulls, "pulls_per_second": rows,
              "vector_pulls_per_second": vector_rows, "vector_pulls_per_run": args.vector_pulls,
              "targets_pulls_per_second": TARGETS}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
