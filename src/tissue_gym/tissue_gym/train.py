"""``tissue-gym-train``: train the learned policy (``learned``) with Stable-Baselines3's SAC (or
TD3).

One network for both scenarios: a ``DummyVecEnv`` of one ``ResidualPullEnv`` per scenario,
one-pull episodes (a contextual bandit: the return is the pull's gain), the ``belief`` of the
study's best estimator (``residual_mlp``, what an outside planner plans on in the study),
episodes of world seed ``TRAIN_SEED`` (the study runs seed 0; ``--check`` episodes are of
``CHECK_SEED``). It stops after ``--minutes`` of wall time or ``--steps`` environment steps,
writes the actor (its ReLU layers and the mean head; tanh of the mean is the action) as a
safetensors file that ``learned.LearnedPolicy`` runs with numpy, and a JSON of the learning
curve (mean gain per window of training episodes) and of a check: the policy against the
heuristic's pull on the mean on ``--check`` episodes per scenario.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from .learned import POLICY_FILE, REWARD_SCALE, LearnedPolicy, ResidualPullEnv, pull_of, save_policy
from .env import SheetEnv

TRAIN_SEED = 1
CHECK_SEED = 2
TRAINING_SCENARIOS = ("paper", "beyond_edge")
TRAINING_ESTIMATOR = "residual_mlp"
ALGORITHMS = ("sac", "td3")
EXPLORATION_NOISE = 0.15
"""TD3's action noise (std, in the [-1, 1] action units): a local search around the policy."""
CURVE_WINDOW = 250
"""Training episodes per point of the learning curve."""


def make_env(scenario: str, seed: int = TRAIN_SEED) -> ResidualPullEnv:
    return ResidualPullEnv(SheetEnv(scenario, observation="belief", steps=1, world_seed=seed,
                                    estimator=TRAINING_ESTIMATOR, estimate_final=False))


def check(policy_file: Path, episodes: int) -> dict[str, Any]:
    """Mean gain of the policy and of the heuristic's pull on the mean, paired, per scenario."""
    out = {}
    for scenario in TRAINING_SCENARIOS:
        env = SheetEnv(scenario, observation="belief", steps=1, world_seed=CHECK_SEED,
                       estimator=TRAINING_ESTIMATOR, estimate_final=False)
        learned = LearnedPolicy(env.target, policy_file)
        rows: dict[str, list[float]] = {"learned": [], "heuristic_on_mean": []}
        for e in range(episodes):
            for name in rows:
                obs, _ = env.reset(options={"episode": e})
                if name == "learned":
                    action = learned(obs)
                else:
                    action = pull_of(np.zeros(4), obs["mean"], env.target)
                rows[name].append(env.step(action)[1])
        diff = np.subtract(rows["learned"], rows["heuristic_on_mean"])
        out[scenario] = {name: float(np.mean(v)) for name, v in rows.items()}
        out[scenario]["paired_diff_mean"] = float(diff.mean())
        out[scenario]["paired_diff_se"] = float(diff.std(ddof=1) / np.sqrt(diff.size))
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="tissue-gym-train", description=__doc__.split("\n\n")[0])
    parser.add_argument("--minutes", type=float, default=13.0, help="wall-time budget")
    parser.add_argument("--steps", type=int, default=200_000, help="most environment steps")
    parser.add_argument("--out", type=Path, default=POLICY_FILE, help="the policy file written")
    parser.add_argument("--curve", type=Path, default=Path("bench/results/gym_training.json"))
    parser.add_argument("--check", type=int, default=100, help="check episodes per scenario")
    parser.add_argument("--seed", type=int, default=0, help="SB3's seed")
    parser.add_argument("--algorithm", choices=ALGORITHMS, default=ALGORITHMS[0],
                        help="sac (the default, the shipped policy's) or td3 (a deterministic "
                             "policy explored by Gaussian noise: measured worse, BENCHMARKS.md)")
    args = parser.parse_args(argv)
    if args.minutes <= 0 or args.steps < 1 or args.check < 2:
        print("FATAL: --minutes > 0, --steps >= 1 and --check >= 2 are needed", file=sys.stderr)
        return 1
    import torch
    from stable_baselines3 import SAC, TD3
    from stable_baselines3.common.noise import NormalActionNoise
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.vec_env import DummyVecEnv

    torch.set_num_threads(1)
    vec = DummyVecEnv([lambda s=s: make_env(s) for s in TRAINING_SCENARIOS])  # type: ignore[misc]
    common: dict[str, Any] = dict(learning_rate=1e-3, buffer_size=100_000, batch_size=256,
                                  gamma=0.0, train_freq=1, gradient_steps=1,
                                  policy_kwargs={"net_arch": [64, 64]}, seed=args.seed,
                                  device="cpu", verbose=0)
    model: Any
    if args.algorithm == "td3":
        noise = NormalActionNoise(np.zeros(4), EXPLORATION_NOISE * np.ones(4))
        model = TD3("MlpPolicy", vec, learning_starts=300, action_noise=noise, **common)
    else:
        model = SAC("MlpPolicy", vec, learning_starts=500, **common)
    started = time.monotonic()
    gains: dict[str, list[float]] = {s: [] for s in TRAINING_SCENARIOS}

    class Budget(BaseCallback):
        def _on_step(self) -> bool:
            for k, done in enumerate(self.locals["dones"]):
                if done:
                    gains[TRAINING_SCENARIOS[k]].append(float(self.locals["rewards"][k]) / REWARD_SCALE)
            return time.monotonic() - started < args.minutes * 60

    model.learn(total_timesteps=args.steps, callback=Budget())
    seconds = time.monotonic() - started
    actor: Any = model.actor
    if args.algorithm == "td3":  # mu: Linear, ReLU, ..., Linear, Tanh
        linears = [m for m in actor.mu if isinstance(m, torch.nn.Linear)]
    else:  # latent_pi then the mean head; tanh of the mean is the deterministic action
        linears = [m for m in actor.latent_pi if isinstance(m, torch.nn.Linear)] + [actor.mu]
    layers = [(m.weight.detach().numpy(), m.bias.detach().numpy()) for m in linears]
    save_policy(args.out, layers, {"algorithm": f"{args.algorithm} (stable-baselines3)",
                                   "estimator": TRAINING_ESTIMATOR, "steps": str(model.num_timesteps),
                                   "seconds": f"{seconds:.0f}"})
    curve = {s: [float(np.mean(g[i:i + CURVE_WINDOW])) for i in range(0, len(g), CURVE_WINDOW)]
             for s, g in gains.items()}
    result = {"algorithm": args.algorithm, "estimator": TRAINING_ESTIMATOR,
              "env_steps": int(model.num_timesteps),
              "train_seconds": round(seconds, 1), "curve_window_episodes": CURVE_WINDOW,
              "curve_mean_gain": curve, "check_seed": CHECK_SEED, "check_episodes": args.check,
              "check": check(args.out, args.check)}
    args.curve.parent.mkdir(parents=True, exist_ok=True)
    args.curve.write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps({k: v for k, v in result.items() if k != "curve_mean_gain"}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
