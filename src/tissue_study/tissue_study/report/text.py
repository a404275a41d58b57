"""report.md from the summary: tables per scenario, then what the data show (see ``paper``)."""
from __future__ import annotations

from tissue_contract.runtime.blas import KernelState
from tissue_record.metrics import IMPROVABLE_BELOW, SUCCESS_THRESHOLD

from ..study import (BUDGETS, STUDY_CANDIDATES, reported_methods, REFERENCE_METHOD, STEP_COUNTS,
                     STUDY_SAMPLES, condition_named, main_condition)
from . import fmt, stats
from .paper import PAPER, observations, paper_comparison, paper_inconsistencies
from .schema import OMITTED, BagStats, Check, RecordedSettings, RunSummary, ScenarioSummary
from .sections import (accuracy_per_step_section, comparisons_section, frames_section,
                       leaderboard_section, missed_section, recovery_section, targets_section,
                       verdict_section)
from .summary import NEAR_FULLY_EXPOSED, SUCCESS_BOUND


def _paper_recovery(name: str) -> tuple[float | None, bool]:
    """The paper's recovery for a condition: printed, else derived from its means."""
    fig = PAPER["conditions"].get(name, {})
    if "recovery" in fig:
        return fig["recovery"], False
    condition = condition_named(name)
    oracle = (PAPER["conditions"].get(main_condition(REFERENCE_METHOD, condition.steps).name, {})
              if condition else {})
    derived = stats.ratio(fig.get("mean_improvement"), oracle.get("mean_improvement"))
    return derived, derived is not None


def _results_section(scenario: str, s: ScenarioSummary) -> list[str]:
    paper = scenario == PAPER["scenario"]
    header = ["estimator", "steps", "mean improvement [95% CI]", "success",
              f"oracle recovery at {fmt.search(STUDY_CANDIDATES, STUDY_SAMPLES)}",
              "completed / failed"]
    if paper:
        header += ["paper: mean", "paper: success", "paper: recovery"]
    rows = []
    methods = reported_methods(c.method for c in s.conditions.values())
    for steps in STEP_COUNTS:
        for method in methods:
            name = main_condition(method, steps).name
            c = s.conditions.get(name)
            row = [method, str(steps)]
            if c:
                row += [f"{fmt.f(c.mean_improvement)}{fmt.ci(c.ci95)}", fmt.pct(c.success_rate),
                        fmt.pct(c.recovery), f"{c.n} / {c.failed}"]
            else:
                row += ["not run", "", "", ""]
            if paper:
                fig = PAPER["conditions"].get(name)
                rec, derived = _paper_recovery(name)
                rec_text = ("" if method == REFERENCE_METHOD
                            else fmt.pct(rec) + (" (derived)" if derived else ""))
                row += ([fmt.f(fig["mean_improvement"]), fmt.pct(fig["success_rate"]), rec_text]
                        if fig else ["not reported", "", ""])
            rows.append(row)
    lines = ["### Results", "",
             f"Improvement = final minus initial exposure; success = improvement > "
             f"{SUCCESS_THRESHOLD}; oracle recovery = mean improvement / the oracle's at the same "
             f"step count; CI from the t-distribution over completed episodes.", ""]
    if paper:
        lines += ["The paper's figures are as printed; 'derived' recoveries are computed from its "
                  "means. `pca_map` is ours, not in the paper.", ""]
    return lines + fmt.table(header, rows)


def _tests_section(s: ScenarioSummary) -> list[str]:
    rows = [[t.name, t.test, f"{t.a} − {t.b}",
             str(t.n) if t.kind == stats.PAIRED else f"{t.n_a} + {t.n_b}",
             fmt.f(t.mean_difference), fmt.f(t.statistic, 3), fmt.p(t.pvalue),
             fmt.p(None if t.paper_pvalue is OMITTED else t.paper_pvalue)] for t in s.tests]
    return (["### Statistics", "",
             "Paired tests use the episodes completed in both conditions, matched by episode "
             "index. 'n/a': undefined (fewer than two values, or identical samples).", ""]
            + fmt.table(["comparison", "test", "difference", "n", "mean difference", "t", "p",
                         "paper p"], rows))


