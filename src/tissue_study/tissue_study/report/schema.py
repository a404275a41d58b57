"""The summary's types. summary.json is ``to_dict`` of a ``RunSummary``: ``dataclasses.asdict``,
where a field holding ``OMITTED`` leaves its key out (as summary.json always has)."""
from __future__ import annotations

from dataclasses import asdict, dataclass, field
from enum import Enum
from typing import Any


class _Omitted(Enum):
    OMITTED = "omitted"


OMITTED = _Omitted.OMITTED
"""A field's value when its key is not in summary.json (an Enum member survives asdict's
deep copy as itself)."""


def to_dict(summary: Any) -> dict[str, Any]:
    """summary.json's content of a summary dataclass."""
    return asdict(summary, dict_factory=lambda pairs: {k: v for k, v in pairs if v is not OMITTED})


@dataclass(frozen=True)
class Definitions:
    success_threshold: float
    improvable_below: float
    fully_exposed: float
    near_fully_exposed: float
    confidence: float


@dataclass(frozen=True)
class RecordedSettings:
    """The run's settings as experiment.json has them (None: not recorded)."""

    seed: Any = None
    episodes: Any = None
    scenarios: Any = None
    started: Any = None
    machine: Any = None
    total_elapsed_s: Any = None
    jobs: Any = None
    elapsed_s: Any = None
    exit_codes: Any = None
    shard: Any = None
    """One shard of a study: ``{"index", "count", "runs"}`` (``tissue_study.shard``)."""
    merged_from: Any = None
    """Merged from shards (``tissue_study.merge``): per shard where and how it ran."""
    # Not in summary.json where experiment.json has none:
    kernels: Any = OMITTED
    """The numerical kernels the study computed with (``KernelState`` as a dict)."""
    errors: Any = OMITTED
    """``{run: one line}``: why each failed run failed, where the study knows."""
    first_steps_of: Any = OMITTED
    """``{run: source run}`` of the runs read off a longer twin (``tissue_study.twin_prefix``)."""


@dataclass(frozen=True)
class InitialExposures:
    """How the episodes' initial exposures fall: fully exposed, improvable."""

    n: int
    fully_exposed: int
    fully_exposed_share: float | None
    near_fully_exposed_share: float | None
    improvable: int
    improvable_share: float | None


@dataclass(frozen=True)
class Histogram:
    edges: list[float]
    counts: list[int]
    note: str


@dataclass(frozen=True)
class Distribution(InitialExposures):
    """A scenario's initial-exposure distribution, from one condition's completed episodes."""

    source: str
    source_method: str
    between_improvable_and_full: int
    successes_on_improvable: int
    success_on_improvable: float | None
    histogram: Histogram


@dataclass(frozen=True)
class UnreadableBag:
    error: str


@dataclass(frozen=True)
class BagStats:
    """What a condition's bag says: estimation error, the pulls' outcomes, the exposure check."""

    rmse: float | None
    rmse_pairs: int
    estimates_unpaired: int
    pulls: int
    missed_grasps: int
    noop_pulls: int
    pulls_not_in_bag: int
    missed_grasp_episodes: list[int]
    grasp_tolerance: float
    unusable_messages: int
    exposures_reproduced: bool
    max_exposure_difference: float | None
    reproduction_error: str | None
    missed_episodes_mean_improvement: float | None | _Omitted = OMITTED
    """Mean improvement on the episodes with a missed grasp (only where there are some)."""
    missed_episodes_oracle_mean_improvement: float | None | _Omitted = OMITTED
    """The oracle's (same step count) on those episodes."""


@dataclass(frozen=True)
class ConditionSummary:
    method: str
    steps: int
    num_candidates: int
    scenario: str
    seed: int
    episodes_requested: int
    episodes_recorded: int
    n: int
    failed: int
    mean_improvement: float | None
    ci95: list[float] | None
    std: float | None
    success_rate: float | None
    successes: int
    recovery: float | None
    """Of the oracle with the same steps and candidates (None: an oracle budget point)."""
    recovery_paper_oracle: float | None
    """Of the paper's-search oracle with the same steps (``recovery`` at its candidates)."""
    initial: InitialExposures
    rmse: float | None
    bag: BagStats | UnreadableBag | None
    """None: the condition has no bag."""


