"""The report's verdict (which estimator to use, and how sure) and its intervals, recomputed
here from the metrics of synthetic runs."""
from __future__ import annotations

import json
import math
import warnings
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from test_report import write_records

from tissue_record.metrics import EpisodeRecord
from tissue_study import report
from tissue_study.report import stats as report_stats
from tissue_study.report.effects import POWER


EPISODES = 60
"""Above stats.JUDGED_FROM_EPISODES: a judged verdict."""


def _write(scen: Path, name: str, method: str, start: np.ndarray, gains: np.ndarray,
           candidates: int = 200) -> None:
    records = [EpisodeRecord(k, [float(e), float(e + g)], [k, k + 1])
               for k, (e, g) in enumerate(zip(start, gains))]
    write_records(scen / name, method, 1, records, candidates)


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """beyond_edge, one step: gaussian and residual_mlp close (a tie), learned clearly below,
    residual_mlp with the planner's default search above, and its 1,000-candidate oracle."""
    run_dir = tmp_path_factory.mktemp("verdict")
    scen = run_dir / "beyond_edge"
    rng = np.random.default_rng(11)
    start = rng.uniform(0.2, 0.7, EPISODES)
    oracle = rng.uniform(0.1, 0.3, EPISODES)
    gains = {"oracle_1step": oracle,
             "gaussian_1step": oracle * 0.9 + rng.normal(0, 0.01, EPISODES),
             "residual_mlp_1step": oracle * 0.9 + rng.normal(0, 0.01, EPISODES),
             "learned_1step": oracle * 0.7,
             "oracle_1step_1000cand": oracle + 0.02,
             "residual_mlp_1step_1000cand_samples-32": oracle * 0.97}
    for name, g in gains.items():
        candidates = 1000 if "1000cand" in name else 200
        _write(scen, name, name.split("_1step")[0], start, g, candidates)
    summary = report.build_report(run_dir)
    return {"dir": run_dir, "summary": summary, "gains": gains,
            "json": json.loads((run_dir / "summary.json").read_text())}


def test_the_verdict_names_the_best_main_condition_and_its_interval(run: dict):
    gains = run["gains"]
    v = run["summary"].scenarios["beyond_edge"].verdict
    assert [row.steps for row in v] == [1, 2]
    one, two = v
    recovery = {n: gains[n].mean() / gains["oracle_1step"].mean()
                for n in ("gaussian_1step", "residual_mlp_1step", "learned_1step")}
    best, second = sorted(recovery, key=recovery.get, reverse=True)[:2]
    assert (one.condition, one.runner_up) == (best, second)
    assert one.n == EPISODES and one.judged
    assert one.recovery == pytest.approx(recovery[best])
    assert (one.candidates, one.samples) == (200, 16)
    # The percentile bootstrap the text names: scipy's, paired, the report's seed and resamples.
    expected = stats.bootstrap((gains[best], gains["oracle_1step"]),
                               lambda a, b, axis=-1: a.mean(axis) / b.mean(axis),
                               paired=True, vectorized=True, method="percentile",
                               n_resamples=report_stats.BOOTSTRAP_RESAMPLES,
                               random_state=np.random.default_rng(report_stats.BOOTSTRAP_SEED))
    assert one.recovery_ci == pytest.approx(list(expected.confidence_interval))
    assert one.recovery_ci_undefined == 0
    # The runner-up: paired t-test, best minus runner-up, and the difference it could detect.
    diff = gains[best] - gains[second]
    assert one.test.pvalue == pytest.approx(stats.ttest_rel(gains[best], gains[second]).pvalue)
    assert one.test.mean_difference == pytest.approx(diff.mean())
    assert one.distinguishable is bool(one.test.pvalue < 0.05)
    sd = diff.std(ddof=1)
    nc = one.detectable / sd * math.sqrt(EPISODES)
    crit = stats.t.ppf(0.975, EPISODES - 1)
    power = stats.nct.sf(crit, EPISODES - 1, nc) + stats.nct.cdf(-crit, EPISODES - 1, nc)
    assert power == pytest.approx(POWER, abs=1e-6)
    assert one.detectable_recovery == pytest.approx(one.detectable / gains["oracle_1step"].mean())
    # What the planner's default search adds, of the paper's oracle and of its own.
    g = one.search
    search = gains["residual_mlp_1step_1000cand_samples-32"]
    assert (g.candidates, g.samples, g.method) == (1000, 32, "residual_mlp")
    assert g.recovery == pytest.approx(search.mean() / gains["oracle_1step"].mean())
    assert g.same_budget_recovery == pytest.approx(
        search.mean() / gains["oracle_1step_1000cand"].mean())
    assert g.paper_search_recovery == pytest.approx(recovery["residual_mlp_1step"])
    assert g.test.pvalue == pytest.approx(
        stats.ttest_rel(search, gains["residual_mlp_1step"]).pvalue)
    assert two.method is None and two.search is None  # no 2-step conditions in this run
    assert run["json"]["scenarios"]["beyond_edge"]["verdict"][0]["condition"] == best


def test_the_verdict_is_on_the_first_screen(run: dict):
    head = (run["dir"] / "report.md").read_text().splitlines()[:40]
    assert "## Verdict" in head
    v = run["summary"].scenarios["beyond_edge"].verdict[0]
    words = next(line for line in head if line.startswith("- `beyond_edge`, 1 step:"))
    assert words.startswith(f"- `beyond_edge`, 1 step: use `{v.method}`")
    assert f"`{v.method}` keeps {100 * v.recovery:.1f}% [" in words
    assert "(200 x 16)" in words and "(1,000 x 32)" in words
    assert f"`{v.runner_up_method}`" in words
    assert f"paired p {v.test.pvalue:.3g}" in words
    assert any(line.startswith("| `beyond_edge` | 1 | 60 |") for line in head)
    assert "- `beyond_edge`, 2 steps: no verdict" in "\n".join(head)


def test_a_short_run_gives_a_provisional_verdict_and_a_degenerate_interval(tmp_path: Path):
    """Ten episodes, most of which the oracle cannot improve: some bootstrap resamples have no
    oracle improvement, so no ratio; the interval is shown as degenerate, without scipy's
    DegenerateDataWarning, and the verdict says it is provisional."""
    scen = tmp_path / "run" / "beyond_edge"
    start = np.full(10, 0.5)
    oracle = np.array([0.2, 0.1] + [0.0] * 8)
    _write(scen, "oracle_1step", "oracle", start, oracle)
    _write(scen, "gaussian_1step", "gaussian", start, oracle * 0.9)
    _write(scen, "learned_1step", "learned", start, oracle * 0.5)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # any warning (scipy's DegenerateDataWarning) fails
        summary = report.build_report(tmp_path / "run")
    v = summary.scenarios["beyond_edge"].verdict[0]
    assert v.method == "gaussian" and not v.judged and v.n == 10
    # resamples of the 8 zero episodes only: about 2000 (8/10)^10 of them
    assert v.recovery_ci is None and 100 < v.recovery_ci_undefined < 300
    row = next(r for r in summary.scenarios["beyond_edge"].leaderboard
               if r.condition == "gaussian_1step")
    assert row.recovery_ci is None and row.recovery_ci_undefined == v.recovery_ci_undefined
    text = (tmp_path / "run" / "report.md").read_text()
    assert "- `beyond_edge`, 1 step: provisional (n = 10 < 50 episodes), `gaussian`" in text
    assert f"[degenerate: {v.recovery_ci_undefined} resamples without oracle improvement]" in text
