"""The study's definition: its conditions, their names and order, the planning budgets and the
scenario order. Plain data; nothing from the runner, no rclpy.

The experiment runs these conditions and the report reads them back by name, so a condition's
identity (method, steps, candidates) is this typed value, never a name taken apart.
"""
from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, replace

from tissue_estimator.registry import METHODS, builtin_methods, fusing_methods
from tissue_model.scenarios import SCENARIOS
from tissue_planner.config import (DEFAULT_CANDIDATES as PLANNER_CANDIDATES,
                                   DEFAULT_SAMPLES as PLANNER_SAMPLES, PAPER_CANDIDATES,
                                   PAPER_SAMPLES)
from tissue_planner.planner import PlannerConfig


STUDY_CANDIDATES = PAPER_CANDIDATES
"""The paper's planning budget: candidate pulls per step in the main conditions (set
explicitly: the planner node's own default is the larger search, SEARCH_CANDIDATES)."""
BUDGETS = (500, 1000, 2000)
"""The oracle analysis' larger budgets (single step), beside STUDY_CANDIDATES."""
STEP_COUNTS = (1, 2)
SCENARIO_ORDER = tuple(SCENARIOS)
"""Scenarios in the order they run and are reported: the paper's first."""
REFERENCE_METHOD = "oracle"
"""The estimator the others are measured against (it passes the true mesh on)."""
PAPER_METHOD = "learned"
"""The paper's estimator."""
BEST_METHOD = "residual_mlp"
"""The estimator the study puts forward: the planner objective is compared on it, its missed
grasps are a target, and it is t-tested against BEST_TESTED_AGAINST."""
BEST_TESTED_AGAINST = (PAPER_METHOD, "gaussian", REFERENCE_METHOD)
"""The estimators BEST_METHOD is t-tested against (the report's "best estimator" group)."""
PAPER_TESTED_AGAINST = (REFERENCE_METHOD, "naive", "pca_map")
"""The estimators PAPER_METHOD is t-tested against, in summary.json's order; report.md puts
the tests in words in METHOD_ORDER's."""
FUSING_METHODS = fusing_methods()
"""The estimators that fuse executed pulls (their registration's ``fuses``,
``tissue_estimator.registry``): their two-step conditions run with fusion on
(the main condition, the node's ``fuse_pulls`` default) and off (``FUSE_OFF``)."""
FUSE_ON, FUSE_OFF = "on", "off"
"""``Condition.fuse`` values: the estimator node's ``fuse_pulls`` true / false."""
STUDY_OBJECTIVES = ("expected", "mean")
"""``Condition.objective`` values (the planner node's ``objective`` parameter): the expected
exposure over posterior samples (on) and the exposure of the posterior mean (off, today's)."""
OBJECTIVE_STEPS = STEP_COUNTS
"""The step counts at which the objective conditions run."""
DEFAULT_OBJECTIVE = PlannerConfig().objective
"""The planner node's default objective, which every condition that sets none plans with."""
STUDY_SAMPLES = PAPER_SAMPLES
"""``num_samples`` and ``top_k`` of every condition that sets no ``samples`` (the main ones),
set explicitly: the paper-setting search, against which the planner node's default search
(SEARCH_SAMPLES) is compared."""
FAULTY = "faulty"
"""``Condition.sensor`` of the corrupted-observation conditions (None: a clean sensor)."""
SENSOR_FAULTS: dict[str, dict[str, float]] = {
    FAULTY: {"outlier_share": 0.1, "swap_share": 0.1, "blind_probability": 0.1}}
