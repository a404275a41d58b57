"""A one-step condition read off its two-step twin's run (``tissue_study.twin_prefix``) is the
condition run in a graph of its own: the same episodes, estimates, pulls and report numbers."""
from __future__ import annotations

import json
import shutil

import pytest

from tissue_study.experiment.run import run_experiment
from tissue_record.metrics import EpisodeRecord
from tissue_record.layout import PREFIX_KEY
from tissue_study.twin_prefix import bag_folder, prefix_record, split_plan
from tissue_study.report import recompute_metrics_from_bag, summarise_run, to_dict
from tissue_study.report.text import report_text
from tissue_study.study import (BUDGETS, Condition, STEP_COUNTS, condition_named, conditions,
                                longer_twin)

# ---------------------------------------------------------------- which conditions, which steps


def test_every_single_step_condition_but_the_budgets_has_its_two_step_twin_in_the_study():
    study = conditions()
    twins = {c.name: t.name for c in study if (t := longer_twin(c, study)) is not None}
    # every one-step condition but the oracle's budget points without a two-step run (the
    # 1000-candidate one has one: the larger search's oracle)
    alone = {Condition("oracle", 1, n).name for n in BUDGETS if n != 1000}
    assert twins == {c.name: c.name.replace("_1step", "_2step") for c in study
                     if c.steps == 1 and c.name not in alone}
    assert twins["oracle_1step_1000cand"] == "oracle_2step_1000cand"
    assert twins["residual_mlp_1step_1000cand_samples-32"] == "residual_mlp_2step_1000cand_samples-32"
    assert twins["residual_mlp_1step_objective-mean"] == "residual_mlp_2step_objective-mean"
    assert longer_twin(Condition("oracle", 1, 2000), study) is None
    assert longer_twin(Condition("gaussian", 2), study) is None  # the longest has none
    assert max(STEP_COUNTS) == 2


def test_a_twin_must_differ_in_the_steps_only_and_the_longest_is_chosen():
    among = [Condition("gaussian", 2, fuse="off"), Condition("gaussian", 3),
             Condition("gaussian", 2), Condition("learned", 3)]
    assert longer_twin(Condition("gaussian", 1), among) == Condition("gaussian", 3)
    assert longer_twin(Condition("gaussian", 1, fuse="off"), among) == among[0]
    assert longer_twin(Condition("gaussian", 1, objective="mean"), among) is None


def test_the_plan_reads_a_run_off_its_twin_in_the_same_scenario_only():
    one, two = condition_named("learned_1step"), condition_named("learned_2step")
    plan = [("paper", one), ("paper", two), ("beyond_edge", one)]
    graph_runs, sources = split_plan(plan)
    assert graph_runs == [("paper", two), ("beyond_edge", one)]
    assert sources == {("paper", one): ("paper", two)}


def test_a_prefix_record_keeps_the_first_steps_and_completes_where_the_longer_one_got_that_far():
    full = EpisodeRecord(4, [0.5, 0.8, 0.9], [10, 20, 30], None, 5)
    assert prefix_record(full, 1) == EpisodeRecord(4, [0.5, 0.8], [10, 20], None, 5)
    assert prefix_record(full, 2) == full
    late = EpisodeRecord(4, [0.5, 0.8], [10, 20], "planner silent", 5)  # failed in step 2
    assert prefix_record(late, 1) == EpisodeRecord(4, [0.5, 0.8], [10, 20], None, 5)
    early = EpisodeRecord(4, [0.5], [10], "estimator silent", 5)  # failed in step 1
    assert prefix_record(early, 1) == early
    with pytest.raises(ValueError):
        prefix_record(full, 0)


# ---------------------------------------------------------------- read off against run