@dataclass(frozen=True)
class TestResult:
    """One t-test of condition a against b; mean_difference is a minus b."""

    name: str
    test: str
    kind: str
    a: str
    b: str
    n: int
    n_a: int
    n_b: int
    mean_difference: float | None
    statistic: float | None
    pvalue: float | None
    paper_pvalue: float | _Omitted = OMITTED


@dataclass(frozen=True)
class OraclePoint:
    condition: str
    num_candidates: int
    n: int
    mean_improvement: float | None
    ci95: list[float] | None
    success_rate: float | None


@dataclass(frozen=True)
class OracleAnalysis:
    points: list[OraclePoint]
    change_200_to_2000: float | None
    success_constant: bool | None


@dataclass(frozen=True)
class Check:
    """A relation that must hold on correct data; passed None: not decidable."""

    check: str
    kind: str
    condition: str | None
    passed: bool | None
    detail: str


@dataclass(frozen=True)
class StepAccuracy:
    """Estimation error and calibration at one observation of the completed episodes (bag)."""

    observation: int
    """0: before the first pull; k: after the k-th pull (the last one plans a pull never applied)."""
    estimates: int
    rmse: float | None
    with_covariance: int
    """Estimates of this observation that carry covariance fields."""
    calibration: float | None
    """Share of true vertices inside the published 95% ellipse; 0.95 is calibrated."""


@dataclass(frozen=True)
class DetectableEffect:
    """Smallest true mean difference a paired t-test detects (two-sided alpha, power) with
    ``episodes`` pairs, from the observed SD of the paired differences."""

    episodes: int
    difference: float | None


@dataclass(frozen=True)
class Comparison:
    """A paired comparison the study asks for: the new estimator against others, fusion on
    against off, the planner objective on against off."""

    group: str
    test: TestResult
    sd_difference: float | None
    detectable: list[DetectableEffect]


@dataclass(frozen=True)
class TargetResult:
    """One target of the study, met or missed with its figure (met None: not decidable)."""

    scenario: str
    target: str
    figure: float | None
    threshold: float
    met: bool | None
    detail: str
    n: int | None = None
    """Episodes the figure stands on (for missed grasps: the fewest of its conditions')."""
    judged: bool = True
    """False: too few episodes to judge (``stats.JUDGED_FROM_EPISODES``), met None."""
    variant: bool = False
    """A non-default condition's figure beside the target it is not judged by."""


@dataclass(frozen=True)
class LeaderRow:
    """One row of the leaderboard (``leaderboard.leaderboard``)."""

    condition: str
    method: str
    planner: str | None
    """An outside planner's name; None: the built-in planner."""
    kind: str
    """``built-in``, ``plugin``, ``outside node`` or ``outside planner``."""
    steps: int
    n: int
    recovery: float | None
    recovery_ci: list[float] | None
    rmse: float | None
    calibration: float | None
    estimate_ms: float | None
    missed_grasps: int | None
    pulls: int | None
    best_builtin: str | None
    """The best built-in estimator's condition at this step count, which ``tests`` compares."""
    tests: list[TestResult]
    """Paired t-tests of this row against the oracle and the best built-in."""
    recovery_ci_undefined: int | _Omitted = OMITTED
    """Bootstrap resamples without a ratio (``stats.ratio_ci``), where there were any: the
    interval is then degenerate (recovery_ci None)."""


@dataclass(frozen=True)
class FramesRow:
    """One row of the frames table (``effects.frame_rows``)."""

    condition: str
    steps: int
    frames: int
    n: int
    recovery: float | None
    rmse: float | None
    """Of the estimates the plans were made on (each observation's last frame)."""
    first_frame_rmse: float | None
    calibration: float | None
    test: TestResult | None
    """Paired t-test of the improvement against the one-frame condition (None for it)."""
    one_frame_recovery: float | None = None
    """The one-frame condition's recovery on this row's episodes (None for it)."""


