"""The report's sections for the study's later questions (targets, recovery of every condition,
accuracy and calibration per observation, missed grasps, comparisons with the detectable
difference), recomputed here from metrics.json and the bags of a synthetic run."""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from test_report import (CALIBRATION, EPISODES, MISSED_EPISODE, write_bag_condition,
                         write_records, write_synthetic_condition)

from tissue_record.params_file import ESTIMATOR_NODE, PLANNER_NODE, SIM_NODE, node_params
from tissue_record.bag.steplog import StepLog
from tissue_record.metrics import EpisodeRecord
from tissue_study import report
from tissue_study.report import stats as report_stats
from tissue_study.report.summary import NODE_SETTINGS
from tissue_study.report.effects import POWER, POWER_EPISODES, detectable_standardised


BEYOND = 30
"""Episodes of the metrics-only beyond_edge conditions."""


def _improvements(folder: Path) -> dict[int, float]:
    data = json.loads((folder / "metrics.json").read_text())
    return {r["index"]: r["exposures"][-1] - r["exposures"][0]
            for r in data["episode_records"] if r["failed"] is None}


def _gains(folder: Path, method: str, initial: list[float], gains: np.ndarray) -> None:
    records = [EpisodeRecord(k, [e, min(1.0, e + float(g))], [k, k + 1])
               for k, (e, g) in enumerate(zip(initial, gains))]
    write_records(folder, method, 1, records)


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> dict:
    run_dir = tmp_path_factory.mktemp("study")
    paper = run_dir / "paper"
    bags = {name: write_bag_condition(paper / name, method, steps, missed=missed)
            for name, method, steps, missed in [
                ("oracle_1step", "oracle", 1, None),
                ("residual_mlp_1step", "residual_mlp", 1, MISSED_EPISODE),
                ("residual_mlp_2step", "residual_mlp", 2, None)]}
    initial = [r.exposures[0] for r in bags["oracle_1step"]["records"]]
    write_records(paper / "oracle_2step", "oracle", 2, [
        EpisodeRecord(r.index, [*r.exposures, min(1.0, r.exposures[-1] + 0.02)], [*r.stamps, -1])
        for r in bags["oracle_1step"]["records"]])
    for i, (name, method, steps, gain) in enumerate([
            ("learned_1step", "learned", 1, 0.05), ("gaussian_1step", "gaussian", 1, 0.06),
            ("learned_2step", "learned", 2, 0.05), ("gaussian_2step", "gaussian", 2, 0.07),
            ("gaussian_2step_fuse-off", "gaussian", 2, 0.06),
            ("residual_mlp_1step_objective-mean", "residual_mlp", 1, 0.06),
            ("residual_mlp_2step_sensor-faulty", "residual_mlp", 2, 0.05),
            ("residual_mlp_2step_sensor-faulty_robust-off", "residual_mlp", 2, 0.03)]):
        write_synthetic_condition(paper / name, method, steps, initial, gain, 10 + i)
    # beyond_edge: residual_mlp clearly above learned on every episode, below the oracle.
    rng = np.random.default_rng(5)
    start = list(rng.uniform(0.2, 0.8, BEYOND))
    learned = rng.uniform(0.0, 0.1, BEYOND)
    beyond = run_dir / "beyond_edge"
    _gains(beyond / "learned_1step", "learned", start, learned)
    _gains(beyond / "residual_mlp_1step", "residual_mlp", start,
           learned + 0.05 + rng.uniform(0, 0.01, BEYOND))
    _gains(beyond / "oracle_1step", "oracle", start, learned + 0.06)
    with pytest.MonkeyPatch.context() as patch:
        # judged here on this run's 6 and 30 episodes (the report's line is 50: see below)
        patch.setattr(report_stats, "JUDGED_FROM_EPISODES", 6)
        summary = report.to_dict(report.build_report(run_dir))
    return {"dir": run_dir, "summary": summary, "bags": bags}


