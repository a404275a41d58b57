"""The experiment report: numbers recomputed from synthetic metrics and bags, checks, outputs."""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import matplotlib.image
import numpy as np
import pytest
from rclpy.serialization import serialize_message
from scipy import stats


from tissue_contract.codecs import encode_mesh, encode_pull, encode_target, ns_to_stamp
from tissue_model.exposure import exposure
from tissue_model.physics import nearest_vertex, pull
from tissue_model.scenarios import get_scenario, make_episode
from tissue_record.bag.writer import BagRecorder
from tissue_record.metrics import EpisodeRecord, RunInfo, write_metrics
from tissue_estimator import registry
from tissue_study import report, study


SEED = 0
SCENARIO = get_scenario("paper")
EPISODES = 6
FAILED_EPISODE = 4
MISSED_EPISODE = 1
TOPICS = {"/tissue/mesh_true": "sensor_msgs/msg/PointCloud2",
          "/tissue/mesh_estimate": "sensor_msgs/msg/PointCloud2",
          "/tissue/pull_command": "nav_msgs/msg/Path",
          "/tissue/target": "geometry_msgs/msg/PolygonStamped"}
OFF_SHEET = np.array([0.5, 3.0])
ESTIMATE_SHIFT = np.float32(0.01)
COVARIANCE = np.zeros((30, 30, 3), dtype=np.float32)
COVARIANCE[:15, :, 0] = COVARIANCE[:15, :, 2] = 0.01 ** 2  # the 0.01 error well inside
COVARIANCE[15:, :, 0] = COVARIANCE[15:, :, 2] = 0.002 ** 2  # 5 sigma: outside
CALIBRATION = 0.5
"""Share of true vertices inside the 95% ellipse of COVARIANCE for a shifted estimate."""


def _info(method: str, steps: int, candidates: int = 200) -> RunInfo:
    return RunInfo(scenario=SCENARIO.name, method=method, num_candidates=candidates, steps=steps,
                   seed=SEED, episodes=EPISODES)


def write_bag_condition(folder: Path, method: str, steps: int, failed: int | None = None,
                        missed: int | None = None) -> dict:
    """Run the sheet model offline into a real bag plus metrics.json; returns what was written.

    Pull: grasp the top edge and pull it down (uncovers the target); episode ``missed`` first
    grasps off the sheet; the estimate is the true mesh (oracle, zero covariance) or shifted in
    x with COVARIANCE (covariance fields, as the estimator node publishes them).
    """
    folder.mkdir(parents=True)
    rec = BagRecorder(folder / "bag", TOPICS)
    target = encode_target(SCENARIO.target, ns_to_stamp(1), "tissue")
    rec.write("/tissue/target", 1, serialize_message(target))
    records, rmse = [], []
    t = 10  # bag (receive) time; the stamps below are what pairs messages
    for k in range(EPISODES):
        episode = make_episode(SCENARIO, SEED, k)
        state = episode.state
        record = EpisodeRecord(index=k)
        observations = 1 if k == failed else steps + 1
        for step in range(observations):
            stamp_ns = 10**9 * (k + 1) + step
            stamp = ns_to_stamp(stamp_ns)
            estimate = state if method == "oracle" else state + np.float32([ESTIMATE_SHIFT, 0])
            cov = np.zeros_like(COVARIANCE) if method == "oracle" else COVARIANCE
            for topic, mesh, c in (("/tissue/mesh_true", state, None),
                                   ("/tissue/mesh_estimate", estimate, cov)):
                rec.write(topic, t, serialize_message(encode_mesh(mesh, stamp, "tissue", c)))
                t += 1
            error = estimate.astype(float) - state.astype(float)
            rmse.append(np.sqrt((error ** 2).sum(-1).mean()))
            record.stamps.append(stamp_ns)
            record.exposures.append(exposure(state, SCENARIO.target))
            if k == failed:
                break  # the planner went silent
            # Grasp planned on the estimate; the world grasps the true vertex nearest to it.
            column = 15 if method == "oracle" else 12
            grasp = OFF_SHEET if (k == missed and step == 0) else estimate[29, column].astype(float)
            release = grasp + np.array([0.0, -0.2])
            # The last observation is answered too, but the simulator ignores that pull.
            command = encode_pull(grasp, release, stamp, "tissue")
            rec.write("/tissue/pull_command", t, serialize_message(command))
            t += 1
            vertex, distance = nearest_vertex(state, grasp)
            if step < steps and distance <= 0.05:
                state = pull(state, vertex, release - grasp, episode.relaxation)
        if k == failed:
            record.failed = "/tissue/pull_command silent for 10.0 s"
        records.append(record)
    rec.close()
    write_metrics(folder / "metrics.json", _info(method, steps), records)
    return {"records": records, "rmse": float(np.mean(rmse))}


