"""How one plan's candidates are scored: what an objective is handed (``Scoring``), what it
answers (``Choice``) and the built-in scoring functions (``score_mean``, ``score_expected``).
No rclpy here; the objectives by name are ``tissue_planner.objectives``.

``Planner.plan`` proposes the candidates and hands them to its objective in a ``Scoring``: the
candidates, the estimate (mean, covariance, modes), the planner's ``PlannerConfig`` and what
scoring takes, made on demand: the candidates' exposures predicted on the mean (``predict``,
with any extra states in the same call), the estimate's samples (``samples``: drawn after the
candidates, so the same draws whatever the objective), their meshes, the grasps' miss flags and
``SampledPulls``. The objective answers a ``Choice``: a candidate (or a displacement of its own
for the candidate's grasp vertex) or the no-op, and what the plan reports; the planner makes the
``Plan``. The built-ins are ``mean`` and ``expected`` (the planner module's docstring,
"Uncertainty", describes both). An objective that cannot score an estimate as asked says so in
``Choice.note`` (``expected`` on an estimate without modes scores on the mean:
``Plan.objective_used`` is then ``mean``).
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from tissue_contract.grid import DTYPE
from tissue_contract.target import Target
from tissue_model.physics import LinearPulls

from . import fast
from .config import PlannerConfig
from .uncertainty import SampledPulls, Samples, draw_samples, miss_flags

__all__ = ["EXPECTED_WITHOUT_MODES", "NOOP", "Choice", "MeanPrediction", "Scoring",
           "refinements", "score_expected", "score_mean"]

EXPECTED_WITHOUT_MODES = "expected objective asked but the estimate has no modes: scored on the mean"
"""``Plan.note`` of a plan under ``expected`` on an estimate without modes (``mean`` scored it)."""


@dataclass(frozen=True)
class MeanPrediction:
    """The candidates predicted on the estimate's mean (nominal relaxation)."""

    linear: LinearPulls
    """The candidates' ``LinearPulls`` (their states on the mean, by linearity)."""
    current: float
    """Exposure of the mean as it is: what the no-op leaves."""
    predicted: np.ndarray
    """(N,) exposure after each candidate."""
    extra: np.ndarray
    """(E,) exposures of the extra states scored in the same call ((0,) without)."""


Predict = Callable[[np.ndarray, np.ndarray, np.ndarray, "np.ndarray | None"],
                   tuple[LinearPulls, np.ndarray]]
"""The planner's prediction (``Planner._predict``): (mesh, grasp, disp, extra) -> the
candidates' ``LinearPulls`` and the exposures of the mesh, each candidate, each extra state."""
SampleMeshes = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]
"""(mesh, modes, eps) -> (S, 2, ROWS, COLS) planar coherent samples (``sample_meshes``)."""


