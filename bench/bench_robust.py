"""Robust estimation benchmarks: outliers and swaps, a single far point, blind steps and the
screen's cost; writes bench/results/robust.json.

    .venv/bin/python bench/bench_robust.py            # full: 1,000 held-out states per scenario
    .venv/bin/python bench/bench_robust.py --quick    # 200 states, fewer timings

Held-out data as ``bench_estimators.py`` (a stream of its own): per scenario, ``--states``
rollouts (``tissue_estimator.training.rollouts``), 40 observed points with sigma 0.02, one planner pull
planned on the ``gaussian`` estimate and executed by the simulator's rule.

- (a) Corrupted observations: the initial observations with ``outlier_share`` 0.1 and
  ``swap_share`` 0.1 (``tissue_sim.faults.corrupt_batch``, the simulator's own function).
  Per-vertex RMSE of each estimator configuration on the clean and on the corrupted
  observations; target: corrupted <= 1.15 x the same configuration's clean RMSE.
- (b) One far point: one point per state (at random) replaced by a uniform point of the
  workspace, or moved by a fixed offset (0.05 .. 0.5) in a random direction. The *influence*
  is the largest vertex move against the estimate without that point (what the point itself
  does; target <= 0.02); the *change* is against the clean estimate (that also counts the lost
  information of the replaced point).
- (c) Blind steps: after a pull, the fused estimate of an empty observation against the fused
  prediction (equal by construction: the RMSEs must be); at a reset, every method's answer to
  an empty observation against the scenario prior's mean.
- (d) Cost: ``estimate_full`` of the default estimator with and without the screen, interleaved
  on the same corrupted observations, one BLAS thread; target: p99 extra <= 1 ms.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

from bench_estimators import _machine
from estimator_timing import percentiles

from tissue_contract.observation import Observation
from tissue_estimator.registry import METHODS, make_estimator
from tissue_estimator.robust import Robustness
from tissue_estimator.training.learned_mlp import per_vertex_rmse
from tissue_estimator.training.rollouts import rollouts
from tissue_model.observation import observe
from tissue_model.scenarios import SCENARIOS, get_scenario, sample_states
from tissue_sim.faults import WORKSPACE, SensorFaults, corrupt_batch


REPO = Path(__file__).resolve().parents[1]
BENCH_STREAM = 7101  # disjoint from bench_estimators' 7001 and every training stream
FAULTS = SensorFaults(outlier_share=0.1, swap_share=0.1)
EMPTY = Observation(indices=np.zeros(0, np.uint32), points=np.zeros((0, 2), np.float32))
CONFIGS = {
    "residual_mlp": ("residual_mlp", True),
    "residual_mlp_plain": ("residual_mlp", False),
    "gaussian": ("gaussian", True),
    "gaussian_student_t": ("gaussian", Robustness("student_t")),
    "gaussian_gate_hard": ("gaussian", Robustness("gate", soft=0.0)),
    "gaussian_gate_soft2": ("gaussian", Robustness("gate", soft=2.0)),
    "gaussian_plain": ("gaussian", False),
}
"""Name -> (method, robust): the default (gate with its soft taper), the alternatives and the
non-robust conditioning."""
OFFSETS = (0.05, 0.1, 0.15, 0.2, 0.3, 0.5)


def _rng(*key: int) -> np.random.Generator:
    return np.random.default_rng([BENCH_STREAM, *key])


def _build(name: str, scenario: str):
    method, robust = CONFIGS[name]
    return make_estimator(method, scenario, robust=robust)


def _rmse(estimates, truths: np.ndarray) -> float:
    return round(per_vertex_rmse(np.stack([e.mesh for e in estimates]), truths), 5)


def corrupted(scenario: str, observations: list[Observation], truths: np.ndarray,
              seed: int) -> tuple[dict, list[Observation]]:
    idx = np.stack([o.indices for o in observations])
    pts = np.stack([o.points for o in observations])
    bad_idx, bad_pts, _ = corrupt_batch(idx, pts, FAULTS, _rng(seed, 3, len(scenario)))
    faulty = [Observation(i.astype(np.uint32), p) for i, p in zip(bad_idx, bad_pts)]
    out: dict = {}
    plain_clean = None
    for name in CONFIGS:
        est = _build(name, scenario)
        clean = [est.estimate_full(o) for o in observations]
        bad = [est.estimate_full(o) for o in faulty]
        row = {"clean": _rmse(clean, truths), "corrupted": _rmse(bad, truths),
               "discounted_clean": round(float(np.mean([e.discounted for e in clean])), 3),
               "discounted_corrupted": round(float(np.mean([e.discounted for e in bad])), 3)}
        row["ratio"] = round(row["corrupted"] / row["clean"], 3)
        if name.endswith("_plain") and name.startswith("gaussian"):
            plain_clean = row["clean"]
        out[name] = row
        print(f"  {scenario} (a) {name}: {json.dumps(row)}", flush=True)
    for row in out.values():
        row["ratio_to_plain_clean"] = round(row["corrupted"] / plain_clean, 3)
    return out, faulty


def one_far_point(scenario: str, observations: list[Observation], seed: int,
                  names: list[str], count: int) -> dict:
    rng = _rng(seed, 4, len(scenario))
    (x0, x1), (y0, y1) = WORKSPACE
    picks = rng.integers(0, len(observations[0].indices), size=count)
    uniform = np.stack([rng.uniform(x0, x1, count), rng.uniform(y0, y1, count)], 1)
    angle = rng.uniform(0, 2 * np.pi, count)
    direction = np.stack([np.cos(angle), np.sin(angle)], 1)
    out: dict = {}
    for name in names:
        est = _build(name, scenario)
        rows: dict = {}
        cases = {"uniform": lambda k, o: uniform[k]}
        cases.update({f"offset_{d:g}": (lambda k, o, d=d: o.points[picks[k]] + d * direction[k])
                      for d in OFFSETS})
        influence: dict[str, list] = {c: [] for c in [*cases, "uniform_beyond_0.2"]}
        change: dict[str, list] = {c: [] for c in influence}
        for k in range(count):
            o = observations[k]
            j = picks[k]
            others = np.arange(o.indices.size) != j
            clean = est.estimate_full(o).mesh
            without = est.estimate_full(Observation(o.indices[others], o.points[others])).mesh
            for case, far in cases.items():
                points = o.points.copy()
                points[j] = far(k, o)
                mesh = est.estimate_full(Observation(o.indices, points)).mesh
                influence[case].append(float(np.linalg.norm(mesh - without, axis=-1).max()))
                change[case].append(float(np.linalg.norm(mesh - clean, axis=-1).max()))
            if np.linalg.norm(uniform[k] - o.points[j]) > 0.2:  # a uniform point that is far
                influence["uniform_beyond_0.2"].append(influence["uniform"][-1])
                change["uniform_beyond_0.2"].append(change["uniform"][-1])
        for case in influence:
            rows[case] = {"n": len(influence[case]), "influence_max": round(max(influence[case]), 4),
                          "influence_p99": round(float(np.percentile(influence[case], 99)), 4),
                          "change_max": round(max(change[case]), 4),
                          "change_p99": round(float(np.percentile(change[case], 99)), 4)}
        out[name] = rows
        print(f"  {scenario} (b) {name}: {json.dumps(rows)}", flush=True)
    return out


def blind(scenario: str, rolled, seed: int) -> dict:
    out: dict = {"after_pull": {}, "first_step": {}}
    n = len(rolled.observations[0])
    after = [observe(s, _rng(seed, 5, len(scenario), k)) for k, s in enumerate(rolled.states[1])]
    for method in ("residual_mlp", "gaussian"):
        est = make_estimator(method, scenario)
        firsts = [est.estimate_full(o).belief for o in rolled.observations[0]]
        predictions = [est.propagate(firsts[k], rolled.grasp_points[0][k],  # type: ignore[attr-defined]
                                     rolled.grasp_points[0][k] + rolled.displacements[0][k])
                       for k in range(n)]
        answered = [est.estimate_full(EMPTY, None, p) for p in predictions]
        seen = [est.estimate_full(o, None, p) for o, p in zip(after, predictions)]
        truth = rolled.states[1]
        out["after_pull"][method] = {
            "blind_estimate": _rmse(answered, truth),
            "fused_prediction": round(per_vertex_rmse(np.stack([p.mesh() for p in predictions]),
                                                      truth), 5),
            "scenario_prior": round(per_vertex_rmse(np.stack([
                est.estimate_full(EMPTY).mesh] * n), truth), 5),
            "seen_fused": _rmse(seen, truth)}
    prior_mean = make_estimator("gaussian", scenario).model.prior.mean
    prior_mesh = np.broadcast_to(prior_mean.reshape(30, 30, 2), rolled.states[0].shape)
    out["first_step"]["scenario_prior_mean"] = round(per_vertex_rmse(
        np.ascontiguousarray(prior_mesh, dtype=np.float32), rolled.states[0]), 5)
    for method in METHODS:
        est = make_estimator(method, scenario)
        answers = [est.estimate_full(EMPTY, t) for t in rolled.states[0]]
        out["first_step"][method] = _rmse(answers, rolled.states[0])
    print(f"  {scenario} (c): {json.dumps(out)}", flush=True)
    return out


def cost(observations: list[Observation], faulty: list[Observation], repeats: int) -> dict:
    out = {}
    for method in ("residual_mlp", "gaussian"):
        robust, plain = (make_estimator(method, "paper", robust=r) for r in (True, False))
        for data_name, data in (("corrupted", faulty), ("clean", observations)):
            for o in data[:50]:  # warm caches and allocators
                robust.estimate_full(o)
                plain.estimate_full(o)
            samples: dict[str, list[int]] = {"robust": [], "plain": []}
            for r in range(repeats):
                o = data[r % len(data)]
                for name, est in (("robust", robust), ("plain", plain)) if r % 2 else \
                        (("plain", plain), ("robust", robust)):
                    start = time.perf_counter_ns()
                    est.estimate_full(o)
                    samples[name].append(time.perf_counter_ns() - start)
            row = {k: percentiles(v, 1e-3, "us") for k, v in samples.items()}
            row["extra_p50_us"] = round(row["robust"]["p50"] - row["plain"]["p50"], 1)
            row["extra_p99_us"] = round(row["robust"]["p99"] - row["plain"]["p99"], 1)
            row["paired_extra_p99_us"] = round(float(np.percentile(
                np.subtract(samples["robust"], samples["plain"]) * 1e-3, 99)), 1)
            out[f"{method}_{data_name}"] = row
            print(f"  (d) {method} {data_name}: {json.dumps(row)}", flush=True)
    return out


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="200 states, fewer timing samples")
    parser.add_argument("--states", type=int, default=None, help="held-out states per scenario")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=REPO / "bench" / "results" / "robust.json")
    parser.add_argument("--cost-only", action="store_true",
                        help="re-measure (d) only, on 200 fresh states, into the existing --out")
    args = parser.parse_args(argv)
    count = args.states or (200 if args.quick else 1000)
    started = time.perf_counter()
    if args.cost_only:
        result = json.loads(args.out.read_text())
        with threadpool_limits(1):
            states = sample_states(get_scenario("paper"), _rng(args.seed, 6), 200).states
            observations = [observe(s, _rng(args.seed, 7, k)) for k, s in enumerate(states)]
            idx, pts, _ = corrupt_batch(np.stack([o.indices for o in observations]),
                                        np.stack([o.points for o in observations]), FAULTS,
                                        _rng(args.seed, 8))
            faulty = [Observation(i.astype(np.uint32), p) for i, p in zip(idx, pts)]
            result["cost"] = cost(observations, faulty, 600 if args.quick else 4000)
        result["cost_machine"] = _machine()
        args.out.write_text(json.dumps(result, indent=2) + "\n")
        print(f"updated the cost in {args.out}")
        return
    result: dict = {"machine": _machine(),
                    "config": {"states": count, "seed": args.seed, "quick": args.quick,
                               "faults": {"outlier_share": FAULTS.outlier_share,
                                          "swap_share": FAULTS.swap_share},
                               "rmse": "sqrt(mean over states and vertices of squared "
                                       "Euclidean error)"},
                    "corrupted": {}, "one_far_point": {}, "blind": {}}
    paper = None
    with threadpool_limits(1):
        for name in SCENARIOS:
            print(f"{name}: rollouts", flush=True)
            gaussian = make_estimator("gaussian", name)
            rolled = rollouts(get_scenario(name), _rng(args.seed, 1, len(name)), count,
                              lambda i, p, g=gaussian: g.estimate_full(Observation(i, p)).mesh,
                              steps=1)
            observations, truths = rolled.observations[0], rolled.states[0]
            result["corrupted"][name], faulty = corrupted(name, observations, truths, args.seed)
            result["one_far_point"][name] = one_far_point(
                name, observations, args.seed,
                ["residual_mlp", "gaussian", "gaussian_student_t", "gaussian_gate_soft2",
                 "gaussian_plain"], count)
            result["blind"][name] = blind(name, rolled, args.seed)
            paper = (observations, faulty) if name == "paper" else paper
        assert paper is not None
        result["cost"] = cost(*paper, 600 if args.quick else 4000)
    result["seconds"] = round(time.perf_counter() - started, 1)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {args.out} ({result['seconds']}s)")


if __name__ == "__main__":
    main()
