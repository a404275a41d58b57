"""Where the planner's one-step recovery is lost: the candidate set's ceiling against the choice.

    .venv/bin/python bench/bench_planner_ceiling.py        # -> bench/results/planner_ceiling.json
    .venv/bin/python bench/bench_planner_ceiling.py --sample-sets 3 --out c3.json
    .venv/bin/python bench/bench_planner_ceiling.py --average-proposal 8 --out avg8.json

For each of the first ``--episodes`` episodes of a scenario (seed 0, one step, the ``gaussian``
estimate with 8 posterior modes), every candidate pull is executed on the TRUE sheet by the
simulator's rule (the true vertex nearest the grasp point, nothing beyond the grasp tolerance,
the episode's own relaxation) to get its true gain. Reported, as shares of the oracle's mean
improvement (the planner on the true sheet, default config):

- the ceiling: the best true gain among the candidates (0 if none gains);
- the choice by the mean's prediction, and by the mean gain over the first S of 16 coherent
  samples (``uncertainty.sample_gains``, the grasp vertex held or ``--nearest``);
- how concentrated the choice's loss is: the share of it in the 10 worst episodes.

Candidates: the planner's 200 on the mean; ``--sample-sets N`` adds N sets of 200 drawn on
coherent posterior samples (scored, not screened, on the mean's samples); ``--average-proposal
P`` draws the mean's 200 from the grasp proposal averaged over P samples. An analysis, not a
planner: it sees the true sheet.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

from tissue_contract.grid import NUM_VERTICES
from tissue_estimator.registry import make_estimator
from tissue_model.exposure import exposure, exposure_batch_planar
from tissue_model.grasp import GRASP_TOLERANCE
from tissue_model.observation import observe
from tissue_model.physics import LinearPulls
from tissue_model.scenarios import get_scenario, make_episode, observation_rng
from tissue_planner.planner import Planner, paper_budget
from tissue_planner.uncertainty import (Samples, draw_samples, miss_flags, sample_gains,
                                        sample_meshes)

RESULTS = Path(__file__).resolve().parent / "results"
SAMPLES = 16


def true_gains(sc, state, relaxation, points: np.ndarray, disp: np.ndarray) -> np.ndarray:
    """Each pull's true exposure gain on ``state`` by the simulator's rule."""
    flat = state.reshape(NUM_VERTICES, 2).astype(np.float64)
    d2 = ((flat[None] - points[:, None]) ** 2).sum(-1)
    vertex = d2.argmin(1)
    states = LinearPulls(state, vertex, relaxation).states(disp, planar=True)
    gains = exposure_batch_planar(states, sc.target) - exposure(state, sc.target)
    gains[np.sqrt(d2[np.arange(vertex.size), vertex]) > GRASP_TOLERANCE] = 0.0
    return gains


def episode(sc, est, planner: Planner, k: int, sets: int, average: int, nearest: bool) -> dict:
    ep = make_episode(sc, 0, k)
    e = est.estimate_full(observe(ep.state, observation_rng(0, k, 0)))
    mesh, modes = np.ascontiguousarray(e.mesh, dtype=np.float32), e.modes
    rng = planner._rng(mesh)  # the planner's own draws for this estimate
    proposal = planner
    if average:
        eps = np.random.default_rng([9, k]).standard_normal((average, modes.shape[0]))
        probs = np.mean([planner.grasp_probabilities(np.moveaxis(m, 0, -1))
                         for m in sample_meshes(mesh, modes, eps)], axis=0)
        proposal = Planner(sc.target, planner.config)
        proposal.grasp_probabilities = lambda _mesh: probs  # type: ignore[method-assign]
    grasp, disp = proposal.candidates(mesh, rng)
    samples = draw_samples(rng, 64, modes.shape[0])
    assert samples.eps is not None
    on_mean = np.ones(grasp.size, dtype=bool)
    if sets:
        extra = sample_meshes(mesh, modes, samples.eps[SAMPLES:SAMPLES + sets])
        for j in range(sets):
            g, d = planner.candidates(np.moveaxis(extra[j], 0, -1), np.random.default_rng([7, k, j]))
            grasp, disp = np.concatenate([grasp, g]), np.concatenate([disp, d])
        on_mean = np.arange(grasp.size) < on_mean.size
    flat = mesh.reshape(NUM_VERTICES, 2).astype(np.float64)
    gain_mean = planner.predict(mesh, grasp, disp) - exposure(mesh, sc.target)
    truth = true_gains(sc, ep.state, ep.relaxation, flat[grasp], disp)
    few = Samples(samples.eps[:SAMPLES], samples.shift[:SAMPLES])
    distinct, which = np.unique(grasp, return_inverse=True)
    miss = miss_flags(mesh, distinct, few, GRASP_TOLERANCE, e.covariance, modes)[which]
    cfg = planner.config
    gains = sample_gains(mesh, modes, few.eps, grasp, disp, miss, sc.target, cfg.relaxation,
                         cfg.raster, nearest)
    oracle = Planner(sc.target, paper_budget())
    og, od = oracle.candidates(ep.state)
    opred = oracle.predict(ep.state, og, od)
    best = int(np.argmax(opred))
    oracle_gain = 0.0
    if opred[best] > exposure(ep.state, sc.target):
        oracle_gain = float(true_gains(sc, ep.state, ep.relaxation,
                                       ep.state.reshape(-1, 2)[og[best]][None].astype(np.float64),
                                       od[best][None])[0])

    def chosen(score: np.ndarray, mask: np.ndarray) -> float:
        s = np.where(mask, score, -np.inf)
        b = int(np.argmax(s))
        return float(truth[b]) if s[b] > 0 else 0.0

    out = {"oracle": oracle_gain, "ceiling_mean_candidates": max(0.0, float(truth[on_mean].max())),
           "ceiling": max(0.0, float(truth.max())),
           "mean_score": chosen(gain_mean, on_mean)}
    for s in (4, 8, 16):
        out[f"expected_{s}_samples"] = chosen(gains[:, :s].mean(1), np.ones(grasp.size, bool))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--scenario", default="beyond_edge", choices=("paper", "beyond_edge"))
    ap.add_argument("--episodes", type=int, default=200)
    ap.add_argument("--sample-sets", type=int, default=0)
    ap.add_argument("--average-proposal", type=int, default=0)
    ap.add_argument("--nearest", action="store_true", help="samples: grasp_nearest")
    ap.add_argument("--out", type=Path, default=RESULTS / "planner_ceiling.json")
    args = ap.parse_args(argv)
    sc = get_scenario(args.scenario)
    est = make_estimator("gaussian", args.scenario, posterior_modes=8)
    planner = Planner(sc.target, paper_budget())  # the paper's 200 x 16 x 16
    started = time.perf_counter()
    with threadpool_limits(1):
        rows = [episode(sc, est, planner, k, args.sample_sets, args.average_proposal, args.nearest)
                for k in range(args.episodes)]
    oracle = float(np.mean([r["oracle"] for r in rows]))
    shares = {key: float(np.mean([r[key] for r in rows]) / oracle)
              for key in rows[0] if key != "oracle"}
    loss = np.array([r["oracle"] - r["expected_16_samples"] for r in rows])
    worst10 = float(np.sort(loss)[::-1][:10].sum() / loss.sum())
    for key, value in shares.items():
        print(f"{key:28s} {100 * value:.1f}% of the oracle")
    print(f"share of the 16-sample choice's loss in its 10 worst episodes: {100 * worst10:.0f}%")
    result = {"scenario": args.scenario, "episodes": args.episodes, "sample_sets": args.sample_sets,
              "average_proposal": args.average_proposal, "nearest": args.nearest,
              "oracle_mean_improvement": oracle, "share_of_oracle": shares,
              "loss_share_10_worst": worst10, "per_episode": rows,
              "seconds": round(time.perf_counter() - started, 1)}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
