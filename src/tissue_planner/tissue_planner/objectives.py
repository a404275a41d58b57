"""The planner's objectives by name: the registry. No rclpy here; how candidates are scored is
``tissue_planner.scoring``.

An objective (``Objective``) is a name and a scoring function ``score(Scoring) -> Choice``.
``REGISTRY`` holds them by name: ``mean``, then ``expected`` (``scoring.score_mean`` and
``scoring.score_expected``); ``register_objective`` adds one, ``get_objective`` looks one up
(the planner, for ``PlannerConfig.objective``), ``objective_names`` lists them. A plugin package
registers its own through the entry-point group ``tissue_planner.objectives`` (``PLUGIN_GROUP``:
``name = module:OBJECTIVE``, an ``Objective`` of that name), read on first lookup; one that does
not load is left out with a warning (``broken_objectives``).

A config is checked against the registry where a planner is made of it (``Planner``, the
planner node's parameters), not in ``PlannerConfig``: this module imports the scoring, the
scoring imports the config, and the config imports neither. ``Choice``, ``NOOP`` and
``Scoring`` are importable from here too, as plugins written before the scoring had a module
of its own import them.
"""
from __future__ import annotations

import functools
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from importlib.metadata import entry_points

from .scoring import (EXPECTED_WITHOUT_MODES, NOOP, Choice, MeanPrediction, Scoring, score_expected,
                      score_mean)

__all__ = ["EXPECTED_WITHOUT_MODES", "NOOP", "OBJECTIVES", "PLUGIN_GROUP", "REGISTRY", "Choice",
           "MeanPrediction", "Objective", "Scoring",
           "broken_objectives", "get_objective", "objective_names", "register_objective"]


@dataclass(frozen=True)
class Objective:
    """A scoring function over one plan's candidates (and the estimate's samples), by name."""

    name: str
    score: Callable[[Scoring], Choice]
    description: str = ""


REGISTRY: dict[str, Objective] = {}
"""The objectives ``PlannerConfig.objective`` can name, in registration order."""


def register_objective(objective: Objective, *, replace: bool = False) -> Objective:
    """Add ``objective`` to ``REGISTRY`` under its name (``replace``: over one of that name)."""
    if not isinstance(objective, Objective) or not callable(objective.score):
        raise TypeError(f"an objective is an Objective with a score function, got {objective!r}")
    if not objective.name or not isinstance(objective.name, str):
        raise ValueError(f"an objective's name is a non-empty string, got {objective.name!r}")
    if objective.name in REGISTRY and not replace:
        raise ValueError(f"objective {objective.name!r} is already registered")
    REGISTRY[objective.name] = objective
    return objective


PLUGIN_GROUP = "tissue_planner.objectives"
"""The entry-point group of plugin objectives (``name = module:OBJECTIVE``)."""
_BROKEN: dict[str, str] = {}


@functools.cache
def _load_plugins() -> None:
    for point in entry_points(group=PLUGIN_GROUP):
        try:
            objective = point.load()
            if not isinstance(objective, Objective) or objective.name != point.name:
                raise TypeError(f"is a {type(objective).__name__}, not an Objective named "
                                f"{point.name!r}")
            if REGISTRY.get(objective.name) is not objective:  # its module may register it
                register_objective(objective)
        except Exception as err:  # noqa: BLE001 - a plugin's import may raise anything
            _BROKEN[point.name] = (f"entry point {point.name} = {point.value}: "
                                   f"{type(err).__name__}: {err}")
    if _BROKEN:
        warnings.warn("planner objective plugins left out: " + "; ".join(_BROKEN.values()),
                      RuntimeWarning, stacklevel=3)


def broken_objectives() -> dict[str, str]:
    """The plugin objectives that do not load: name -> why."""
    _load_plugins()
    return dict(_BROKEN)


def get_objective(name: str) -> Objective:
    """The registered objective ``name`` (plugins included); ValueError naming the known ones
    if there is none."""
    _load_plugins()
    try:
        return REGISTRY[name]
    except KeyError:
        raise ValueError(f"unknown objective {name!r}; known: {', '.join(REGISTRY)}") from None


def objective_names() -> tuple[str, ...]:
    """The registered objectives' names, in registration order (plugins after the built-ins)."""
    _load_plugins()
    return tuple(REGISTRY)


register_objective(Objective(
    "mean", score_mean, "the candidates' exposure predicted on the estimate's mean"))
register_objective(Objective(
    "expected", score_expected, "the candidates' mean gain over the estimate's coherent samples "
    "(the mean's score on an estimate without modes)"))

OBJECTIVES = tuple(REGISTRY)
"""The built-in objectives, by name (``mean``, ``expected``); what ``PlannerConfig.objective``
can name is the live registry with the plugins (``objective_names``)."""