class Scoring:
    """One plan's candidates and what scoring them takes (made on demand, at most once where
    it is drawn: the samples)."""

    def __init__(self, config: PlannerConfig, target: Target, mesh: np.ndarray,
                 covariance: np.ndarray | None, modes: np.ndarray | None, grasp: np.ndarray,
                 disp: np.ndarray, rng: np.random.Generator, predict: Predict,
                 sample_meshes: SampleMeshes) -> None:
        self.config, self.target = config, target
        self.mesh = mesh
        """(ROWS, COLS, 2) float32: the estimate's mean, the candidates' grasps are on it."""
        self.covariance, self.modes = covariance, modes
        """(ROWS, COLS, 3) and (r, ROWS, COLS, 2) float32, or None: the estimate's uncertainty."""
        self.grasp, self.disp = grasp, disp
        """(N,) grasp vertices and (N, 2) float32-exact float64 displacements."""
        self._rng = rng
        self._predict, self._sample_meshes = predict, sample_meshes
        self._mean: MeanPrediction | None = None
        self._samples: Samples | None = None

    def predict(self, extra: np.ndarray | None = None) -> MeanPrediction:
        """The candidates predicted on the mean, and the ``extra`` planar states (E, 2, ROWS,
        COLS) scored in the same call; the first call's prediction is ``mean``'s."""
        linear, exposures = self._predict(self.mesh, self.grasp, self.disp, extra)
        n = self.grasp.size
        out = MeanPrediction(linear, float(exposures[0]), exposures[1:n + 1], exposures[n + 1:])
        if self._mean is None:
            self._mean = out
        return out

    @property
    def mean(self) -> MeanPrediction:
        """The candidates predicted on the mean (``predict()``'s, or the first call's)."""
        return self.predict() if self._mean is None else self._mean

    def samples(self) -> Samples:
        """``miss_samples`` standard normal draws of the estimate (mode weights with modes, the
        rigid shifts), drawn after the candidates, once."""
        if self._samples is None:
            rank = 0 if self.modes is None else self.modes.shape[0]
            self._samples = draw_samples(self._rng, self.config.miss_samples, rank)
        return self._samples

    def sample_meshes(self, eps: np.ndarray) -> np.ndarray:
        """(S, 2, ROWS, COLS) float32 planar coherent samples ``mesh + eps @ modes`` (modes)."""
        if self.modes is None:
            raise ValueError("the estimate has no modes to sample")
        return self._sample_meshes(self.mesh, self.modes, eps)

    def miss_flags(self, grasp: np.ndarray, samples: Samples) -> np.ndarray:
        """(K, S) whether a grasp at each vertex misses each sample (once per distinct vertex)."""
        distinct, which = np.unique(grasp, return_inverse=True)
        return miss_flags(self.mesh, distinct, samples, self.config.grasp_tolerance,
                          self.covariance, self.modes)[which]

    def fast(self, *arrays: np.ndarray | None) -> bool:
        """Whether to score with the compiled kernels: configured, and finite inputs."""
        return self.config.fast_scoring and fast.all_finite(*arrays)

    def sampled_pulls(self, eps: np.ndarray, mean: MeanPrediction) -> SampledPulls:
        """Pulls on the coherent samples of ``eps``, whose exposures are ``mean.extra``."""
        if self.modes is None:
            raise ValueError("the estimate has no modes to sample")
        cfg = self.config
        return SampledPulls(self.mesh, self.modes, eps, self.target, cfg.relaxation, cfg.raster,
                            cfg.grasp_nearest, linear=mean.linear, current=mean.extra,
                            fast_scoring=self.fast(self.mesh, self.modes))


@dataclass(frozen=True)
class Choice:
    """An objective's answer: candidate ``index`` of the ``Scoring`` (None: the no-op)."""

    index: int | None
    displacement: np.ndarray | None = None
    """A displacement of its own for the candidate's grasp vertex ((2,) float64, float32-exact,
    so the simulator executes what was scored); None: the candidate's."""
    predicted_exposure: float | None = None
    """None: the candidate's prediction on the mean (``Scoring.mean``)."""
    miss_probability: float | None = None
    expected_gain: float | None = None
    """The score, where it is not the mean's predicted gain."""
    objective_used: str | None = None
    """The objective that scored, where it is not the one asked (``note`` says why)."""
    note: str | None = None


NOOP = Choice(None)
"""The no-op: no candidate beats the mesh as it is."""


# --- the built-in scoring functions (objectives.REGISTRY names them mean and expected) --------

def score_mean(scoring: Scoring, discount: bool = False) -> Choice:
    """``mean``: the best predicted exposure on the mean, if it beats the mesh as it is. With
    uncertainty and a miss limit (``max_miss_probability`` < 1), or ``discount``: the mean's
    gain (times 1 - miss probability with ``discount``, since a miss leaves the sheet as it is)
    among the grasps under the limit."""
    cfg = scoring.config
    mean = scoring.predict()
    current, predicted = mean.current, mean.predicted
    if (scoring.covariance is None and scoring.modes is None) or not (
            discount or cfg.max_miss_probability < 1.0):
        best = int(np.argmax(predicted))
        if predicted[best] > current:
            return Choice(best, predicted_exposure=float(predicted[best]))
        return NOOP
    p_miss = scoring.miss_flags(scoring.grasp, scoring.samples()).mean(axis=1)
    weight = 1.0 - p_miss if discount else 1.0
    score = np.where(p_miss <= cfg.max_miss_probability, weight * (predicted - current), -np.inf)
    best = int(np.argmax(score))
    if not score[best] > 0.0:
        return NOOP
    return Choice(best, predicted_exposure=float(predicted[best]),
                  miss_probability=float(p_miss[best]),
                  expected_gain=float(score[best]) if discount else None)


