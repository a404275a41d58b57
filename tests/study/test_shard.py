"""A study spread over machines: ``tissue-experiment --shard i/n`` runs shard i's part of the
plan, ``tissue-report --merge`` puts the shard folders back together, and the merged run is the
unsharded run (timing aside)."""
from __future__ import annotations

import json
from pathlib import Path

import pytest

from tissue_study.experiment import cli as experiment
from tissue_study import report
from tissue_study.experiment.run import run_experiment
from tissue_study.report import summarise_run, to_dict
from tissue_study.merge import (MergeError, ShardFolder, check_shards, merge_shards, merged_record,
                                read_shard)
from tissue_record.layout import PREFIX_KEY
from tissue_study.twin_prefix import split_plan
from tissue_study.report.text import report_text
from tissue_study.shard import (Shard, assign, expected_cost, parse_shard, run_key, shard_plan,
                                shard_record)
from tissue_study.study import SCENARIO_ORDER, Condition, condition_named, conditions
from tissue_study.report.leaderboard import untimed

# ---------------------------------------------------------------- which runs a shard runs

STUDY = [(s, c) for s in SCENARIO_ORDER for c in conditions()]


@pytest.mark.parametrize("text, shard", [("1/3", Shard(1, 3)), (" 3 / 3 ", Shard(3, 3)),
                                         ("1/1", Shard(1, 1))])
def test_a_shard_is_i_of_n_numbered_from_one(text, shard):
    assert parse_shard(text) == shard and str(shard) == text.replace(" ", "")


@pytest.mark.parametrize("text, says", [("0/3", "numbered 1 to 3"), ("4/3", "numbered 1 to 3"),
                                        ("1/0", "at least 1"), ("3", "not i/n"),
                                        ("-1/2", "not i/n"), ("a/b", "not i/n")])
def test_a_bad_shard_says_what_is_wanted(text, says):
    with pytest.raises(ValueError, match=says):
        parse_shard(text)


@pytest.mark.parametrize("argv, says", [
    (["--shard", "0/2"], "argument --shard: shard 0 of 2: shards are numbered 1 to 2"),
    (["--shard", "half"], "argument --shard: 'half' is not i/n"),
    (["--shard", "2/3", "--scenarios", "paper", "--conditions", "naive_1step", "oracle_1step"],
     "--shard 2/3: the plan has 2 graph run(s)"),
    # naive_1step is read off naive_2step's run (``prefix``): one graph run.
    (["--shard", "2/2", "--scenarios", "paper", "--conditions", "naive_1step", "naive_2step"],
     "--shard 2/2: the plan has 1 graph run(s)"),
])
def test_the_experiment_refuses_a_bad_shard_before_any_graph_starts(argv, says, tmp_path,
                                                                    capsys):
    with pytest.raises(SystemExit) as exit_:
        experiment.main([*argv, "--root", str(tmp_path)])
    assert exit_.value.code == 2 and says in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


def test_the_experiment_passes_its_shard_on_and_names_the_run_after_it(tmp_path, monkeypatch):
    calls = []

    def fake_run(run_dir, *args, shard=None, **kwargs):
        calls.append((run_dir, args, shard))
        return {"exit_codes": {}, "planned": 0, "total_elapsed_s": 0.0}

    monkeypatch.setattr(experiment, "run_experiment", fake_run)
    monkeypatch.setattr(experiment, "build_report", lambda run_dir, **kwargs: None)
    monkeypatch.setattr(experiment.signal, "signal", lambda *args: None)
    experiment.main(["--shard", "2/3", "--root", str(tmp_path), "--episodes", "7"])
    run_dir, args, shard = calls[0]
    assert shard == Shard(2, 3) and args[0] == 7 and run_dir.name.endswith("-shard2of3")


