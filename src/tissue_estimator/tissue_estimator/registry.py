"""The one registry of estimators: observed vertex indices + noisy coordinates -> a full
(30, 30, 2) mesh and each vertex's 2x2 covariance, by method name. No ROS here, so the node, the
in-process episode loop and the benchmarks build the same estimators.

Every method is one ``interface.Registration`` (name, factory, needs the true mesh, fuses
pulls, model file, trainer), defined in its module and named in the entry-point group
``tissue_estimator.methods`` (``GROUP``) of its package's metadata: this package's setup.py
for the built-ins, a plugin's own metadata the same way. A plugin may instead name a bare
factory, ``name = module:factory`` with ``factory(scenario) -> estimator`` whose estimator
has at least ``estimate(observation) -> mesh`` (``plugin``; docs/plugins.md). They are read on
first use and cached (``clear_cache`` reads them again); an entry point that does not load is
left out with a warning, and ``broken_methods`` says why. Every list of methods derives from
it: ``METHODS`` (the built-ins in their ``order``, then plugins by name), ``MODEL_SUFFIX``,
``fusing_methods``, ``trainable_methods`` (``tissue-train --model``), ``builtin_methods``.
A plugin's estimates are checked (``plugin.checked``) before they reach a node or a study.

The built-ins (one interface, ``interface.Estimator``, for all):

- ``residual_mlp`` (``residual_mlp``): the ``gaussian`` posterior corrected in the full state
  space by a network over the observed set, with its own uncertainty.
- ``gaussian``: the exact posterior under the scenario's empirical
  Gaussian prior of the full state, with fusion across pulls.
- ``learned`` (``pca_latent``): the paper's method, an MLP to the PCA-12 latent (``learned_mlp``).
- ``pca_map`` (``pca_latent``): the MAP latent under the PCA-12 prior (``pca.MapSolver``), then
  inverse PCA.
- ``naive`` (``baselines``): the paper's baseline, observed vertices at their noisy positions,
  all others at the undeformed reference.
- ``oracle`` (``baselines``): the true mesh (needs it: ``needs_true_mesh``).

Covariances (``Estimate.covariance``, what goes on the wire): ``oracle`` 0; ``naive`` sigma^2 at
observed vertices and the prior variance elsewhere; ``pca_map`` and ``learned`` the PCA-12
posterior covariance of the same observation (the paper's MLP has none of its own);
``gaussian`` its posterior, calibrated; ``residual_mlp`` its own head.

Fusion: estimators with ``fuses`` accept a ``prior`` belief in ``estimate_full`` and can push a
posterior through an executed pull (``propagate``); ``fusion.BeliefFilter`` decides when.
"""
from __future__ import annotations

import functools
import warnings
from dataclasses import dataclass
from importlib.metadata import entry_points
from pathlib import Path
from typing import Any

from tissue_model.observation import NOISE_STD
from tissue_model.scenarios import DEFAULT_SCENARIO, get_scenario

# re-exported: where the built-ins' files ship, how many posterior modes by default
from .interface import DEFAULT_POSTERIOR_MODES as DEFAULT_POSTERIOR_MODES
from .interface import MODELS_DIR as MODELS_DIR
from .interface import Estimator, Registration, Settings
from .plugin import bare_registration, checked
from .robust import Robustness

GROUP = "tissue_estimator.methods"
"""The entry-point group every method is registered in (``name = module:Registration``)."""
DEFAULT_ROBUST = True
"""The estimator node's ``robust`` default: gaussian and residual_mlp discount inconsistent
points (``robust.Robustness``, the leave-one-out gate)."""

METHODS: tuple[str, ...]
"""Every method, the built-ins first in their ``order``; the first is the node's default.
Read from the registry on first access (module ``__getattr__``)."""
MODEL_SUFFIX: dict[str, str]
"""Which file a method reads: ``<models_dir>/<scenario><suffix>.safetensors``; the methods that
read one (from the registry, on first access)."""


BUILTIN_DISTRIBUTION = "tissue_estimator"
"""The distribution whose entry points are the built-in methods (``builtin_methods``)."""


@dataclass(frozen=True)
class _Read:
    """What the entry-point group holds: the methods that load, those that do not (name ->
    why), and which of the loaded ones are built in."""

    loaded: tuple[Registration, ...]
    broken: dict[str, str]
    builtin: frozenset[str]


@functools.cache
def _read() -> _Read:
    found: dict[str, Registration] = {}
    broken: dict[str, str] = {}
    builtin: set[str] = set()
    for point in entry_points(group=GROUP):
        where = f"entry point {point.name} = {point.value} ({_distribution(point)})"
        try:
            entry = _registration_of(point.name, point.load())
        except Exception as err:  # noqa: BLE001 - a plugin's import may raise anything
            broken[point.name] = f"{where} does not load: {type(err).__name__}: {err}"
            continue
        if isinstance(entry, str):
            broken[point.name] = f"{where} {entry}"
            continue
        if entry.name in found:
            broken[entry.name] = f"{where}: method {entry.name!r} is registered twice"
            continue
        found[entry.name] = entry
        dist = getattr(point, "dist", None)
        if dist is not None and dist.name.replace("-", "_") == BUILTIN_DISTRIBUTION:
            builtin.add(entry.name)
    if broken:
        warnings.warn("estimator plugins left out: " + "; ".join(broken.values()),
                      RuntimeWarning, stacklevel=3)
    loaded = tuple(sorted(found.values(), key=lambda r: (r.order is None, r.order or 0, r.name)))
    return _Read(loaded, broken, frozenset(builtin))