def write_records(folder: Path, method: str, steps: int, records: list[EpisodeRecord],
                  candidates: int = 200) -> None:
    folder.mkdir(parents=True)
    write_metrics(folder / "metrics.json", _info(method, steps, candidates), records)


def write_synthetic_condition(folder: Path, method: str, steps: int, initial: list[float],
                              gain: float, seed: int, candidates: int = 200) -> None:
    """metrics.json only: the given initial exposures plus random gains of mean ~``gain``."""
    rng = np.random.default_rng(seed)
    finals = [min(1.0, e0 + float(rng.uniform(0, 2 * gain))) for e0 in initial]
    records = [EpisodeRecord(index=k, exposures=[e0, e1], stamps=[k, k + 1])
               for k, (e0, e1) in enumerate(zip(initial, finals))]
    write_records(folder, method, steps, records, candidates)


def write_synthetic_run(run_dir: Path) -> dict:
    """One run folder: bags for three conditions, metrics for five more, three missing.

    Deterministic (seeded episodes and gains), so tests/fixtures/report_golden holds what the
    report makes of it."""
    scen = run_dir / "paper"
    bags = {"oracle_1step": write_bag_condition(scen / "oracle_1step", "oracle", 1),
            "learned_1step": write_bag_condition(scen / "learned_1step", "learned", 1,
                                                 failed=FAILED_EPISODE, missed=MISSED_EPISODE),
            "learned_2step": write_bag_condition(scen / "learned_2step", "learned", 2)}
    initial = [r.exposures[0] for r in bags["oracle_1step"]["records"]]
    for i, (name, method, steps, gain, cand) in enumerate([
            ("naive_1step", "naive", 1, 0.03, 200), ("pca_map_1step", "pca_map", 1, 0.05, 200),
            ("oracle_1step_500cand", "oracle", 1, 0.08, 500),
            ("oracle_1step_2000cand", "oracle", 1, 0.1, 2000)]):
        write_synthetic_condition(scen / name, method, steps, initial, gain, i, cand)
    # The oracle's second step can only add: 1-step exposures plus a little.
    write_records(scen / "oracle_2step", "oracle", 2, [
        EpisodeRecord(r.index, [*r.exposures, min(1.0, r.exposures[-1] + 0.02)], [*r.stamps, -1])
        for r in bags["oracle_1step"]["records"]])
    experiment = {"seed": SEED, "episodes": EPISODES, "scenarios": ["paper", "beyond_edge"],
                  "elapsed_s": {"paper/oracle_1step": 12.5}, "total_elapsed_s": 99.0,
                  "machine": "2 cores, test machine", "started": "2026-01-01T00:00:00"}
    (run_dir / "experiment.json").write_text(json.dumps(experiment))
    return bags


def reported_synthetic_run(run_dir: Path) -> dict:
    """The synthetic run written to ``run_dir`` and reported: its folder, summary.json's
    content and the bags written (this module's and test_report_reproduced's ``run``)."""
    bags = write_synthetic_run(run_dir)
    summary = report.to_dict(report.build_report(run_dir))
    return {"dir": run_dir, "summary": summary, "bags": bags}


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> dict:
    return reported_synthetic_run(tmp_path_factory.mktemp("run"))


def _improvements(folder: Path) -> dict[int, float]:
    data = json.loads((folder / "metrics.json").read_text())
    return {r["index"]: r["exposures"][-1] - r["exposures"][0]
            for r in data["episode_records"] if r["failed"] is None}


def test_build_report_writes_summary_report_and_plots(run: dict):
    run_dir = run["dir"]
    on_disk = json.loads((run_dir / "summary.json").read_text())
    assert on_disk == json.loads(json.dumps(run["summary"]))
    text = (run_dir / "report.md").read_text()
    plots = run["summary"]["scenarios"]["paper"]["plots"]
    kinds = ("scatter_1step", "initial_exposure", "oracle_budget", "episodes")
    assert set(plots.values()) == {f"plots/paper_{kind}.png" for kind in kinds}
    for rel in plots.values():
        assert f"]({rel})" in text
        height, width = matplotlib.image.imread(run_dir / rel).shape[:2]
        assert 200 < width < 2500 and 150 < height < 2500
    assert "learned_2step" in next(t for t in plots if t.startswith("episodes of"))
    assert "Run settings" in text and "2 cores, test machine" in text


