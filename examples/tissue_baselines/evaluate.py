"""Measure ``idw`` and ``tps`` on held-out states, beside the built-in ``gaussian`` and
``learned`` (``tissue_estimator.registry.make_estimator``): RMSE, the share of true vertices
inside the 95% ellipse, and time per estimate.

    .venv/bin/python examples/tissue_baselines/evaluate.py [--states 300]

Held-out data: per scenario, ``--states`` initial states from ``default_rng([SEED, scenario
number, 1])`` (a stream calibrate.py does not fit on), one default observation each (40
vertices, sigma 0.02). RMSE = sqrt of the mean over states and vertices of the squared
Euclidean vertex error.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from tissue_contract.observation import Observation  # noqa: E402
from tissue_model.observation import observe  # noqa: E402
from tissue_model.scenarios import get_scenario, sample_states  # noqa: E402

from calibrate import CHI2_95, SCENARIOS, stream  # noqa: E402
from tissue_baselines import _common, idw, tps  # noqa: E402

PLUGINS = {"idw": idw.make, "tps": tps.make}


def mahalanobis(err: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """Squared Mahalanobis distance of each vertex error (..., 2) under (..., 3) (xx, xy, yy);
    a degenerate covariance (a pinned vertex's zero) holds only a zero error."""
    xx, xy, yy = (cov[..., i].astype(np.float64) for i in range(3))
    det = xx * yy - xy ** 2
    ex, ey = err[..., 0].astype(np.float64), err[..., 1].astype(np.float64)
    quad = yy * ex ** 2 - 2 * xy * ex * ey + xx * ey ** 2
    ok = det > 0.0
    zero = np.hypot(ex, ey) < 1e-6
    return np.where(ok, quad / np.where(ok, det, 1.0), np.where(zero, 0.0, np.inf))


def builtins(scenario: str) -> dict:
    try:
        from tissue_estimator.registry import make_estimator
        return {m: make_estimator(m, scenario) for m in ("gaussian", "learned")}
    except Exception as err:  # e.g. a registry that does not yet accept plugin factories
        print(f"  (built-ins skipped: {type(err).__name__}: {err})")
        return {}


def timings(est, observations: list[Observation], full: bool) -> tuple[float, float]:
    call = est.estimate_full if full else est.estimate
    for o in observations[:20]:
        call(o)
    times = []
    for o in observations:
        t = time.perf_counter()
        call(o)
        times.append(time.perf_counter() - t)
    return float(np.median(times) * 1e3), float(np.quantile(times, 0.95) * 1e3)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--states", type=int, default=300)
    args = parser.parse_args()
    for scenario in SCENARIOS:
        rng = stream(scenario, 1)
        states = sample_states(get_scenario(scenario), rng, args.states).states
        observations = [observe(s, rng) for s in states]
        print(f"== {scenario}: {args.states} held-out initial states, 40 points, sigma 0.02")
        t = time.perf_counter()
        estimators = {m: make(scenario) for m, make in PLUGINS.items()}
        print(f"  plugin factories: {(time.perf_counter() - t) * 1e3 / len(PLUGINS):.2f} ms each")
        estimators.update(builtins(scenario))
        for method, est in estimators.items():
            full = [est.estimate_full(o) for o in observations]
            mesh = np.stack([f.mesh for f in full])
            err = (mesh - states).reshape(len(states), -1, 2)
            rmse = np.sqrt((err ** 2).sum(-1).mean())
            mesh_only = np.stack([est.estimate(o) for o in observations])
            assert np.array_equal(mesh_only, mesh) and mesh_only.dtype == np.float32
            assert mesh_only.shape[1:] == (30, 30, 2)
            m2 = mahalanobis(err, np.stack([f.covariance for f in full]).reshape(len(states), -1, 3))
            inside = m2 < CHI2_95
            bands = [inside[:, _common.BAND_OF == b].mean() for b in range(_common.NUM_BANDS)]
            line = (f"  {method:8s} RMSE {rmse:.5f}  in 95% ellipse {inside.mean():.1%} "
                    f"(row bands {min(bands):.1%}-{max(bands):.1%}, 5th pct of states "
                    f"{np.quantile(inside.mean(1), 0.05):.1%}), in 39.3% (1-sigma) ellipse "
                    f"{(m2 < 1).mean():.1%}")
            if method in PLUGINS:
                p50, p95 = timings(est, observations, False)
                f50, f95 = timings(est, observations, True)
                line += (f"\n           estimate {p50:.3f} ms p50 / {p95:.3f} ms p95; "
                         f"estimate_full {f50:.3f} / {f95:.3f} ms")
            print(line)
        # Off the calibrated sensor: other point counts (and blind steps).
        for count in (0, 2, 10, 20, 80):
            rng = stream(scenario, 3)
            obs = [observe(s, rng, num_observed=count) if count else
                   Observation(np.zeros(0, np.uint32), np.zeros((0, 2), np.float32)) for s in states]
            parts = []
            for method in PLUGINS:
                full = [estimators[method].estimate_full(o) for o in obs]
                err = np.stack([f.mesh for f in full]) - states
                m2 = mahalanobis(err, np.stack([f.covariance for f in full]))
                parts.append(f"{method} RMSE {np.sqrt((err ** 2).sum(-1).mean()):.4f} / "
                             f"{(m2 < CHI2_95).mean():.1%} in 95%")
            print(f"  M = {count:2d}: " + "; ".join(parts))


if __name__ == "__main__":
    main()