@dataclass(frozen=True)
class SearchGain:
    """What the planner's default search adds to an estimator (``effects.verdict``)."""

    condition: str
    method: str
    candidates: int
    samples: int
    recovery: float | None
    """Of the paper's-search oracle (STUDY_CANDIDATES candidates), as the main conditions'."""
    recovery_ci: list[float] | None
    recovery_ci_undefined: int
    same_budget_recovery: float | None
    """Of the oracle with the same candidates."""
    paper_search_recovery: float | None
    """The same estimator's main condition's recovery (the paper's search)."""
    test: TestResult | None
    """Paired t-test of the improvement, this search minus the paper's."""


@dataclass(frozen=True)
class VerdictRow:
    """Which estimator to use at one step count, and how sure that is (``effects.verdict``)."""

    steps: int
    candidates: int
    samples: int
    """The search the main conditions plan with (the paper's)."""
    n: int
    judged: bool
    """False: fewer than ``stats.JUDGED_FROM_EPISODES`` episodes (provisional)."""
    condition: str | None
    method: str | None
    recovery: float | None
    recovery_ci: list[float] | None
    recovery_ci_undefined: int
    runner_up: str | None
    runner_up_method: str | None
    runner_up_recovery: float | None
    test: TestResult | None
    """Paired t-test of the improvement, the choice minus the runner-up (the leaderboard's)."""
    sd_difference: float | None
    detectable: float | None
    """Smallest true mean difference that test detects (``effects.detectable_standardised``)."""
    detectable_recovery: float | None
    """The same as a share of the oracle's mean improvement (points of recovery)."""
    distinguishable: bool | None
    """The test's p below ``stats.SIGNIFICANCE`` (None: no test)."""
    search: SearchGain | None


@dataclass(frozen=True)
class ScenarioSummary:
    conditions: dict[str, ConditionSummary]
    missing_conditions: list[str]
    unreadable_conditions: dict[str, str]
    tests: list[TestResult]
    oracle_analysis: OracleAnalysis
    distribution: Distribution | None
    consistency: list[Check]
    accuracy: dict[str, list[StepAccuracy]]
    """Per condition with a readable bag, per observation."""
    comparisons: list[Comparison]
    leaderboard: list[LeaderRow]
    frames: list[FramesRow]
    plots: dict[str, str] | _Omitted = OMITTED
    """Title -> path relative to the run folder of each plot drawn (build_report only)."""
    verdict: list[VerdictRow] = field(default_factory=list)
    """Per step count: which estimator to use, and how sure (``effects.verdict``)."""

    def find_test(self, a: str, b: str, kind: str = "paired") -> TestResult | None:
        return next((t for t in self.tests if t.a == a and t.b == b and t.kind == kind), None)


@dataclass(frozen=True)
class StageLatency:
    """One stage's latency over a run (milliseconds); None where it has no samples."""

    stage: str
    n: int
    p50_ms: float | None
    p90_ms: float | None
    p99_ms: float | None


@dataclass(frozen=True)
class BudgetLatency:
    """The planner node's estimate -> pull at one planning budget (candidates x samples, top_k
    = samples) on one estimator's estimates, pooled over its conditions with that budget."""

    method: str
    candidates: int
    samples: int
    conditions: list[str]
    latency: StageLatency


@dataclass(frozen=True)
class RunSummary:
    run: str
    settings: RecordedSettings
    definitions: Definitions
    paper: dict[str, Any]
    """The paper's figures as printed (``paper.PAPER``)."""
    scenarios: dict[str, ScenarioSummary]
    targets: list[TargetResult]
    paper_inconsistencies: list[str] | _Omitted = OMITTED
    """build_report only."""
    latency: list[StageLatency] = field(default_factory=list)
    """The loop's latency per stage, pooled over every condition's bag (``stats.STAGES``)."""
    planning_latency: list[BudgetLatency] = field(default_factory=list)
    """The planner node's estimate -> pull per planning budget, smallest first."""