def _registration_of(name: str, entry: Any) -> Registration | str:
    """The registration an entry point names: a ``Registration`` of its own name, or a plugin's
    bare factory ``factory(scenario) -> estimator`` (``plugin.bare_registration``); else why
    not (a string)."""
    if isinstance(entry, Registration):
        if entry.name != name:
            return f"registers method {entry.name!r} under another name"
        return entry
    if callable(entry):
        if not name.isidentifier():
            return "is not an identifier: a method's name must be one"
        return bare_registration(name, entry)
    return (f"is a {type(entry).__name__}, neither a Registration nor a factory "
            "(scenario) -> estimator")


def registrations() -> tuple[Registration, ...]:
    """Every registered method that loads, in ``METHODS`` order. A plugin whose entry point
    does not load, or names neither a ``Registration`` of its own name nor a factory, is left
    out with a warning (``broken_methods`` says why); RuntimeError if none is registered (this
    package's metadata is missing: it is not installed)."""
    read = _read()
    if not read.loaded:
        raise RuntimeError(f"no estimator is registered in the entry-point group {GROUP!r}: "
                           "tissue_estimator's metadata is missing "
                           "(pip install -e src/tissue_estimator, or build with colcon)")
    return read.loaded


def broken_methods() -> dict[str, str]:
    """The registered methods that do not load: name -> one line saying which entry point
    and why."""
    return dict(_read().broken)


def builtin_methods() -> tuple[str, ...]:
    """The methods this package ships (its own entry points), in ``METHODS`` order."""
    builtin = _read().builtin
    return tuple(r.name for r in registrations() if r.name in builtin)


def is_builtin(method: str) -> bool:
    return method in _read().builtin


def _distribution(point: Any) -> str:
    dist = getattr(point, "dist", None)
    return f"distribution {dist.name}" if dist is not None else "no distribution"


def clear_cache() -> None:
    """Read the entry points again on next use (after installing or removing a plugin)."""
    _read.cache_clear()


def methods() -> tuple[str, ...]:
    """``METHODS``: every method's name, in order."""
    return tuple(r.name for r in registrations())


def registration(method: str) -> Registration:
    """The registration of ``method``; ValueError naming the known ones, or saying why a
    registered one does not load."""
    for entry in registrations():
        if entry.name == method:
            return entry
    broken = _read().broken.get(method)
    if broken is not None:
        raise ValueError(f"method {method!r} is registered but cannot be used: {broken}")
    raise ValueError(f"unknown method {method!r}; known: {', '.join(methods())}")


def fusing_methods() -> tuple[str, ...]:
    """The methods that fuse executed pulls (``Registration.fuses``), in order."""
    return tuple(r.name for r in registrations() if r.fuses)


def trainable_methods() -> tuple[str, ...]:
    """The methods ``tissue-train --model`` fits (those with a ``Registration.trainer``)."""
    return tuple(r.name for r in registrations() if r.trainer is not None)


def __getattr__(name: str) -> Any:
    if name == "METHODS":
        return methods()
    if name == "MODEL_SUFFIX":
        return {r.name: r.model_suffix for r in registrations() if r.model_suffix is not None}
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def default_model_path(scenario: str, method: str = "learned") -> Path:
    """The model file shipped for ``scenario`` and ``method``; ValueError for a method that
    reads none (``oracle``) or an unknown one."""
    path = registration(method).model_path(scenario)
    if path is None:
        raise ValueError(f"method {method!r} reads no model file")
    return path


def make_estimator(method: str, scenario: str = DEFAULT_SCENARIO, model_path: str | Path | None = None,
                   noise_std: float = NOISE_STD,
                   posterior_modes: int = DEFAULT_POSTERIOR_MODES,
                   robust: bool | Robustness = DEFAULT_ROBUST) -> Estimator:
    """Build an estimator; ``model_path`` defaults to the shipped model of ``scenario`` and
    ``method`` (``default_model_path``; a method without one gets None).

    ``noise_std`` is the observation noise the closed-form methods assume (the learned models
    were trained at the sigma in their config). ``posterior_modes``: how many coherent
    posterior modes (``Estimate.modes``) the gaussian estimator hands over (0 = none).
    ``robust`` (gaussian, residual_mlp): discount inconsistent points with the default screen
    (True), a given ``Robustness``, or condition on every point (False). A missing or corrupt
    model file raises FileNotFoundError or ValueError naming the file.
    """
    entry = registration(method)
    get_scenario(scenario)  # an unknown scenario is an error for every method
    path = Path(model_path) if model_path else entry.model_path(scenario)
    robustness = (Robustness() if robust is True else robust) or None
    estimator = entry.factory(scenario, path, Settings(noise_std, posterior_modes, robustness))
    # A plugin's estimates are checked (shape, finite values) before anyone uses them.
    return estimator if is_builtin(method) else checked(estimator, entry)