"""Sensor name -> the simulator's fault parameters it sets (issue 10's study setting)."""
CAMERA_ON = "on"
"""``Condition.camera`` of the camera-sensor conditions (the simulator's ``camera`` true)."""
ROBUST_ON, ROBUST_OFF = "on", "off"
"""``Condition.robust`` values: the estimator node's ``robust`` true / false."""
FAULT_STEPS = 2
"""The step count of the corrupted-observation conditions."""
FRAME_COUNTS = (4, 16)
"""Frames per observation (the simulator as a camera, ``frames_per_step``) BEST_METHOD also
runs with, at every step count: the recursive filter's gain from more frames of each state,
against its main conditions (one frame, the paper's setting)."""
FRAME_EPISODES = 30
"""Episodes of the frames conditions at most (the study's first ones): each frame is a trip
through the estimator, the runner and the bag, so 16 frames per observation cost several times
a one-frame condition's time per episode; the main job's time budget sets this (BENCHMARKS.md
has the figures)."""
SEARCH_CANDIDATES, SEARCH_SAMPLES = PLANNER_CANDIDATES, PLANNER_SAMPLES
"""The planner node's default search, which BEST_METHOD also runs with: 1,000 candidates, each
of the 32 best on the mean scored on 32 posterior samples (``Condition.samples``), the knee of
recovery against plan time in process (BENCHMARKS.md, "Planning budgets"), against the paper's
search of the main conditions."""

_ROLE_ORDER = (REFERENCE_METHOD, PAPER_METHOD, "pca_map", "naive")


def study_order(methods: Sequence[str]) -> tuple[str, ...]:
    """``methods`` in the study's order: the reference first, then the paper's estimator, the
    others as ``tissue_estimator.registry.METHODS`` has them (ours, the baseline, plugins), then
    any method the registry lacks (an outside node's, a broken plugin's) by name."""
    rank = {m: i for i, m in enumerate(dict.fromkeys((*_ROLE_ORDER, *METHODS)))}
    return tuple(sorted(dict.fromkeys(methods), key=lambda m: (rank.get(m, len(rank)), m)))


METHOD_ORDER = study_order(METHODS)
"""``tissue_estimator.registry.METHODS`` in the study's order."""


def reported_methods(present: Iterable[str]) -> tuple[str, ...]:
    """The estimators a report's per-method tables list: every built-in (a missing one shows
    as not run) and every other method of the run (``present``), in the study's order; so a
    plugin installed on this machine but not in the run adds no row."""
    return study_order([*builtin_methods(), *present])


@dataclass(frozen=True)
class Condition:
    """One condition of the study: how the graph is set up for all its episodes."""

    method: str
    steps: int
    num_candidates: int = STUDY_CANDIDATES
    fuse: str | None = None
    """Fusion of executed pulls in the estimator (``FUSE_ON`` | ``FUSE_OFF``), where the
    condition sets it (None: the node's default)."""
    objective: str | None = None
    """Planner objective (one of ``STUDY_OBJECTIVES``), where the condition sets it (None: the
    node's default)."""
    sensor: str | None = None
    """A key of ``SENSOR_FAULTS``: the simulator corrupts its observations so (None: clean)."""
    robust: str | None = None
    """The estimator's screen of inconsistent points (``ROBUST_ON`` | ``ROBUST_OFF``), where
    the condition sets it (None: the node's default)."""
    samples: int | None = None
    """The planner's ``num_samples`` and ``top_k`` (posterior samples, and the candidates
    scored on them), where the condition sets other than STUDY_SAMPLES (None: STUDY_SAMPLES)."""
    planner: str | None = None
    """An outside planner node's name (``tissue-experiment --planner-name``) that plans
    instead of the built-in planner (None: the built-in)."""
    frames: int | None = None
    """Frames the simulator publishes per observation (the runner's ``frames_per_step``),
    where the condition sets it (None: one, the paper's setting)."""
    observed: int | None = None
    """Vertices the simulator observes per step (its ``num_observed``), where the condition
    sets other than the paper's 40 (the sensing sweep, ``tissue_study.sweep``)."""
    noise: float | None = None
    """The observation noise std (the simulator's ``noise_std``, which the estimator assumes
    too), where the condition sets other than the paper's 0.02 (the sensing sweep)."""
    camera: str | None = None
    """``CAMERA_ON``: the simulator's camera-like sensor (its ``camera``; None: the paper's
    sensor, vertices drawn from all 900)."""

    @property
    def search_samples(self) -> int:
        """The planner's ``num_samples`` and ``top_k`` the condition plans with: its
        ``samples``, else STUDY_SAMPLES."""
        return STUDY_SAMPLES if self.samples is None else self.samples

    @property
    def name(self) -> str:
        """The condition's folder and table name, e.g. ``pca_map_2step``,
        ``oracle_1step_2000cand``, ``gaussian_2step_fuse-off``,
        ``residual_mlp_1step_objective-mean``, ``residual_mlp_2step_sensor-faulty_robust-off``,
        ``residual_mlp_2step_1000cand_samples-32``,
        ``gaussian_1step_observed-10_noise-0.05_camera-on``."""
        name = f"{self.method}_{self.steps}step"
        if self.num_candidates != STUDY_CANDIDATES:
            name += f"_{self.num_candidates}cand"
        for key in ("fuse", "objective", "sensor", "robust", "samples", "planner", "frames",
                    "observed", "noise", "camera"):
            if getattr(self, key) is not None:
                name += f"_{key}-{getattr(self, key)}"
        return name