def test_summary_numbers_match_a_direct_computation(run: dict):
    scen_dir = run["dir"] / "paper"
    s = run["summary"]["scenarios"]["paper"]
    imp = {c: _improvements(scen_dir / c) for c in s["conditions"]}
    for name, c in s["conditions"].items():
        values = np.array(list(imp[name].values()))
        lo, hi = stats.t.interval(0.95, values.size - 1, loc=values.mean(), scale=stats.sem(values))
        assert c["n"] == values.size
        assert c["mean_improvement"] == pytest.approx(values.mean(), abs=1e-12)
        assert c["ci95"] == pytest.approx([lo, hi], abs=1e-12)
        assert c["success_rate"] == pytest.approx((values > 0.05).mean())
    learned = s["conditions"]["learned_1step"]
    assert learned["failed"] == 1 and learned["n"] == EPISODES - 1
    oracle_mean = np.mean(list(imp["oracle_1step"].values()))
    assert s["conditions"]["naive_1step"]["recovery"] == pytest.approx(
        np.mean(list(imp["naive_1step"].values())) / oracle_mean)
    assert s["conditions"]["oracle_1step_500cand"]["recovery"] is None  # other budget, no recovery
    # Paired: only episodes completed in both, matched by index.
    common = sorted(imp["learned_1step"].keys() & imp["oracle_1step"].keys())
    assert FAILED_EPISODE not in common
    a = [imp["learned_1step"][k] for k in common]
    b = [imp["oracle_1step"][k] for k in common]
    test = next(t for t in s["tests"] if t["a"] == "learned_1step" and t["b"] == "oracle_1step")
    expected = stats.ttest_rel(a, b)
    assert test["n"] == len(common)
    assert test["mean_difference"] == pytest.approx(np.mean(np.subtract(a, b)))
    assert test["statistic"] == pytest.approx(expected.statistic)
    assert test["pvalue"] == pytest.approx(expected.pvalue)
    ind = next(t for t in s["tests"] if t["kind"] == "independent")
    expected = stats.ttest_ind(list(imp["oracle_1step_2000cand"].values()),
                               list(imp["oracle_1step"].values()))
    assert (ind["a"], ind["b"]) == ("oracle_1step_2000cand", "oracle_1step")
    assert ind["pvalue"] == pytest.approx(expected.pvalue) and ind["paper_pvalue"] == 0.835
    names = {t["name"] for t in s["tests"]}
    assert "learned vs naive, 2 step" not in names  # naive_2step missing: no such test
    assert "learned: 2 steps vs 1 step" in names
    oa = s["oracle_analysis"]
    assert [p["num_candidates"] for p in oa["points"]] == [200, 500, 2000]
    assert oa["change_200_to_2000"] == pytest.approx(
        np.mean(list(imp["oracle_1step_2000cand"].values())) / oracle_mean - 1)
    initial = np.array([r.exposures[0] for r in run["bags"]["oracle_1step"]["records"]])
    d = s["distribution"]
    assert d["source"] == "oracle_1step" and d["n"] == EPISODES
    assert d["fully_exposed"] == int((initial == 1.0).sum())
    assert d["improvable"] == int((initial < 0.95).sum())
    assert d["successes_on_improvable"] == sum(
        imp["oracle_1step"][k] > 0.05 for k in range(EPISODES) if initial[k] < 0.95)


def test_recomputed_exposures_equal_the_metrics(run: dict):
    for name, written in run["bags"].items():
        again = report.recompute_metrics_from_bag(run["dir"] / "paper" / name)
        assert again == [r.exposures for r in written["records"]]
        check = next(c for c in run["summary"]["scenarios"]["paper"]["consistency"]
                     if c["check"] == f"{name}: bag reproduces metrics.json exposures")
        assert check["passed"] is True


def test_rmse_and_missed_grasps_from_the_bags(run: dict):
    conds = run["summary"]["scenarios"]["paper"]["conditions"]
    assert conds["oracle_1step"]["rmse"] == 0.0
    assert conds["learned_1step"]["rmse"] == pytest.approx(run["bags"]["learned_1step"]["rmse"],
                                                           rel=1e-12)
    assert conds["learned_1step"]["rmse"] == pytest.approx(0.01, rel=1e-3)
    assert conds["naive_1step"]["rmse"] is None  # no bag
    learned = conds["learned_1step"]["bag"]
    assert learned["missed_grasps"] == 1 and learned["missed_grasp_episodes"] == [MISSED_EPISODE]
    assert learned["pulls"] == EPISODES - 1  # completed episodes only; ignored last pulls neither
    assert learned["missed_episodes_mean_improvement"] == 0.0  # the sheet did not move
    assert conds["learned_2step"]["bag"]["pulls"] == 2 * EPISODES
    assert conds["oracle_1step"]["bag"]["missed_grasps"] == 0