def test_accuracy_and_calibration_per_observation_from_the_bags(run: dict):
    chi2 = stats.chi2.ppf(0.95, 2)
    for name in ("oracle_1step", "residual_mlp_1step", "residual_mlp_2step"):
        folder = run["dir"] / "paper" / name
        log = StepLog.from_bag(folder / "bag")
        data = json.loads((folder / "metrics.json").read_text())
        got = run["summary"]["scenarios"]["paper"]["accuracy"][name]
        assert [a["observation"] for a in got] == list(range(len(data["episode_records"][0]
                                                                 ["stamps"])))
        for a in got:
            stamps = [r["stamps"][a["observation"]] for r in data["episode_records"]]
            errors = [log.estimates[s].astype(float) - log.true[s].astype(float) for s in stamps]
            rmse = np.mean([math.sqrt((e ** 2).sum(-1).mean()) for e in errors])
            inside = []
            for s, e in zip(stamps, errors):
                xx, xy, yy = (log.covariances[s][..., i].astype(float) for i in range(3))
                det = xx * yy - xy ** 2
                with np.errstate(divide="ignore", invalid="ignore"):
                    m = (yy * e[..., 0] ** 2 - 2 * xy * e[..., 0] * e[..., 1]
                         + xx * e[..., 1] ** 2) / det
                inside.append(np.where(det > 0, m <= chi2, (e == 0).all(-1)))
            assert a["estimates"] == a["with_covariance"] == EPISODES
            assert a["rmse"] == pytest.approx(rmse, abs=1e-12)
            assert a["calibration"] == pytest.approx(np.mean(inside), abs=1e-12)
            assert a["calibration"] == (1.0 if name.startswith("oracle") else CALIBRATION)
    # metrics-only conditions have no bag, so no accuracy entry
    assert "learned_1step" not in run["summary"]["scenarios"]["paper"]["accuracy"]


def test_comparisons_are_paired_tests_with_their_detectable_difference(run: dict):
    s = run["summary"]["scenarios"]["paper"]
    by_pair = {(c["test"]["a"], c["test"]["b"]): c for c in s["comparisons"]}
    assert set(by_pair) == {
        ("residual_mlp_1step", "learned_1step"), ("residual_mlp_1step", "gaussian_1step"),
        ("residual_mlp_1step", "oracle_1step"), ("residual_mlp_2step", "learned_2step"),
        ("residual_mlp_2step", "gaussian_2step"), ("residual_mlp_2step", "oracle_2step"),
        ("gaussian_2step", "gaussian_2step_fuse-off"),
        ("residual_mlp_1step", "residual_mlp_1step_objective-mean"),
        ("residual_mlp_2step", "residual_mlp_2step_sensor-faulty"),
        ("residual_mlp_2step_sensor-faulty", "residual_mlp_2step_sensor-faulty_robust-off")}
    assert by_pair[("gaussian_2step", "gaussian_2step_fuse-off")]["group"] == "fusion"
    assert by_pair[("residual_mlp_2step", "residual_mlp_2step_sensor-faulty")]["group"] == \
        "sensor faults"
    for (a, b), c in by_pair.items():
        ia, ib = (_improvements(run["dir"] / "paper" / n) for n in (a, b))
        common = sorted(ia.keys() & ib.keys())
        x, y = np.array([ia[k] for k in common]), np.array([ib[k] for k in common])
        expected = stats.ttest_rel(x, y)
        assert c["test"]["n"] == len(common)
        assert c["test"]["pvalue"] == pytest.approx(expected.pvalue)
        assert c["test"]["mean_difference"] == pytest.approx((x - y).mean())
        sd = np.std(x - y, ddof=1)
        assert c["sd_difference"] == pytest.approx(sd)
        assert [d["episodes"] for d in c["detectable"]] == list(POWER_EPISODES)
        for d in c["detectable"]:
            n = d["episodes"]
            # At the detectable difference the paired test's power is POWER ...
            nc = d["difference"] / sd * math.sqrt(n)
            crit = stats.t.ppf(0.975, n - 1)
            power = stats.nct.sf(crit, n - 1, nc) + stats.nct.cdf(-crit, n - 1, nc)
            assert power == pytest.approx(POWER, abs=1e-6)
            # ... and it is close to the normal approximation (z_0.975 + z_0.8) sd / sqrt(n).
            normal = (stats.norm.ppf(0.975) + stats.norm.ppf(POWER)) * sd / math.sqrt(n)
            assert d["difference"] == pytest.approx(normal, rel=0.01)
    assert detectable_standardised(1) is None


