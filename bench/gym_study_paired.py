"""Paired t-tests between the outside planners of a study run, episode for episode: the learned
policy against the heuristic baseline (tissue-gym-planner; docs/gym.md gives the command).

Usage:
    .venv/bin/python bench/gym_study_paired.py RUN [--a sac] [--b heuristic] [--out JSON]

The report's Leaderboard tests every row against the oracle and the best built-in estimator;
this reads the same metrics.json files (``tissue_record.metrics.load_metrics``) for the test of
one outside planner against another, per scenario and step count, on the episodes both
completed.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from scipy.stats import ttest_rel

from tissue_record.metrics import load_metrics


def improvements(folder: Path) -> dict[int, float]:
    _, records = load_metrics(folder / "metrics.json")
    return {r.index: r.improvement for r in records if r.improvement is not None}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("run", type=Path)
    parser.add_argument("--a", default="sac")
    parser.add_argument("--b", default="heuristic")
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()
    out = {}
    for scenario in sorted(p.name for p in args.run.iterdir() if p.is_dir()
                           and any(p.glob("*_planner-*"))):
        for steps in (1, 2):
            base = args.run / scenario / f"residual_mlp_{steps}step_planner-"
            a_dir, b_dir = Path(f"{base}{args.a}"), Path(f"{base}{args.b}")
            if not (a_dir / "metrics.json").is_file() or not (b_dir / "metrics.json").is_file():
                continue
            a, b = improvements(a_dir), improvements(b_dir)
            both = sorted(set(a) & set(b))
            x, y = np.array([a[e] for e in both]), np.array([b[e] for e in both])
            test = ttest_rel(x, y)
            out[f"{scenario}_{steps}step"] = {
                "n": len(both), f"{args.a}_mean": float(x.mean()), f"{args.b}_mean": float(y.mean()),
                "mean_difference": float((x - y).mean()), "statistic": float(test.statistic),
                "pvalue": float(test.pvalue)}
    print(json.dumps(out, indent=2))
    if args.out:
        args.out.write_text(json.dumps(out, indent=2) + "\n")


if __name__ == "__main__":
    main()