def test_report_text_states_missing_conditions_and_the_paper_inconsistencies(run: dict):
    s = run["summary"]["scenarios"]
    # A run without a plan is measured against the built-ins' study (no installed plugin's).
    builtin = {c.name for c in study.conditions() if registry.is_builtin(c.method)}
    assert set(s["paper"]["missing_conditions"]) == builtin - set(s["paper"]["conditions"])
    assert {"naive_2step", "pca_map_2step", "oracle_1step_1000cand"} <= set(
        s["paper"]["missing_conditions"])
    assert s["beyond_edge"]["conditions"] == {}
    assert "oracle_1step" in s["beyond_edge"]["missing_conditions"]
    text = (run["dir"] / "report.md").read_text()
    for figure in ("44.5%", "203", "-3.1%", "-10.8%", "0.1055", "89/89"):
        assert figure in text
    assert "No condition of this scenario has metrics." in text
    assert "missed grasps" in text and "`learned_1step`: 1 of 5 pulls" in text
    # The paper's consistent figure (its recovery) is not listed as a contradiction.
    assert any("matches its means up to rounding" in t
               for t in run["summary"]["paper_inconsistencies"])


def test_consistency_checks_flag_an_inconsistent_run(run: dict, tmp_path: Path):
    scen = tmp_path / "bad" / "paper"
    initial = [0.5, 0.97, 0.98, 1.0]
    write_synthetic_condition(scen / "oracle_1step", "oracle", 1, initial, 0.2, seed=1)
    write_synthetic_condition(scen / "oracle_2step", "oracle", 2, initial, 0.01, seed=2)
    # Exposure above 1: a success from an unimprovable start.
    write_records(scen / "naive_1step", "naive", 1,
                  [EpisodeRecord(k, [e, 1.08 if e >= 0.95 else e], [k, k + 1])
                   for k, e in enumerate(initial)])
    # Another initial state than the other conditions, and settings that disagree with the name.
    write_synthetic_condition(scen / "pca_map_1step", "naive", 1, [0.4, 0.97, 0.98, 1.0], 0.1, 3)
    # A bag whose metrics were edited afterwards: no longer reproduced.
    shutil.copytree(run["dir"] / "paper" / "oracle_1step", scen / "learned_1step")
    metrics = json.loads((scen / "learned_1step" / "metrics.json").read_text())
    metrics["episode_records"][0]["exposures"][-1] -= 0.001
    (scen / "learned_1step" / "metrics.json").write_text(json.dumps(metrics))
    summary = report.to_dict(report.summarise_run(tmp_path / "bad"))
    checks = {c["check"]: c["passed"] for c in summary["scenarios"]["paper"]["consistency"]}
    assert checks["oracle: 2-step mean improvement >= 1-step"] is False
    assert checks["naive_1step: success rate <= improvable share"] is False
    assert checks["naive_1step: exposures within [0, 1]"] is False
    assert checks["all conditions start from the same initial exposures"] is False
    assert checks["pca_map_1step: recorded method/steps/candidates match the name"] is False
    assert checks["learned_1step: bag reproduces metrics.json exposures"] is False
    assert checks["learned_1step: metrics.json summary matches its episode records"] is False
    assert checks["oracle_1step: success rate <= improvable share"] is True
    assert checks["oracle_1step: metrics.json summary matches its episode records"] is True
    # The good run passes every check.
    assert all(c["passed"] for c in run["summary"]["scenarios"]["paper"]["consistency"])


def test_a_minimal_run_through_the_cli(tmp_path: Path, capsys: pytest.CaptureFixture):
    run_dir = tmp_path / "quick"
    write_synthetic_condition(run_dir / "beyond_edge" / "naive_2step", "naive", 2,
                              [0.3, 0.9, 1.0], 0.1, 0)
    (run_dir / "beyond_edge" / "broken").mkdir()
    (run_dir / "beyond_edge" / "broken" / "metrics.json").write_text("{not json")
    report.main([str(run_dir)])
    assert "wrote" in capsys.readouterr().out
    summary = json.loads((run_dir / "summary.json").read_text())
    s = summary["scenarios"]["beyond_edge"]
    assert list(s["conditions"]) == ["naive_2step"] and "broken" in s["unreadable_conditions"]
    assert s["tests"] == [] and s["oracle_analysis"]["points"] == []
    assert s["distribution"]["source"] == "naive_2step"
    assert s["plots"] == {"initial exposure": "plots/beyond_edge_initial_exposure.png"}
    assert summary["settings"]["seed"] is None  # no experiment.json
    text = (run_dir / "report.md").read_text()
    assert "Against the paper" not in text and "not run" in text