def test_targets_met_or_missed_with_their_figures(run: dict):
    targets = run["summary"]["targets"]
    by = {(t["scenario"], t["target"]): t for t in targets}
    paper = run["summary"]["scenarios"]["paper"]["conditions"]
    # paper, 2 steps: the best non-oracle recovery among the built-ins' main 2-step conditions;
    # their variants (fusion off) in a row of their own that judges nothing.
    oracle_2 = np.mean(list(_improvements(run["dir"] / "paper" / "oracle_2step").values()))
    recoveries = {n: np.mean(list(_improvements(run["dir"] / "paper" / n).values())) / oracle_2
                  for n, c in paper.items() if c["steps"] == 2 and c["method"] != "oracle"
                  and "sensor-" not in n}  # the faulty sensor's conditions have a target of their own
    main = {n: r for n, r in recoveries.items() if n.endswith("_2step")}
    assert set(recoveries) - set(main) == {"gaussian_2step_fuse-off"}
    t = next(t for k, t in by.items() if k[0] == "paper" and "98.5%" in k[1])  # none failed
    best = max(main, key=main.get)
    assert t["figure"] == pytest.approx(main[best]) and f"`{best}`" in t["detail"]
    assert t["met"] is bool(main[best] >= 0.985) and t["judged"] and not t["variant"]
    assert t["n"] == EPISODES
    variant = targets[targets.index(t) + 1]
    assert variant["variant"] and variant["met"] is None and variant["scenario"] == "paper"
    assert variant["figure"] == pytest.approx(recoveries["gaussian_2step_fuse-off"])
    assert "`gaussian_2step_fuse-off`" in variant["detail"]
    for c in paper.values():  # recovery for every 200-candidate condition
        assert (c["recovery"] is None) == (c["num_candidates"] != 200)
    # Missed grasps of the best estimator: 1 of its 6 + 12 pulls in paper; no bag in beyond_edge.
    missed = {t["scenario"]: t for t in targets if t["target"].startswith("missed grasps")}
    assert missed["paper"]["figure"] == pytest.approx(1 / (EPISODES + 2 * EPISODES))
    assert missed["paper"]["met"] is False
    assert missed["beyond_edge"]["met"] is None and missed["beyond_edge"]["figure"] is None
    # beyond_edge: residual_mlp beats learned at 1 step (p from ttest_rel); no 2-step test.
    beats = [t for t in targets if "beats" in t["target"]]
    ia, ib = (_improvements(run["dir"] / "beyond_edge" / n)
              for n in ("residual_mlp_1step", "learned_1step"))
    p = stats.ttest_rel([ia[k] for k in sorted(ia)], [ib[k] for k in sorted(ia)]).pvalue
    assert beats[0]["figure"] == pytest.approx(p) and beats[0]["met"] is True and p < 0.01
    assert beats[1]["met"] is None
    # The faulty sensor: residual_mlp keeps its paired share of the clean mean improvement.
    faults = {t["scenario"]: t for t in targets if "faulty sensor" in t["target"]}
    clean, faulty = (_improvements(run["dir"] / "paper" / n)
                     for n in ("residual_mlp_2step", "residual_mlp_2step_sensor-faulty"))
    both = sorted(clean.keys() & faulty.keys())
    kept = np.mean([faulty[k] for k in both]) / np.mean([clean[k] for k in both])
    assert faults["paper"]["figure"] == pytest.approx(kept)
    assert faults["paper"]["met"] is bool(kept >= 0.9)
    assert faults["beyond_edge"]["met"] is None
    one = next(t for k, t in by.items() if k[0] == "beyond_edge" and k[1].endswith("1 step")
               and "oracle" in k[1])
    assert one["figure"] == pytest.approx(np.mean(list(ia.values())) / np.mean(list(
        _improvements(run["dir"] / "beyond_edge" / "oracle_1step").values())))


def test_too_few_episodes_leave_the_targets_not_judged(tmp_path: Path):
    """Below stats.JUDGED_FROM_EPISODES a target reads "not judged: n = ..." (met None), not
    met or missed, whatever its figure."""
    scen = tmp_path / "run" / "beyond_edge"
    rng = np.random.default_rng(7)
    start = list(rng.uniform(0.2, 0.8, 10))
    gains = rng.uniform(0.05, 0.1, 10)
    _gains(scen / "oracle_1step", "oracle", start, gains)
    _gains(scen / "residual_mlp_1step", "residual_mlp", start, gains)  # 100%: would be met
    _gains(scen / "learned_1step", "learned", start, gains - 0.04)  # p < 0.01: would be met
    summary = report.build_report(tmp_path / "run")
    judged = [t for t in summary.targets if t.figure is not None]
    assert len(judged) == 2
    assert all(t.met is None and not t.judged and t.n == 10 for t in judged)
    text = (tmp_path / "run" / "report.md").read_text()
    assert text.count("| not judged: n = 10 |") == 2 and "| met |" not in text