def _oracle_section(scenario: str, s: ScenarioSummary) -> list[str]:
    oa = s.oracle_analysis
    if not oa.points:
        return ["### Oracle analysis", "", "No oracle single-step conditions in this run.", ""]
    rows = [[str(p.num_candidates), p.condition, str(p.n),
             f"{fmt.f(p.mean_improvement)}{fmt.ci(p.ci95)}", fmt.pct(p.success_rate)]
            for p in oa.points]
    lines = ["### Oracle analysis", ""] + fmt.table(
        ["candidates", "condition", "n", "mean improvement [95% CI]", "success"], rows)
    constant = {True: "constant", False: "not constant", None: "n/a"}[oa.success_constant]
    text = (f"Mean improvement changes by {fmt.pct(oa.change_200_to_2000, sign=True)} from "
            f"{STUDY_CANDIDATES} to {max(BUDGETS)} candidates; the success rate is {constant} "
            f"across the budgets present.")
    if scenario == PAPER["scenario"]:
        po = PAPER["oracle_analysis"]
        text += (f" Paper: {fmt.pct(po['change_200_to_2000'], sign=True)}, success constant at "
                 f"{fmt.pct(po['success_rate'])}, independent t-test p = "
                 f"{po['ttest_ind_pvalue_200_vs_2000']}.")
    return lines + [text, ""]


def _distribution_section(scenario: str, s: ScenarioSummary) -> list[str]:
    d = s.distribution
    lines = ["### Episode distribution", ""]
    if d is None:
        return lines + ["No completed episodes.", ""]
    paper = scenario == PAPER["scenario"]
    pd = PAPER["distribution"]
    rows = [
        ["episodes (completed)", str(d.n), str(PAPER["episodes"])],
        ["fully exposed at start (= 1.0)", f"{d.fully_exposed} ({fmt.pct(d.fully_exposed_share)})",
         f"~{fmt.pct(pd['fully_exposed_share'], 0)}"],
        [f"nearly fully exposed (>= {NEAR_FULLY_EXPOSED})", fmt.pct(d.near_fully_exposed_share),
         ""],
        [f"in [{IMPROVABLE_BELOW}, 1.0): neither full nor improvable",
         str(d.between_improvable_and_full), ""],
        [f"improvable (< {IMPROVABLE_BELOW})", f"{d.improvable} ({fmt.pct(d.improvable_share)})",
         f"{pd['improvable_episodes']} ({fmt.pct(pd['improvable_episodes'] / PAPER['episodes'])})"],
        [f"{d.source_method} success on improvable",
         f"{d.successes_on_improvable}/{d.improvable} ({fmt.pct(d.success_on_improvable)})",
         f"{pd['oracle_successes_on_improvable']}/{pd['improvable_episodes']}"],
    ]
    header = ["figure", f"ours (from `{d.source}`)"] + (["paper"] if paper else [])
    return lines + fmt.table(header, [r if paper else r[:2] for r in rows])


def _accuracy_and_outcome_section(s: ScenarioSummary) -> list[str]:
    rows = []
    for method in reported_methods(c.method for c in s.conditions.values()):
        row = [method]
        for steps in STEP_COUNTS:
            c = s.conditions.get(main_condition(method, steps).name)
            bag = c.bag if c else None
            missed = f"{bag.missed_grasps}/{bag.pulls}" if isinstance(bag, BagStats) else "n/a"
            row += [fmt.f(c.rmse) if c else "n/a", fmt.f(c.mean_improvement) if c else "n/a",
                    missed]
        rows.append(row)
    header = ["estimator"] + [f"{h} ({k} step)" for k in STEP_COUNTS
                              for h in ("RMSE", "mean improvement", "missed grasps")]
    return (["### Estimation accuracy and planning outcome", "",
             "RMSE per observation = sqrt of the mean over the 900 vertices of the squared "
             "Euclidean error, averaged over every estimate in the bag paired with the true mesh "
             "of the same stamp. Missed grasps: applied pulls whose grasp point (planned on the "
             "estimate) lies farther than the grasp tolerance from every true vertex, so the "
             "sheet did not move.", ""] + fmt.table(header, rows))


