"""The learned policy's learning curve: bench/results/gym_training.json (written by
``tissue-gym-train``) to bench/results/gym_training.png, with the heuristic's and the policy's
check figures as lines.

Usage: .venv/bin/python bench/plot_gym_training.py
"""
from __future__ import annotations

import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

RESULTS = Path(__file__).parent / "results"


def main() -> None:
    data = json.loads((RESULTS / "gym_training.json").read_text())
    window = data["curve_window_episodes"]
    fig, ax = plt.subplots(figsize=(7, 4))
    for (scenario, curve), colour in zip(data["curve_mean_gain"].items(), ("C0", "C1")):
        x = [(i + 1) * window for i in range(len(curve))]
        ax.plot(x, curve, "-o", ms=3, color=colour, label=f"{scenario}: training episodes")
        check = data["check"][scenario]
        ax.axhline(check["heuristic_on_mean"], color=colour, ls=":",
                   label=f"{scenario}: heuristic's pull (check)")
        ax.axhline(check["learned"], color=colour, ls="--", label=f"{scenario}: policy (check)")
    ax.set_xlabel(f"training episodes per scenario (one pull; mean per {window})")
    ax.set_ylabel("exposure gain")
    ax.set_title(f"{data['algorithm'].upper()} on {data['estimator']}'s belief: "
                 f"{data['env_steps']} steps, {data['train_seconds']:.0f} s")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(RESULTS / "gym_training.png", dpi=110)
    print(RESULTS / "gym_training.png")


if __name__ == "__main__":
    main()
