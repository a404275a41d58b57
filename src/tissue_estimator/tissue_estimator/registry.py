"""The one registry of estimators: observed vertex indices + noisy coordinates -> a full
(30, 30, 2) mesh and each vertex's 2x2 covariance, by method name. No ROS here, so the node, the
in-process episode loop and the benchmarks build the same estimators.

Every method is one ``interface.Registration`` (name, factory, needs the true mesh, fuses
pulls, model file, trainer), defined in its module and named in the entry-point group
``tissue_estimator.methods`` (``GROUP``) of its package's metadata: this package's setup.py
for the built-ins, a plugin's own metadata the same way. They are read on first use and
cached (``clear_cache`` reads them again). Every list of methods derives from it: ``METHODS``
(the built-ins in their ``order``, then plugins by name), ``MODEL_SUFFIX``,
``fusing_methods``, ``trainable_methods`` (``tissue-train --model``).

The built-ins (one interface, ``interface.Estimator``, for all):

- ``residual_mlp`` (``residual_mlp``): the ``gaussian`` posterior corrected in the full state
  space by a network over the observed set, with its own uncertainty.
- ``gaussian`` (``gaussian_posterior``): the exact posterior under the scenario's empirical
  Gaussian prior of the full state, with fusion across pulls.
- ``learned`` (``latent``): the paper's method, an MLP to the PCA-12 latent (``learned_mlp``).
- ``pca_map`` (``latent``): the MAP latent under the PCA-12 prior (``pca.MapSolver``), then
  inverse PCA.
- ``naive`` (``baselines``): the paper's baseline, observed vertices at their noisy positions,
  all others at the undeformed reference.
- ``oracle`` (``baselines``): the true mesh (needs it: ``needs_true_mesh``).

Covariances (``Estimate.covariance``, what goes on the wire): ``oracle`` 0; ``naive`` sigma^2 at
observed vertices and the prior variance elsewhere; ``pca_map`` and ``learned`` the PCA-12
posterior covariance of the same observation (the paper's MLP has none of its own);
``gaussian`` its posterior, calibrated; ``residual_mlp`` its own head.

Fusion: estimators with ``fuses`` accept a ``prior`` belief in ``estimate_full`` and can push a
posterior through an executed pull (``propagate``); ``fusion.FusionTracker`` decides when.
"""
from __future__ import annotations

import functools
from importlib.metadata import entry_points
from pathlib import Path
from typing import Any

from tissue_model.observation import NOISE_STD
from tissue_model.scenarios import get_scenario

# re-exported: where the built-ins' files ship, how many posterior modes by default
from .interface import DEFAULT_POSTERIOR_MODES as DEFAULT_POSTERIOR_MODES
from .interface import MODELS_DIR as MODELS_DIR
from .interface import Estimator, Registration, Settings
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


@functools.cache
def registrations() -> tuple[Registration, ...]:
    """Every registered method, in ``METHODS`` order. RuntimeError naming the entry point if
    one does not load or is not a ``Registration`` of its own name, or if none is registered
    (this package's metadata is missing: it is not installed)."""
    found: dict[str, Registration] = {}
    for point in entry_points(group=GROUP):
        where = f"entry point {point.name} = {point.value} ({_distribution(point)})"
        try:
            entry = point.load()
        except Exception as err:
            raise RuntimeError(f"{where} does not load: {type(err).__name__}: {err}") from err
        if not isinstance(entry, Registration):
            raise RuntimeError(f"{where} is a {type(entry).__name__}, not a Registration")
        if entry.name != point.name:
            raise RuntimeError(f"{where} registers method {entry.name!r} under another name")
        if entry.name in found:
            raise RuntimeError(f"{where}: method {entry.name!r} is registered twice")
        found[entry.name] = entry
    if not found:
        raise RuntimeError(f"no estimator is registered in the entry-point group {GROUP!r}: "
                           "tissue_estimator's metadata is missing "
                           "(pip install -e src/tissue_estimator, or build with colcon)")
    return tuple(sorted(found.values(),
                        key=lambda r: (r.order is None, r.order or 0, r.name)))


def _distribution(point: Any) -> str:
    dist = getattr(point, "dist", None)
    return f"distribution {dist.name}" if dist is not None else "no distribution"


def clear_cache() -> None:
    """Read the entry points again on next use (after installing or removing a plugin)."""
    registrations.cache_clear()


def methods() -> tuple[str, ...]:
    """``METHODS``: every method's name, in order."""
    return tuple(r.name for r in registrations())


def registration(method: str) -> Registration:
    """The registration of ``method``; ValueError naming the known ones."""
    for entry in registrations():
        if entry.name == method:
            return entry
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


def make_estimator(method: str, scenario: str = "paper", model_path: str | Path | None = None,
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
    return entry.factory(scenario, path, Settings(noise_std, posterior_modes, robustness))