def condition_episodes(condition: Condition, episodes: int) -> int:
    """How many of the study's ``episodes`` a condition runs: its first FRAME_EPISODES with
    more frames per observation, else all."""
    return min(episodes, FRAME_EPISODES) if condition.frames is not None else episodes


def main_condition(method: str, steps: int) -> Condition:
    """The paper's setting for an estimator and a step count (STUDY_CANDIDATES candidates)."""
    return Condition(method, steps)


ORACLE_BASELINE = main_condition(REFERENCE_METHOD, 1)
"""The oracle analysis' STUDY_CANDIDATES point: the main single-step oracle condition."""


def budget_conditions() -> list[Condition]:
    """The oracle analysis' points, smallest budget (ORACLE_BASELINE) first."""
    return [ORACLE_BASELINE] + [Condition(REFERENCE_METHOD, 1, n) for n in BUDGETS]


def fusion_conditions() -> list[tuple[Condition, Condition]]:
    """(fused, unfused) two-step pairs of the estimators that fuse: the main condition (the
    node's default, fusion on) and the same with ``fuse_pulls`` false."""
    steps = max(STEP_COUNTS)
    return [(main_condition(m, steps), Condition(m, steps, fuse=FUSE_OFF))
            for m in METHOD_ORDER if m in FUSING_METHODS]


def objective_conditions() -> list[tuple[Condition, Condition]]:
    """(default, other) pairs of BEST_METHOD per step count: its main condition, which plans
    with DEFAULT_OBJECTIVE, against each other objective of ``STUDY_OBJECTIVES`` set explicitly (a
    condition repeating the default would only rerun the main one)."""
    return [(main_condition(BEST_METHOD, s), Condition(BEST_METHOD, s, objective=o))
            for s in OBJECTIVE_STEPS for o in STUDY_OBJECTIVES if o != DEFAULT_OBJECTIVE]


def fault_conditions() -> list[tuple[Condition, Condition]]:
    """(a, b) pairs of BEST_METHOD at FAULT_STEPS on a faulty sensor: its clean main condition
    against the same on the ``FAULTY`` sensor (what the faults cost, the robust screen on, the
    node's default), and that against the screen off (what the screen buys)."""
    clean = main_condition(BEST_METHOD, FAULT_STEPS)
    faulty = Condition(BEST_METHOD, FAULT_STEPS, sensor=FAULTY)
    return [(clean, faulty), (faulty, Condition(BEST_METHOD, FAULT_STEPS, sensor=FAULTY,
                                                robust=ROBUST_OFF))]


def search_conditions() -> list[tuple[Condition, Condition]]:
    """(paper's, larger) pairs of BEST_METHOD per step count: its main condition against the
    same with SEARCH_CANDIDATES candidates and SEARCH_SAMPLES samples (the planner's default)."""
    return [(main_condition(BEST_METHOD, s),
             Condition(BEST_METHOD, s, SEARCH_CANDIDATES, samples=SEARCH_SAMPLES))
            for s in STEP_COUNTS]


