"""What the planner is asked (``PlannerConfig``) and what it answers (``Plan``); the proposals and
objectives are described in ``tissue_planner.planner``'s docstring, the objectives' registry in
``tissue_planner.objectives``, which this module does not import (the scoring imports the
config), so ``PlannerConfig.objective`` is checked where a planner is made. No rclpy here."""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from tissue_model.exposure import DEFAULT_RASTER, Raster
from tissue_model.grasp import GRASP_TOLERANCE
from tissue_model.physics import MAX_PULL_DISPLACEMENT, NOMINAL_RELAXATION, Relaxation

from . import fast

PROPOSALS = ("uniform", "target_weighted")
"""The candidate distributions ``PlannerConfig.proposal`` can name (module docstring)."""


PAPER_CANDIDATES = 200
"""The paper's candidate pulls per plan (its oracle's too): the study's main conditions."""
PAPER_SAMPLES = 16
"""``num_samples`` and ``top_k`` of the study's main conditions (the planner's default before
the faster scoring made a larger search affordable)."""
DEFAULT_CANDIDATES, DEFAULT_SAMPLES = 1000, 32
"""The planner's default search: 1,000 candidates, the 32 best on the mean scored on 32
posterior samples: the knee of recovery against plan time of the study's best estimator within
the planner's latency budget (BENCHMARKS.md, "Planning budgets")."""


@dataclass(frozen=True)
class PlannerConfig:
    """How the planner samples and predicts; see the module docstring for the proposals.
    ``paper_budget`` gives the paper's search size (the study's main conditions)."""

    num_candidates: int = DEFAULT_CANDIDATES
    seed: int = 0
    proposal: str = "target_weighted"
    min_displacement: float = 0.05
    max_displacement: float = 0.25
    relaxation: Relaxation = NOMINAL_RELAXATION
    displacements_per_grasp: int = 4
    """Candidates per grasp draw: each drawn grasp vertex is tried with this many displacements."""
    grasp_spread: float = 0.10
    """target_weighted: scale of the falloff of grasp weight with distance to the target."""
    uniform_share: float = 0.10
    """target_weighted: probability mass spread uniformly over all free vertices."""
    raster: Raster = DEFAULT_RASTER
    objective: str = "expected"
    """The registered objective (``objectives.REGISTRY``) that scores the candidates; a name the
    registry lacks is refused by ``Planner`` and the planner node. ``mean``: score on the
    estimate's mean; ``expected``: mean gain over coherent samples (measured better in both
    scenarios at 1 and 2 steps: BENCHMARKS.md), the mean's on an estimate without modes
    (``Plan.note`` says so)."""
    max_miss_probability: float = 1.0
    """Candidates whose grasp misses the sheet with a higher probability are not chosen (1: off)."""
    top_k: int = DEFAULT_SAMPLES
    """expected, with modes: the candidates best on the mean that are scored on samples."""
    grasp_nearest: bool = True
    """expected, with modes: in each sample the pull holds the sample's vertex nearest the grasp
    point, as the simulator's gripper does (else the grasp vertex itself)."""
    num_samples: int = DEFAULT_SAMPLES
    """expected, with modes: coherent samples each of the top_k candidates is predicted on."""
    refine: bool = True
    """expected, with modes: also score 6 displacements around the chosen pull's (turned,
    shortened, lengthened; same grasp vertex, so no relaxation more) and take the best."""
    miss_samples: int = 64
    """Samples of the grasp neighbourhood a miss probability is estimated from."""
    risk_aversion: float = 0.0
    """expected, with modes: the score is mean(gain) - risk_aversion * std(gain) over samples."""
    miss_discount: bool = False
    """expected, without modes: score the mean's gain times (1 - miss probability). Off: it
    measured worse than the mean in ``beyond_edge`` (BENCHMARKS.md); expected then = mean."""
    grasp_tolerance: float = GRASP_TOLERANCE
    """The simulator's: a grasp point farther than this from every true vertex grasps nothing."""
    fast_scoring: bool = fast.AVAILABLE
    """Score the predicted states with ``tissue_planner.fast``'s compiled kernels (numba): the
    same plans bit for bit (tests/planner/test_planner_fast.py), several times faster (BENCHMARKS.md,
    "Planning budgets"). On wherever numba is installed (it is pinned); the first call in a
    process loads the kernels, or compiles them the first time on a machine
    (``warm_up_kernels`` does it ahead)."""

    def __post_init__(self) -> None:
        if self.num_candidates < 1:
            raise ValueError(f"num_candidates must be >= 1, got {self.num_candidates}")
        if self.proposal not in PROPOSALS:
            raise ValueError(f"unknown proposal {self.proposal!r}; known: {', '.join(PROPOSALS)}")
        if not 0.0 < self.min_displacement <= self.max_displacement <= MAX_PULL_DISPLACEMENT:
            raise ValueError("need 0 < min_displacement <= max_displacement <= "
                             f"{MAX_PULL_DISPLACEMENT} (the simulator's limit)")
        if self.displacements_per_grasp < 1:
            raise ValueError("displacements_per_grasp must be >= 1")
        if not self.grasp_spread > 0.0:
            raise ValueError("grasp_spread must be > 0")
        if not 0.0 <= self.uniform_share <= 1.0:
            raise ValueError("uniform_share must be in [0, 1]")
        if not 0.0 <= self.max_miss_probability <= 1.0:
            raise ValueError("max_miss_probability must be in [0, 1]")
        if self.top_k < 1 or self.num_samples < 1 or self.miss_samples < self.num_samples:
            raise ValueError("need top_k >= 1, num_samples >= 1, miss_samples >= num_samples")
        if not self.risk_aversion >= 0.0 or not self.grasp_tolerance > 0.0:
            raise ValueError("need risk_aversion >= 0 and grasp_tolerance > 0")
        if self.fast_scoring and not fast.AVAILABLE:
            raise ValueError("fast_scoring needs numba (pinned in requirements.txt), which is "
                             "not installed")


def paper_budget(config: PlannerConfig | None = None) -> PlannerConfig:
    """``config`` (default: the defaults) with the paper's search size: PAPER_CANDIDATES
    candidates, PAPER_SAMPLES samples and top_k."""
    return replace(config or PlannerConfig(), num_candidates=PAPER_CANDIDATES,
                   num_samples=PAPER_SAMPLES, top_k=PAPER_SAMPLES)


@dataclass(frozen=True)
class Plan:
    """One planning step's answer."""

    grasp_vertex: int
    grasp_point: np.ndarray
    """(2,) float64, the grasp vertex's position in the planned-on mesh."""
    release_point: np.ndarray
    """(2,) float64, grasp_point + displacement."""
    predicted_exposure: float
    current_exposure: float
    """Exposure of the mesh as it is: what the no-op pull leaves."""
    miss_probability: float | None = None
    """The chosen grasp's probability of missing the sheet, when it was estimated."""
    expected_gain: float | None = None
    """The chosen pull's score when it was not the mean's predicted gain (``expected``)."""
    objective_used: str | None = None
    """The objective that scored the candidates: ``PlannerConfig.objective``, or another where
    that one could not score this estimate as asked (``note`` says why)."""
    note: str | None = None
    """Why the plan was not scored as asked, e.g. ``expected`` on an estimate without modes
    (``scoring.EXPECTED_WITHOUT_MODES``); None otherwise."""

    @property
    def is_noop(self) -> bool:
        return bool(np.array_equal(self.grasp_point, self.release_point))

    @property
    def displacement(self) -> np.ndarray:
        return self.release_point - self.grasp_point