@pytest.mark.parametrize("count", [1, 2, 3, 5, 8, len(STUDY)])
def test_the_shards_split_the_study_disjoint_covering_and_balanced(count):
    shards = assign(STUDY, count, 200)
    assert shards == assign(STUDY, count, 200)  # every machine computes the same split
    assert sorted(i for s in shards for i in s) == list(range(len(STUDY)))
    assert all(s == sorted(s) and s for s in shards)  # plan order, none empty
    costs = [sum(expected_cost(STUDY[i][1], 200) for i in s) for s in shards]
    mean = sum(costs) / count
    assert max(costs) - mean <= max(expected_cost(c, 200) for _, c in STUDY)
    if count <= 5:  # many runs of similar cost: close to the mean (the study's 2-5: <= 2.7%)
        assert max(costs) <= 1.05 * mean
    for i, s in enumerate(shards, 1):
        assert shard_plan(STUDY, Shard(i, count), 200) == [STUDY[k] for k in s]


def test_the_costly_runs_spread_over_the_shards():
    cheap, costly = Condition("naive", 1), Condition("residual_mlp", 2, frames=16)
    plan = [("paper", costly), ("paper", costly)] + [("paper", cheap)] * 6
    assert expected_cost(costly, 50) > 3 * expected_cost(cheap, 50)
    # A split by position (first half, second half) would put both costly runs in shard 1.
    assert [sum(i < 2 for i in s) for s in assign(plan, 2, 50)] == [1, 1]


def test_a_plan_with_fewer_runs_than_shards_is_refused():
    with pytest.raises(ValueError, match="3 shards for 2 run"):
        shard_plan(STUDY[:2], Shard(1, 3), 10)


# ---------------------------------------------------------------- merging shard folders

NAMES = ["oracle_1step", "pca_map_1step", "naive_1step"]  # in the study's order
SCENARIO = "paper"
PLAN = [(SCENARIO, condition_named(n)) for n in NAMES]


def fake_shard(root: Path, shard: Shard, seed: int = 0, runs=None) -> Path:
    """A shard folder as tissue-experiment writes it, with stand-in condition folders."""
    runs = shard_plan(PLAN, shard, 2) if runs is None else runs
    folder = root / f"shard{shard.index}"
    keys = [run_key(*r) for r in runs]
    record = {"seed": seed, "episodes": 2, "scenarios": [SCENARIO], "conditions": {SCENARIO: NAMES},
              "params_sha256": "abc", "elapsed_s": {k: 10.0 + i for i, k in enumerate(keys)},
              "exit_codes": {k: 0 for k in keys}, "machine": f"machine {shard.index}",
              "started": f"2026-01-0{shard.index}T00:00:00", "jobs": 1, "planned": len(keys),
              "total_elapsed_s": 30.0, "shard": shard_record(shard, runs)}
    for key in keys:
        (folder / key / "bag").mkdir(parents=True)
        (folder / key / "metrics.json").write_text(f'{{"run": "{key}"}}')
    (folder / "runner.log").write_text(f"log {shard.index}")
    (folder / "sessions" / f"{SCENARIO}-worker0-1").mkdir(parents=True)
    (folder / "sessions" / f"{SCENARIO}-worker0-1" / "tissue-sim.log").write_text(f"sim {shard.index}")
    (folder / "experiment.json").write_text(json.dumps(record))
    return folder


def test_merging_puts_every_run_and_every_shards_times_into_one_folder(tmp_path, capsys):
    folders = [fake_shard(tmp_path, Shard(i, 2)) for i in (2, 1)]  # any order
    merged = tmp_path / "merged"
    report.main(["--merge", *map(str, folders), "--output", str(merged)])
    assert f"merged 2 shards into {merged}" in capsys.readouterr().out
    record = json.loads((merged / "experiment.json").read_text())
    for shard, key in ((s, k) for s in folders for k in json.loads(
            (s / "experiment.json").read_text())["shard"]["runs"]):
        assert json.loads((merged / key / "metrics.json").read_text()) == {"run": key}
        assert (merged / key / "bag").is_dir()
        # Hard links where the file system allows: no second copy of a study's bags.
        assert (merged / key / "metrics.json").stat().st_ino == (
            shard / key / "metrics.json").stat().st_ino
    assert [(merged / f"runner-shard{i}.log").read_text() for i in (1, 2)] == ["log 1", "log 2"]
    assert [(merged / "sessions" / f"shard{i}" / f"{SCENARIO}-worker0-1" / "tissue-sim.log")
            .read_text() for i in (1, 2)] == ["sim 1", "sim 2"]
    assert list(record["exit_codes"]) == [run_key(*r) for r in PLAN]  # plan order
    assert record["planned"] == 3 and record["total_elapsed_s"] == 60.0
    assert record["machine"] == "machine 1; machine 2" and record["started"] == "2026-01-01T00:00:00"
    assert [(s["index"], s["folder"], s["machine"]) for s in record["merged_from"]] == [
        (1, "shard1", "machine 1"), (2, "shard2", "machine 2")]
    assert "shard" not in record
    text = (merged / "report.md").read_text()
    assert "| merged from | 2 shards" in text
    assert "| shard 2 of 2 | `shard2`: 1 run, 30.0 s from 2026-01-02T00:00:00, 1 at a time, on " \
           "machine 2 |" in text