def test_report_text_has_the_new_sections(run: dict):
    text = (run["dir"] / "report.md").read_text()
    for heading in ("## Targets", "### Oracle recovery, every condition",
                    "### Accuracy and calibration per step", "### Missed grasps",
                    "### Comparisons: best estimator, fusion, planner objective, sensor faults"):
        assert heading in text
    assert "**missed**" in text and "| met |" in text
    assert "`residual_mlp_1step` | 6 | 1 | 16.7%" in text
    assert "gaussian 2 step: fused vs unfused: RMSE after the first pull" in text
    assert "residual_mlp 2 step: clean vs faulty: mean improvement" in text
    assert "`residual_mlp_1step_objective-mean` | residual_mlp | 1 | default | mean" in text


def test_the_recovery_target_pairs_episodes_so_a_failed_one_does_not_bias_it(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    from tissue_study.report.load import load_condition

    scen = tmp_path / "run" / "paper"
    initial = [0.5, 0.6, 0.7, 0.8]
    records = [EpisodeRecord(k, [e, e + 0.1 * (k + 1)], [k, k + 1]) for k, e in enumerate(initial)]
    write_records(scen / "oracle_2step", "oracle", 2, records)
    # The same gains, but the episode with the largest gain failed.
    failed = [EpisodeRecord(k, list(r.exposures), list(r.stamps)) for k, r in enumerate(records)]
    failed[3] = EpisodeRecord(3, [0.8], [3], failed="/tissue/mesh_estimate silent for 10.0 s")
    write_records(scen / "gaussian_2step", "gaussian", 2, failed)
    kept = report_stats.recovery(load_condition(scen / "gaussian_2step").improvement,
                                 load_condition(scen / "oracle_2step").improvement)
    assert (kept.value, kept.episodes) == (pytest.approx(1.0), 3)
    monkeypatch.setattr(report_stats, "JUDGED_FROM_EPISODES", 3)  # judged on these 3 episodes
    summary = report.summarise_run(tmp_path / "run")
    # One definition: the condition's table shows the target's paired recovery, not the ratio
    # of all-episode means (0.2 / 0.25) it once showed beside it.
    assert summary.scenarios["paper"].conditions["gaussian_2step"].recovery == pytest.approx(1.0)
    target = next(t for t in summary.targets if t.scenario == "paper" and "98.5%" in t.target)
    assert target.figure == pytest.approx(1.0) and target.met is True and target.n == 3


def test_a_condition_whose_params_lack_its_setting_fails_its_check(tmp_path: Path):
    from tissue_record import layout, params_file
    from tissue_study import configure

    scen = tmp_path / "run" / "paper"
    for name, fuse in (("gaussian_2step_fuse-off", True), ("residual_mlp_1step_objective-mean",
                                                           None)):
        write_synthetic_condition(scen / name, name.split("_")[0] if fuse else "residual_mlp",
                                  2 if fuse else 1, [0.5, 0.6], 0.1, 0)
        merged = configure.load_params()
        if fuse is not None:
            node_params(merged, ESTIMATOR_NODE)[configure.FUSE_PARAMETER] = fuse  # wrong
        else:
            node_params(merged, PLANNER_NODE)[configure.OBJECTIVE_PARAMETER] = "mean"
        params_file.write_params(merged, scen / name / layout.PARAMS_FILE)
    checks = {c.check: c.passed for c in report.summarise_run(tmp_path / "run")
              .scenarios["paper"].consistency}
    kind = NODE_SETTINGS
    assert checks[f"gaussian_2step_fuse-off: {kind}"] is False
    assert checks[f"residual_mlp_1step_objective-mean: {kind}"] is True


def test_a_faulty_conditions_params_must_carry_its_faults_and_screen(tmp_path: Path):
    from tissue_record import layout, params_file
    from tissue_study import configure
    from tissue_study import study

    scen = tmp_path / "run" / "paper"
    for name, complete in (("residual_mlp_2step_sensor-faulty", False),
                           ("residual_mlp_2step_sensor-faulty_robust-off", True)):
        write_synthetic_condition(scen / name, "residual_mlp", 2, [0.5, 0.6], 0.1, 0)
        merged = configure.load_params()
        faults = dict(study.SENSOR_FAULTS[study.FAULTY])
        if not complete:
            faults.pop("swap_share")  # a run that forgot one fault
        node_params(merged, SIM_NODE).update(faults)
        if "robust-off" in name:
            node_params(merged, ESTIMATOR_NODE)[configure.ROBUST_PARAMETER] = False
        params_file.write_params(merged, scen / name / layout.PARAMS_FILE)
    checks = {c.check: c.passed for c in report.summarise_run(tmp_path / "run")
              .scenarios["paper"].consistency}
    assert checks[f"residual_mlp_2step_sensor-faulty: {NODE_SETTINGS}"] is False
    assert checks[f"residual_mlp_2step_sensor-faulty_robust-off: {NODE_SETTINGS}"] is True


def test_a_larger_search_is_measured_against_both_oracles(tmp_path: Path):
    """The planner's default search (1,000 candidates x 32 samples) against the paper's
    200-candidate oracle and against the oracle with its own candidates, which gains too."""
    rng = np.random.default_rng(3)
    start = list(rng.uniform(0.2, 0.8, BEYOND))
    base = rng.uniform(0.05, 0.1, BEYOND)
    scen = tmp_path / "run" / "beyond_edge"
    for name, method, candidates, gains in [
            ("oracle_1step", "oracle", 200, base),
            ("oracle_1step_1000cand", "oracle", 1000, base + 0.02),
            ("residual_mlp_1step", "residual_mlp", 200, base - 0.03),
            ("residual_mlp_1step_1000cand_samples-32", "residual_mlp", 1000, base + 0.01)]:
        records = [EpisodeRecord(k, [e, e + float(g)], [k, k + 1])
                   for k, (e, g) in enumerate(zip(start, gains))]
        write_records(scen / name, method, 1, records, candidates)
    summary = report.build_report(tmp_path / "run")
    conds = summary.scenarios["beyond_edge"].conditions
    gain = {name: float(np.mean(g)) for name, g in [
        ("paper", base), ("same", base + 0.02), ("search", base + 0.01), ("small", base - 0.03)]}
    search = conds["residual_mlp_1step_1000cand_samples-32"]
    assert search.recovery_paper_oracle == pytest.approx(gain["search"] / gain["paper"], rel=1e-5)
    assert search.recovery == pytest.approx(gain["search"] / gain["same"], rel=1e-5)
    assert search.recovery_paper_oracle > 1.0 > search.recovery
    small = conds["residual_mlp_1step"]
    assert small.recovery == small.recovery_paper_oracle == pytest.approx(
        gain["small"] / gain["paper"], rel=1e-5)
    assert conds["oracle_1step_1000cand"].recovery is None  # its own reference
    text = (tmp_path / "run" / "report.md").read_text()
    assert ("| `residual_mlp_1step_1000cand_samples-32` | residual_mlp | 1 | default | default | "
            "1000 | 32 | 30 |") in text
    assert "recovery (200-candidate oracle) | recovery (same-budget oracle)" in text


def test_the_planners_time_per_budget_is_the_best_estimators_like_for_like(run: dict):
    """estimate -> pull per planning budget on BEST_METHOD's conditions that differ from its
    main ones in the budget only: not its objective-mean or faulty-sensor ones, no other
    estimator's (which may publish no modes to score samples on)."""
    rows = run["summary"]["planning_latency"]
    assert [(r["method"], r["candidates"], r["samples"]) for r in rows] == [
        ("residual_mlp", 200, 16)]
    assert rows[0]["conditions"] == ["residual_mlp_1step", "residual_mlp_2step"]
    bags = run["bags"]
    stamps = sum(len(r.stamps) for name in rows[0]["conditions"]
                 for r in bags[name]["records"] if r.failed is None)
    assert 0 < rows[0]["latency"]["n"] <= stamps
    assert ("The planner node's estimate -> pull per planning budget (candidates x samples x "
            "top_k) on `residual_mlp`'s estimates") in (run["dir"] / "report.md").read_text()
