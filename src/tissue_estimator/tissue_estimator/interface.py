"""What every estimator shares and what a new one provides (no ROS, no torch).

- ``Estimate``: what an estimator returns.
- ``Estimator``: the protocol every estimator follows (``NonFusing``: the base of those that do
  not fuse pulls).
- ``Registration``: a method's one entry in the registry (``registry``): its name, its factory,
  whether it needs the true mesh, whether it fuses pulls, its model file and its trainer. A
  module defines it; the package's metadata names it in the entry-point group
  ``tissue_estimator.methods`` (``registry.GROUP``), one line per method.
- ``Settings``: what ``registry.make_estimator`` hands a factory besides the scenario and the
  model file.
- ``Trainer``: what ``tissue-train --model <method>`` runs (``training.cli``).

Its own module so every estimator module imports it downward.
"""
from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np

from tissue_contract.grid import NUM_VERTICES
from tissue_contract.observation import Observation
from tissue_model.scenarios import get_scenario

from .belief import Belief
from .robust import Robustness

MODELS_DIR = Path(__file__).resolve().parent / "models"
"""Where the built-in methods' model files ship."""
DEFAULT_POSTERIOR_MODES = 8
"""Posterior modes the gaussian estimator hands over by default (the node's ``posterior_modes``,
``registry.make_estimator``'s)."""


@dataclass(frozen=True)
class Estimate:
    """One estimate: the mesh, each vertex's 2x2 covariance, and (fusing estimators) the
    posterior belief a later pull can be pushed through."""

    mesh: np.ndarray
    """(ROWS, COLS, 2) float32."""
    covariance: np.ndarray | None
    """(ROWS, COLS, 3) float32: (xx, xy, yy) per vertex; None: an estimator without
    uncertainty (a plugin's ``estimate`` only; the wire then carries no covariance fields)."""
    belief: Belief | None = None
    modes: np.ndarray | None = None
    """(r, ROWS, COLS, 2) float32 or None: r coherent posterior modes, so
    ``mesh + sum_j eps_j modes[j]`` (``eps ~ N(0, I_r)``) samples the posterior (gaussian:
    ``Belief.covariances_and_modes``, scaled like ``covariance``). What ``mode{j}_x``,
    ``mode{j}_y`` carry on the wire; None for estimators without a joint posterior."""
    discounted: int = 0
    """Observed points a robust estimator discounted as inconsistent (``robust``)."""


@runtime_checkable
class Estimator(Protocol):
    method: str
    needs_true_mesh: bool
    fuses: bool

    def estimate_full(self, observation: Observation, true_mesh: np.ndarray | None = None,
                      prior: Belief | None = None) -> Estimate:
        """Mesh and covariances; deterministic in its inputs. ``prior`` (fusing estimators
        only): the belief to condition instead of the scenario prior."""
        ...

    def estimate(self, observation: Observation,
                 true_mesh: np.ndarray | None = None) -> np.ndarray:
        """Just the mesh, from the scenario prior, (ROWS, COLS, 2) float32."""
        ...


class NonFusing:
    """The base of an estimator that does not fuse pulls: ``estimate`` is the mesh of
    ``estimate_full``."""

    fuses = False

    def estimate_full(self, observation: Observation, true_mesh: np.ndarray | None = None,
                      prior: Belief | None = None) -> Estimate:
        raise NotImplementedError

    def estimate(self, observation: Observation, true_mesh: np.ndarray | None = None) -> np.ndarray:
        return self.estimate_full(observation, true_mesh).mesh


def checked_settings(noise_std: float, posterior_modes: int, rank: int) -> tuple[float, int]:
    """A Gaussian-prior estimator's noise and mode count, checked: ValueError unless
    ``noise_std`` > 0 and 0 <= ``posterior_modes`` <= the prior's ``rank``."""
    if not noise_std > 0:
        raise ValueError(f"noise_std must be > 0, got {noise_std}")
    if not 0 <= posterior_modes <= rank:
        raise ValueError(f"posterior_modes must be in 0..{rank}, got {posterior_modes}")
    return float(noise_std), int(posterior_modes)