def _shards(tmp_path: Path, *specs) -> list[ShardFolder]:
    return [read_shard(fake_shard(tmp_path / str(n), *spec)) for n, spec in enumerate(specs)]


@pytest.mark.parametrize("specs, says", [
    (((Shard(1, 2),), (Shard(2, 2), 7)), "not one study: seed is 0 in .* but 7 in"),
    (((Shard(1, 2),),), r"shard\(s\) 2/2 missing: give all 2 shard folders"),
    (((Shard(1, 2),), (Shard(1, 2),)), "are both shard 1/2"),
    (((Shard(1, 2),), (Shard(2, 3),)), "different numbers of shards"),
    (((Shard(1, 2),), (Shard(2, 2), 0, PLAN)), f"{run_key(*PLAN[0])} is in shard 1/2 .* and "
                                               "in shard 2/2"),
    (((Shard(1, 2), 0, PLAN[:1]), (Shard(2, 2), 0, PLAN[1:2])),
     f"no shard ran {run_key(*PLAN[2])}"),
])
def test_shards_that_are_not_one_complete_study_are_refused(tmp_path, specs, says):
    with pytest.raises(MergeError, match=says):
        check_shards(_shards(tmp_path, *specs))


def test_a_refused_merge_writes_nothing_and_tissue_report_says_why(tmp_path, capsys):
    one = fake_shard(tmp_path / "a", Shard(1, 2))
    two = fake_shard(tmp_path / "b", Shard(2, 2), seed=1)
    with pytest.raises(SystemExit) as exit_:
        report.main(["--merge", str(one), str(two), "--output", str(tmp_path / "merged")])
    assert exit_.value.code == 2 and "not one study: seed" in capsys.readouterr().err
    assert not (tmp_path / "merged").exists()
    (one / "experiment.json").write_text("{}")  # an unsharded run folder
    with pytest.raises(MergeError, match="records no shard"):
        merge_shards([one, two], tmp_path / "merged")
    with pytest.raises(SystemExit):
        report.main(["--merge", str(one)])  # no --output
    assert "--output" in capsys.readouterr().err
    good = [fake_shard(tmp_path / "c", Shard(i, 2)) for i in (1, 2)]
    with pytest.raises(MergeError, match="exists and is not an empty folder"):
        merge_shards(good, good[0])


def test_the_merged_record_sums_times_only_where_every_shard_has_one(tmp_path):
    shards = _shards(tmp_path, (Shard(1, 2),), (Shard(2, 2),))
    shards[1].record.pop("total_elapsed_s")
    assert merged_record(shards)["total_elapsed_s"] is None


# ---------------------------------------------------------------- sharded equals unsharded

EPISODES = 2
SEED = 3
"""Seed 3's first two ``paper`` episodes start improvable (exposure 0.52 and 0.80), so the pulls
decide the outcomes compared (seed 0's first two in ``beyond_edge`` start fully exposed)."""
RUN_NAMES = NAMES + ["naive_2step"]
"""naive_1step is read off naive_2step (``prefix``): three graph runs, and one run that a shard
writes beside its twin."""
RUN_PLAN = [(SCENARIO, condition_named(n)) for n in RUN_NAMES]
GRAPH_PLAN, SOURCES = split_plan(RUN_PLAN)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """The same tiny study unsharded and as two shards (run_experiment in process: the CLI's
    start-up and plots cost about 15 s a shard under load; its --shard wiring is tested
    above), merged with merge_shards; summaries without plots (the numbers of summary.json)."""
    root = tmp_path_factory.mktemp("shards")
    chosen = [c for _, c in RUN_PLAN]
    run_experiment(root / "whole", EPISODES, SEED, [SCENARIO], jobs=1, chosen=chosen)
    for i in (1, 2):
        run_experiment(root / f"shard{i}", EPISODES, SEED, [SCENARIO], jobs=1, chosen=chosen,
                       shard=Shard(i, 2))
    merge_shards([root / "shard1", root / "shard2"], root / "merged")
    return root, {f: summarise_run(root / f) for f in ("whole", "shard1", "shard2", "merged")}