EPISODES = 3
SEED = 3
"""Seed 3's first ``paper`` episodes start improvable, so the pulls decide the outcomes."""
SCENARIO = "paper"
ONE, TWO = condition_named("gaussian_1step"), condition_named("gaussian_2step")
"""``gaussian``: estimates with covariances, so calibration is compared as well."""
TIMING = {"stamps", "reset_ns"}


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """The two-step condition with its one-step twin read off it, and the one-step condition
    run in a graph of its own (run_experiment in process; summaries without plots)."""
    root = tmp_path_factory.mktemp("prefix")
    read = run_experiment(root / "read", EPISODES, SEED, [SCENARIO], chosen=[ONE, TWO])
    ran = run_experiment(root / "ran", EPISODES, SEED, [SCENARIO], chosen=[ONE, TWO],
                         prefixes=False, only=[ONE.name])
    return root, read, ran


@pytest.mark.graph
def test_the_one_step_condition_is_written_from_its_twin_with_no_graph_or_bag(runs):
    root, read, _ = runs
    key, source = f"{SCENARIO}/{ONE.name}", f"{SCENARIO}/{TWO.name}"
    assert read[PREFIX_KEY] == {key: source} and read["planned"] == 2
    assert read["exit_codes"] == {source: 0, key: 0}
    folder = root / "read" / key
    assert sorted(p.name for p in folder.iterdir()) == ["metrics.json", "params.yaml"]
    stored = json.loads((folder / "metrics.json").read_text())
    assert stored["steps"] == 1 and stored["extra"][PREFIX_KEY] == TWO.name
    assert bag_folder(folder, stored) == folder / ".." / TWO.name / "bag"
    # Its exposures are recomputed from the twin's bag, as any condition's from its own.
    assert recompute_metrics_from_bag(folder) == [r["exposures"] for r in stored["episode_records"]]


@pytest.mark.graph
def test_read_off_equals_run_episode_for_episode_and_in_every_report_number(runs):
    root, _, ran = runs
    assert PREFIX_KEY not in ran and ran["exit_codes"] == {f"{SCENARIO}/{ONE.name}": 0}
    got, want = (json.loads((root / f / SCENARIO / ONE.name / "metrics.json").read_text())
                 for f in ("read", "ran"))
    assert [{k: v for k, v in r.items() if k not in TIMING} for r in got["episode_records"]] == [
        {k: v for k, v in r.items() if k not in TIMING} for r in want["episode_records"]]
    assert any(r["exposures"][1] != r["exposures"][0] for r in want["episode_records"])
    for key in ("mean_improvement", "success_rate", "episodes_completed", "steps", "method"):
        assert got[key] == want[key], key
    summaries = {f: to_dict(summarise_run(root / f)) for f in ("read", "ran")}
    read_one, ran_one = (summaries[f]["scenarios"][SCENARIO]["conditions"][ONE.name]
                         for f in ("read", "ran"))
    assert read_one == ran_one
    assert read_one["bag"]["rmse_pairs"] == 2 * EPISODES  # the twin's first two observations
    assert read_one["bag"]["pulls"] == EPISODES
    accuracy = [summaries[f]["scenarios"][SCENARIO]["accuracy"][ONE.name] for f in ("read", "ran")]
    assert accuracy[0] == accuracy[1] and accuracy[0][1]["calibration"] is not None
    checks = summaries["read"]["scenarios"][SCENARIO]["consistency"]
    assert checks and all(c["passed"] is not False for c in checks)
    assert "| read off a longer twin | 1 conditions:" in report_text(summarise_run(root / "read"))


@pytest.mark.graph
def test_a_read_off_condition_without_its_twin_says_so_as_an_unreadable_bag(runs, tmp_path):
    root = runs[0]
    shutil.copytree(root / "read" / SCENARIO / ONE.name, tmp_path / "alone" / SCENARIO / ONE.name)
    summary = to_dict(summarise_run(tmp_path / "alone"))
    condition = summary["scenarios"][SCENARIO]["conditions"][ONE.name]
    assert condition["mean_improvement"] is not None  # its records are its own
    assert f"its episodes are {TWO.name}'s first steps" in condition["bag"]["error"]
    assert condition["bag"]["error"].endswith("is missing")