def _consistency_section(s: ScenarioSummary) -> list[str]:
    """One row per kind of check; the per-condition results are in summary.json."""
    mark = {True: "pass", False: "**FAIL**", None: "n/a"}
    groups: dict[str, list[Check]] = {}
    for c in s.consistency:
        groups.setdefault(c.kind, []).append(c)
    rows = []
    for kind, group in groups.items():
        failed = [c for c in group if c.passed is False]
        passed = False if failed else (True if all(c.passed for c in group) else None)
        if group[0].condition is None:
            detail, kind_text = group[0].detail, kind
        else:
            kind_text = f"{kind} (every condition)"
            detail = ("; ".join(f"{c.condition}: {c.detail}" for c in failed) if failed
                      else f"all {len(group)} conditions")
        rows.append([kind_text, mark[passed], detail])
    lines = ["### Consistency checks on our data", ""]
    if not rows:
        return lines + ["Nothing to check.", ""]
    lines += fmt.table(["check", "result", "numbers"], rows)
    bound = [c.condition for c in s.consistency if c.kind == SUCCESS_BOUND and c.condition]
    if bound:
        per = s.conditions
        lines += ["Success rate <= improvable share, per condition: " + "; ".join(
            f"{name} {fmt.pct(per[name].success_rate)} <= "
            f"{fmt.pct(per[name].initial.improvable_share)}" for name in bound) + ".", ""]
    return lines


def _shard_rows(st: RecordedSettings) -> list[list[str]]:
    """Where the run is one shard of a study, or was merged from shards."""
    def runs(shard: dict) -> str:
        n = len(shard.get("runs") or [])
        return f"{n} run{'' if n == 1 else 's'}"

    if isinstance(st.shard, dict):
        return [["shard", f"{st.shard.get('index')} of {st.shard.get('count')}: "
                 f"{runs(st.shard)}; the other shards run the rest of the study "
                 "(`tissue-report --merge` puts them together)"]]
    if not isinstance(st.merged_from, list):
        return []
    rows = [["merged from", f"{len(st.merged_from)} shards (`tissue-report --merge`); total "
             "elapsed is their sum"]]
    machines = {s.get("machine") for s in st.merged_from}
    for s in st.merged_from:
        on = f", on {s.get('machine')}" if len(machines) > 1 else ""
        rows.append([f"shard {s.get('index')} of {s.get('count')}",
                     f"`{s.get('folder')}`: {runs(s)}, {s.get('total_elapsed_s')} s from "
                     f"{s.get('started')}, {s.get('jobs')} at a time{on}"])
    return rows


def _settings_section(summary: RunSummary) -> list[str]:
    st = summary.settings
    total = st.total_elapsed_s
    elapsed = f"{total:.0f} s ({total / 3600:.2f} h)" if isinstance(total, (int, float)) else "n/a"
    rows = [["seed", str(st.seed if st.seed is not None else "n/a")],
            ["episodes per condition", str(st.episodes or "n/a")],
            ["scenarios", ", ".join(summary.scenarios) or "none"],
            ["started", str(st.started or "n/a")],
            ["total elapsed", elapsed],
            ["conditions run concurrently", str(st.jobs or "n/a")],
            ["machine", str(st.machine or "n/a")]]
    if isinstance(st.kernels, dict):
        rows.append(["numerical kernels", _kernels_text(st.kernels)])
    rows += _shard_rows(st)
    if isinstance(st.first_steps_of, dict) and st.first_steps_of:
        rows.append(["read off a longer twin", f"{len(st.first_steps_of)} conditions: their "
                     "episodes are the first steps of their twin's (the same condition with "
                     "more steps, `study.longer_twin`), so they ran once, in the twin's graph "
                     "and bag (experiment.json `first_steps_of`; `tissue-experiment "
                     "--run-every-condition` runs each in a graph of its own)"])
    exit_codes = st.exit_codes if isinstance(st.exit_codes, dict) else {}
    failed = {k: v for k, v in exit_codes.items() if v != 0}
    if failed:
        rows.append(["non-zero exit codes", ", ".join(f"{k}: {v}" for k, v in failed.items())])
    lines = ["## Run settings", ""] + fmt.table(["setting", "value"], rows)
    if isinstance(st.errors, dict) and st.errors:
        lines += ["Failed runs, and why:", ""] + [f"- `{k}`: {v}" for k, v in st.errors.items()]
        lines += [""]
    return lines + _latency_table(summary)