RECORD_TIMING = {"stamps", "reset_ns"}
"""Episode record fields from the clock (the simulator's stamps, the reset's receive time)."""
EXTRA_TIMING = {"warm_up_tries", "startup_s"}
"""How many warm-up episodes the loop took to answer and when each start-up phase was done:
start-up timing, not outcome."""


def _outcomes(metrics: dict) -> dict:
    """metrics.json less its timing fields."""
    records = [{k: v for k, v in r.items() if k not in RECORD_TIMING}
               for r in metrics["episode_records"]]
    extra = {k: v for k, v in metrics["extra"].items() if k not in EXTRA_TIMING}
    return {**metrics, "episode_records": records, "extra": extra}


@pytest.mark.graph
def test_each_shard_ran_its_part_and_recorded_the_full_plan(runs):
    runs, summaries = runs
    parts = []
    for i in (1, 2):
        record = json.loads((runs / f"shard{i}" / "experiment.json").read_text())
        assert record["conditions"] == {SCENARIO: RUN_NAMES}
        graph_runs = shard_plan(GRAPH_PLAN, Shard(i, 2), EPISODES)
        assert record["shard"]["runs"] == [run_key(*r) for r in RUN_PLAN if r in graph_runs
                                           or SOURCES.get(r) in graph_runs]
        assert list(record["exit_codes"]) == record["shard"]["runs"]
        parts.append(record["shard"]["runs"])
        n = len(parts[-1])
        assert (f"| shard | {i} of 2: {n} run{'s' * (n > 1)}; the other shards"
                in report_text(summaries[f"shard{i}"]))
    assert sorted(parts[0] + parts[1]) == sorted(run_key(*r) for r in RUN_PLAN)


@pytest.mark.graph
def test_the_merged_shards_equal_the_unsharded_run(runs):
    runs, summaries = runs
    whole, merged = (to_dict(summaries[f]) for f in ("whole", "merged"))
    assert merged["settings"]["seed"] == whole["settings"]["seed"] == SEED
    records = [json.loads((runs / f / "experiment.json").read_text()) for f in ("whole", "merged")]
    for key in ("seed", "episodes", "scenarios", "conditions", "params_sha256"):
        assert records[0][key] == records[1][key], key
    assert records[0]["exit_codes"] == records[1]["exit_codes"] == {run_key(*r): 0 for r in RUN_PLAN}
    assert records[0][PREFIX_KEY] == records[1][PREFIX_KEY] == {
        f"{SCENARIO}/naive_1step": f"{SCENARIO}/naive_2step"}
    assert len(merged["settings"]["merged_from"]) == 2
    assert set(merged["scenarios"][SCENARIO]["conditions"]) == set(RUN_NAMES)
    timing = {"run", "settings", "latency", "planning_latency"}  # the folder's name, the clock, receive times
    assert set(merged) == set(whole) and {"scenarios", "targets"} < set(whole) - timing
    for key in set(whole) - timing:
        assert untimed(merged)[key] == untimed(whole)[key], key
    improvements = {}
    for name in RUN_NAMES:
        got, want = (json.loads((runs / f / SCENARIO / name / "metrics.json").read_text())
                     for f in ("merged", "whole"))
        assert len(got["episode_records"]) == EPISODES
        assert _outcomes(got) == _outcomes(want)
        improvements[name] = [r["exposures"][-1] - r["exposures"][0] for r in got["episode_records"]]
    assert all(gain > 0.05 for gain in improvements["oracle_1step"])  # the pulls did something
    assert "| merged from | 2 shards" in report_text(summaries["merged"])