def check_indices(observation: Observation) -> np.ndarray:
    """The observation's vertex indices as intp; ValueError for one outside the grid."""
    idx = np.asarray(observation.indices, dtype=np.intp)
    if idx.size and (idx.min() < 0 or idx.max() >= NUM_VERTICES):
        raise ValueError(f"vertex indices must be in 0..{NUM_VERTICES - 1}")
    return idx


@dataclass(frozen=True)
class Settings:
    """``make_estimator``'s options, as every factory receives them."""

    noise_std: float
    """The observation noise the closed-form methods assume (the learned models were trained
    at the sigma in their config)."""
    posterior_modes: int
    """How many coherent posterior modes (``Estimate.modes``) to hand over (0 = none)."""
    robustness: Robustness | None
    """The screen that discounts inconsistent points (``robust``); None: condition on every
    point."""


EstimatorFactory = Callable[[str, Path | None, Settings], Estimator]
"""(scenario, model file or None, settings) -> the estimator."""


def model_file(path: Path | None, method: str) -> Path:
    """A factory's model file, which its registration promises (``model_suffix``)."""
    if path is None:
        raise ValueError(f"method {method!r} needs a model file")
    return path


class TrainedModel(Protocol):
    """What a trainer returns: a model that writes its file, and what training measured."""

    @property
    def info(self) -> dict[str, Any]: ...

    def save(self, path: str | Path) -> None: ...


@dataclass(frozen=True)
class Trainer:
    """What ``tissue-train --model <method>`` fits."""

    config_type: type
    """A dataclass, every field with a default (one ``--flag`` each), ``scenario`` among them."""
    train: Callable[[Any, bool, Callable[[str], None]], TrainedModel]
    """(config, progress bar, log line) -> the model."""


@dataclass(frozen=True)
class Registration:
    """One method of the registry: everything that lists methods (``registry.METHODS``, the
    node's ``method`` parameter, ``tissue-train --model``, a study's conditions) reads it."""

    name: str
    """The method's name: ``make_estimator(name, ...)``, the node's ``method``; the entry
    point's name too."""
    factory: EstimatorFactory
    """Builds the estimator: (scenario, model file, ``Settings``). The model file is the
    caller's ``model_path``, else the shipped one (``model_path``); None for a method that reads
    none."""
    needs_true_mesh: bool = False
    """Whether ``estimate_full`` needs the true mesh (the node then subscribes to it)."""
    fuses: bool = False
    """Whether it fuses executed pulls (``prior`` in ``estimate_full``, ``propagate``); a study
    adds its fusion-off condition."""
    model_suffix: str | None = None
    """Its model file is ``<models_dir>/<scenario><model_suffix>.safetensors``; None: it reads
    no model file."""
    models_dir: Path | None = None
    """Where its model files ship; None: this package's ``models/`` (``MODELS_DIR``)."""
    trainer: str | None = None
    """``"module:attribute"`` of the ``Trainer`` that ``tissue-train --model <name>`` runs
    (imported only then: training needs torch); None: nothing of its own to train."""
    order: int | None = None
    """Its place in ``registry.METHODS``: the built-ins are 0, 1, ... (0: the node's default);
    None (a plugin): after them, by name."""

    def __post_init__(self) -> None:
        if not self.name.isidentifier():
            raise ValueError(f"a method's name is an identifier, got {self.name!r}")
        if self.trainer is not None and self.model_suffix is None:
            raise ValueError(f"method {self.name!r} has a trainer but no model file")

    def model_path(self, scenario: str) -> Path | None:
        """The shipped model file for ``scenario``; None for a method that reads none."""
        if self.model_suffix is None:
            return None
        directory = MODELS_DIR if self.models_dir is None else self.models_dir
        return directory / f"{get_scenario(scenario).name}{self.model_suffix}.safetensors"

    def load_trainer(self) -> Trainer:
        """The ``Trainer`` named by ``trainer`` (importing it); ValueError if there is none."""
        if self.trainer is None:
            raise ValueError(f"method {self.name!r} has nothing to train")
        module, _, attribute = self.trainer.partition(":")
        trainer = getattr(importlib.import_module(module), attribute)
        if not isinstance(trainer, Trainer):
            raise TypeError(f"{self.trainer} is a {type(trainer).__name__}, not a Trainer")
        return trainer