def score_expected(scoring: Scoring) -> Choice:
    """``expected``: with modes, the ``top_k`` candidates best on the mean (under the miss limit)
    scored by their mean gain over ``num_samples`` coherent samples (less ``risk_aversion``
    times its spread), refined (``refine``); without modes, ``mean``'s score (with
    ``miss_discount`` its gain times 1 - miss probability), said in the note."""
    cfg = scoring.config
    if scoring.modes is None:
        discount = cfg.miss_discount and scoring.covariance is not None
        note = EXPECTED_WITHOUT_MODES + ("'s gain times (1 - miss probability)" if discount else "")
        return replace(score_mean(scoring, cfg.miss_discount), objective_used="mean", note=note)
    samples = scoring.samples()
    assert samples.eps is not None  # drawn with the modes' rank
    eps = samples.eps[:cfg.num_samples]
    # The samples' own exposures (the no-op's in each) are scored with the candidates.
    mean = scoring.predict(extra=scoring.sample_meshes(eps))
    grasp, disp = scoring.grasp, scoring.disp
    order = np.argsort(-mean.predicted, kind="stable")
    if cfg.max_miss_probability < 1.0:
        # Miss probabilities of every candidate (miss_samples samples): the limit needs them.
        miss = scoring.miss_flags(grasp, samples)
        p_miss = miss.mean(axis=1)
        top = order[p_miss[order] <= cfg.max_miss_probability][:cfg.top_k]
        if top.size == 0:
            return NOOP
        top_miss, top_p = miss[top, :cfg.num_samples], p_miss[top]
    else:  # no limit: only the top_k candidates' grasps, on the num_samples samples
        top = order[:cfg.top_k]
        top_miss = scoring.miss_flags(grasp[top], Samples(eps, samples.shift[:cfg.num_samples]))
        top_p = top_miss.mean(axis=1)
    pulls = scoring.sampled_pulls(eps, mean)
    gains = pulls.gains(grasp[top], disp[top], top_miss)
    score = gains.mean(axis=1) - cfg.risk_aversion * gains.std(axis=1)
    k = int(np.argmax(score))
    if not score[k] > 0.0:
        return NOOP
    best = int(top[k])
    if cfg.refine:
        variants = refinements(disp[best], cfg)
        g = np.full(variants.shape[0], grasp[best])
        # The variants on the mean too, in the same exposure call (one is reported).
        on_mean = mean.linear.states(variants, np.full(g.size, best), planar=True)
        more, mean_exposures = pulls.gains_and_exposures(
            g, variants, np.broadcast_to(top_miss[k], (g.size, eps.shape[0])), on_mean)
        more_score = more.mean(axis=1) - cfg.risk_aversion * more.std(axis=1)
        j = int(np.argmax(more_score))
        if more_score[j] > score[k]:
            return Choice(best, displacement=variants[j],
                          predicted_exposure=float(mean_exposures[j]),
                          miss_probability=float(top_p[k]), expected_gain=float(more_score[j]))
    return Choice(best, predicted_exposure=float(mean.predicted[best]),
                  miss_probability=float(top_p[k]), expected_gain=float(score[k]))


def refinements(disp: np.ndarray, cfg: PlannerConfig) -> np.ndarray:
    """Displacements around ``disp``: turned by +-10 and +-20 degrees, and 0.8 / 1.2 times as
    long (within the proposal's length range), float32-exact."""
    length = float(np.hypot(*disp))
    angle = float(np.arctan2(disp[1], disp[0]))
    turns = np.deg2rad([-20.0, -10.0, 10.0, 20.0, 0.0, 0.0])
    lengths = np.clip(length * np.array([1.0, 1.0, 1.0, 1.0, 0.8, 1.2]), cfg.min_displacement,
                      cfg.max_displacement)
    out = lengths[:, None] * np.stack([np.cos(angle + turns), np.sin(angle + turns)], axis=1)
    return out.astype(DTYPE).astype(np.float64)
