"""Fit the covariance tables of ``idw`` and ``tps`` and write ``tissue_baselines/_calibration.py``
(the shipped constants: nothing is fitted at import or in a factory).

    .venv/bin/python examples/tissue_baselines/calibrate.py [--states 2000] [--scan-smoothing]

Per scenario, ``--states`` initial states (``tissue_model.scenarios.sample_states``) from the
calibration stream ``default_rng([SEED, scenario number, 0])``, one default observation each
(``tissue_model.observation.observe``: 40 vertices, sigma 0.02). Per method, row band and
distance bin (``_common``): variance = 95% quantile of the squared vertex error / 5.991, so 95%
of the true vertices of that cell lie inside the isotropic 95% ellipse. Blind steps (the
estimate is the reference): the same by row band, from the states' offsets to the reference.
``evaluate.py`` checks the tables on the held-out stream ``[SEED, scenario number, 1]``.
``--scan-smoothing``: the TPS smoothing scan behind ``tps.SMOOTHING`` (stream ``[SEED, n, 2]``,
1,000 states), then exit.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))  # the package next to this file, installed or not

from tissue_model.observation import observe  # noqa: E402
from tissue_model.scenarios import get_scenario, sample_states  # noqa: E402

from tissue_baselines import _common, idw, tps  # noqa: E402
from tissue_baselines._calibration import DISTANCE_EDGES, ROWS_PER_BAND  # noqa: E402

SEED = 20_251_221
SCENARIOS = ("paper", "beyond_edge")
CHI2_95 = 5.991
METHODS = {"idw": idw.IdwEstimator, "tps": tps.TpsEstimator}
NUM_BINS = len(DISTANCE_EDGES) + 1
PLACEHOLDER = _common.Calibration(np.zeros((_common.NUM_BANDS, NUM_BINS)),
                                  np.zeros(_common.NUM_BANDS))


def stream(scenario: str, purpose: int) -> np.random.Generator:
    return np.random.default_rng([SEED, SCENARIOS.index(scenario), purpose])


def nearest_bins(observation) -> np.ndarray:
    """(NUM_VERTICES,) distance bin of each vertex (as ``Calibration.covariance`` looks it up)."""
    idx, _ = _common.observed(observation)
    nearest = np.sqrt(_common.squared_distances(idx).min(axis=1))
    return np.searchsorted(_common.DISTANCE_EDGES, nearest)


def fit(scenario: str, count: int) -> tuple[dict[str, np.ndarray], np.ndarray, int]:
    rng = stream(scenario, 0)
    states = sample_states(get_scenario(scenario), rng, count).states
    estimators = {m: cls(scenario, PLACEHOLDER) for m, cls in METHODS.items()}
    err2 = {m: np.empty((count, _common.NUM_VERTICES)) for m in METHODS}
    bins = np.empty((count, _common.NUM_VERTICES), dtype=np.intp)
    for n, state in enumerate(states):
        obs = observe(state, rng)
        bins[n] = nearest_bins(obs)
        for m, est in estimators.items():
            err2[m][n] = ((est.estimate(obs) - state) ** 2).sum(-1).reshape(-1)
    band = np.broadcast_to(_common.BAND_OF, bins.shape)
    tables, fewest = {}, bins.size
    for m in METHODS:
        table = np.empty((_common.NUM_BANDS, NUM_BINS))
        for b in range(_common.NUM_BANDS):
            for k in range(NUM_BINS):
                cell = err2[m][(band == b) & (bins == k)]
                fewest = min(fewest, cell.size)
                table[b, k] = np.quantile(cell, 0.95) / CHI2_95
        tables[m] = table
    blind2 = ((states - _common.REFERENCE) ** 2).sum(-1).reshape(count, -1)
    blind = np.array([np.quantile(blind2[:, _common.BAND_OF == b], 0.95) / CHI2_95
                      for b in range(_common.NUM_BANDS)])
    return tables, blind, fewest


def literal(values: np.ndarray, indent: str = "            ") -> str:
    """A tuple literal, five numbers a line (nested for a table)."""
    if values.ndim == 1:
        chunks = [", ".join(f"{v:.4g}" for v in values[i:i + 5]) for i in range(0, len(values), 5)]
        return "(" + (",\n" + indent + " ").join(chunks) + ",)"
    rows = (",\n" + indent).join(literal(row, indent) for row in values)
    return "(\n" + indent + rows + ",\n" + indent[:-4] + ")"


def write(path: Path, count: int, fitted: dict) -> None:
    lines = [
        '"""The covariance tables of ``idw`` and ``tps`` (``_common.Calibration``), written by',
        f"calibrate.py: {count} states per scenario, stream [{SEED}, scenario number, 0], 40",
        "observed vertices, sigma 0.02. Per-axis variance (isotropic), rows: row bands of",
        "ROWS_PER_BAND rows (band 0 = the pinned edge), columns: distance to the nearest observed",
        'vertex binned at DISTANCE_EDGES (grid spacings). Do not edit; rerun calibrate.py."""',
        f"ROWS_PER_BAND = {ROWS_PER_BAND}",
        f"DISTANCE_EDGES = {tuple(DISTANCE_EDGES)}",
        "VARIANCE: dict[str, dict[str, tuple[tuple[float, ...], ...]]] = {",
    ]
    for m in METHODS:
        lines.append(f'    "{m}": {{')
        for scenario in SCENARIOS:
            lines.append(f'        "{scenario}": {literal(fitted[scenario][0][m])},')
        lines.append("    },")
    lines += ["}", "BLIND: dict[str, tuple[float, ...]] = {"]
    for scenario in SCENARIOS:
        lines.append(f'    "{scenario}": {literal(fitted[scenario][1], "        ")},')
    lines.append("}")
    path.write_text("\n".join(lines) + "\n")


def scan_smoothing() -> None:
    values = (0.0, 0.005, 0.01, 0.015, 0.02, 0.025, 0.03, 0.04, 0.05, 0.07, 0.1)
    for scenario in SCENARIOS:
        rng = stream(scenario, 2)
        states = sample_states(get_scenario(scenario), rng, 1000).states
        obs = [observe(s, rng) for s in states]
        row = []
        for value in values:
            tps.SMOOTHING = value
            est = tps.TpsEstimator(scenario, PLACEHOLDER)
            err = np.stack([est.estimate(o) for o in obs]) - states
            row.append(f"{value:g}: {np.sqrt((err ** 2).sum(-1).mean()):.5f}")
        print(f"{scenario} tps RMSE by smoothing: " + ", ".join(row))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--states", type=int, default=2000)
    parser.add_argument("--scan-smoothing", action="store_true")
    args = parser.parse_args()
    if args.scan_smoothing:
        scan_smoothing()
        return
    fitted = {}
    for scenario in SCENARIOS:
        tables, blind, fewest = fit(scenario, args.states)
        fitted[scenario] = (tables, blind)
        print(f"{scenario}: fewest samples in a cell {fewest}")
        for m, table in tables.items():
            print(f"  {m} std by band (rows) x distance bin:\n{np.sqrt(table).round(4)}")
        print(f"  blind std by band: {np.sqrt(blind).round(4)}")
    out = HERE / "tissue_baselines" / "_calibration.py"
    write(out, args.states, fitted)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