def frame_conditions() -> list[tuple[Condition, Condition]]:
    """(one frame, K frames) pairs of BEST_METHOD per step count and K of FRAME_COUNTS."""
    return [(main_condition(BEST_METHOD, s), Condition(BEST_METHOD, s, frames=k))
            for k in FRAME_COUNTS for s in STEP_COUNTS]


def same_budget_oracle(condition: Condition) -> Condition:
    """The oracle a condition's recovery is measured against: at its step count and with its
    candidates (the oracle gains from more candidates too)."""
    return Condition(REFERENCE_METHOD, condition.steps, condition.num_candidates)


def conditions(estimators: Sequence[str] | None = None,
               extra: Sequence[Condition] = ()) -> list[Condition]:
    """The study's conditions, in the order they run and are reported: the main ones, then
    ``extra`` (outside nodes'), fusion off, the planner objective, the faulty sensor, the larger
    search and its oracles, more frames per observation, then the oracle's larger budgets.

    ``estimators``: only these estimators' conditions (``tissue-experiment --estimators``), the
    oracle's main ones always among them so recovery is defined, and BEST_METHOD's further
    conditions where it is chosen; no oracle budgets. None: every registered estimator."""
    methods = METHOD_ORDER if estimators is None else study_order(
        [REFERENCE_METHOD, *estimators])
    main = [main_condition(m, s) for s in STEP_COUNTS for m in methods]
    fusion = [off for on, off in fusion_conditions() if on.method in methods]
    best = BEST_METHOD in methods
    objective = [other for _, other in objective_conditions()] if best else []
    faults = [b for _, b in fault_conditions()] if best else []
    search = [larger for _, larger in search_conditions()] if best else []
    frames = [more for _, more in frame_conditions()] if best else []
    budgets = budget_conditions()[1:] if estimators is None else []
    # the search's own oracles (its candidates, each step count) that the budgets lack
    oracles = [o for o in dict.fromkeys(same_budget_oracle(c) for c in search)
               if o not in budgets]
    return main + list(extra) + fusion + objective + faults + search + oracles + frames + budgets


def condition_names() -> list[str]:
    return [c.name for c in conditions()]


def condition_named(name: str) -> Condition | None:
    """The study's condition of that name, None for a name the study does not define."""
    return next((c for c in conditions() if c.name == name), None)


def condition_of_run(name: str, method: str, steps: int, num_candidates: int) -> Condition | None:
    """The condition a run folder of that name holds, whose runner recorded that method, step
    count and candidates: the study's own, else a main condition of an estimator the study does
    not define (a plugin installed since, an outside node) or one of an outside planner
    (``Condition.planner``); None if the name is none of these."""
    known = condition_named(name)
    if known is not None:
        return known
    main = Condition(method, steps, num_candidates)
    if name == main.name:
        return main
    planner = name.removeprefix(main.name + "_planner-")
    return replace(main, planner=planner) if planner != name and planner.isidentifier() else None


def longer_twin(condition: Condition, among: Sequence[Condition]) -> Condition | None:
    """The condition of ``among`` that is ``condition`` with more steps (the most steps, where
    several are), None if there is none.

    Its episodes' first ``condition.steps`` steps are ``condition``'s episodes, step for step:
    the planner is myopic (a plan depends on the estimate it answers, its candidates drawn from
    a seed keyed by that estimate, never on the steps left), the estimator's state on the
    episode's observations and pulls so far, and the simulator's draws (initial state, noise,
    sensor faults) on the seed, the episode and the step. So the experiment reads such a
    condition off its twin's run instead of running it (``tissue_study.twin_prefix``);
    ``tests/study/test_twin_prefix.py`` runs both ways through the graph and compares.
    """
    twins = [c for c in among if c.steps > condition.steps and replace(c, steps=condition.steps)
             == condition]
    return max(twins, key=lambda c: c.steps, default=None)