def _kernels_text(state: dict) -> str:
    """experiment.json's ``kernels`` in words (``tissue_contract.runtime.blas.KernelState``)."""
    try:
        return KernelState(**state).summary()
    except TypeError:
        return "n/a (unreadable record)"


def _latency_table(summary: RunSummary) -> list[str]:
    """The loop's latency per stage (``stats.stage_samples``), from the bags' receive times."""
    if not any(row.n for row in summary.latency):
        return []

    def ms(value: float | None) -> str:
        return "n/a" if value is None else f"{value:.1f}"

    rows = [[row.stage, str(row.n), ms(row.p50_ms), ms(row.p90_ms), ms(row.p99_ms)]
            for row in summary.latency]
    lines = (["Loop latency per stage, pooled over every condition's bag (the runner's receive "
              "times; each stage includes a DDS hop to the runner):", ""]
             + fmt.table(["stage", "n", "p50 ms", "p90 ms", "p99 ms"], rows))
    budgets = [b for b in summary.planning_latency if b.latency.n]
    if not budgets:
        return lines
    rows = [[f"{b.candidates} x {b.samples} x {b.samples}", str(len(b.conditions)),
             str(b.latency.n), ms(b.latency.p50_ms), ms(b.latency.p90_ms), ms(b.latency.p99_ms)]
            for b in budgets]
    return (lines + [f"The planner node's estimate -> pull per planning budget (candidates x "
                     f"samples x top_k) on `{budgets[0].method}`'s estimates: its conditions "
                     "that differ from its main ones in the budget only, both scenarios:", ""]
            + fmt.table(["budget", "conditions", "n", "p50 ms", "p90 ms", "p99 ms"], rows))


def _scenario_text(scenario: str, s: ScenarioSummary, plots: dict[str, str]) -> list[str]:
    lines = [f"## Scenario `{scenario}`", ""]
    if s.missing_conditions:
        lines += [f"Not in this run: {', '.join(s.missing_conditions)}.", ""]
    if s.unreadable_conditions:
        lines += ["Unreadable metrics: " + "; ".join(f"{k} ({v})" for k, v in
                                                     s.unreadable_conditions.items()) + ".", ""]
    if not s.conditions:
        return lines + ["No condition of this scenario has metrics.", ""]
    lines += _results_section(scenario, s) + leaderboard_section(s)
    lines += _tests_section(s) + _oracle_section(scenario, s)
    lines += _distribution_section(scenario, s) + _accuracy_and_outcome_section(s)
    lines += recovery_section(s) + accuracy_per_step_section(s) + missed_section(s) + comparisons_section(s)
    lines += frames_section(s)
    lines += _consistency_section(s)
    lines += ["### What the data show", ""]
    lines += [f"- {t}" for t in observations(s)] + [""]
    if scenario == PAPER["scenario"]:
        lines += ["### Against the paper", ""] + [f"- {t}" for t in paper_comparison(s)] + [""]
        lines += ["The paper's own figures are inconsistent:", ""]
        lines += [f"{i}. {t}" for i, t in enumerate(paper_inconsistencies(), 1)] + [""]
    if plots:
        lines += ["### Plots", ""] + [f"![{title}]({path})" + "\n" for title, path in plots.items()]
    return lines


def report_text(summary: RunSummary) -> str:
    """report.md: the run settings, then one section per scenario with its plots."""
    lines = [f"# Main experiment: `{summary.run}`", "",
             f"Success = improvement > {SUCCESS_THRESHOLD}; improvable = initial exposure < "
             f"{IMPROVABLE_BELOW}. Numbers come from the conditions' metrics.json episode records; "
             "RMSE and missed grasps from their bags. All numbers are in summary.json.", ""]
    lines += verdict_section(summary)
    lines += _settings_section(summary) + targets_section(summary)
    for scenario, s in summary.scenarios.items():
        lines += _scenario_text(scenario, s, {} if s.plots is OMITTED else s.plots)
    return "\n".join(lines)
