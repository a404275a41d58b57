"""What a plugin estimator may leave out, and the checks its estimates pass.

The smallest plugin is a factory ``factory(scenario: str) -> estimator`` named in the
entry-point group ``tissue_estimator.methods``, whose estimator has only
``estimate(observation) -> mesh`` (an ``Observation`` of ``tissue_contract``, a (30, 30, 2)
array back). ``bare_registration`` makes it a ``Registration``; the estimator it builds is
adapted (``_MeshOnly``) to the full interface with no covariance and no modes. A plugin with
more to say gives ``estimate_full(observation, true_mesh=None, prior=None) -> Estimate``
(covariance, modes), or a ``Registration`` of its own (fusion, a model file, a trainer, the
true mesh): docs/plugins.md lists what the planner and the report do with each.

Every plugin's estimator is wrapped by ``checked``: an estimate of the wrong shape, with a NaN
or inf, or a covariance that is not a covariance raises ``EstimateError`` (a ValueError)
naming the method, so the node logs it and drops the frame, and a study's pre-flight fails the
method's conditions with that line.
"""
from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from tissue_contract.grid import COLS, ROWS
from tissue_contract.observation import Observation

from .belief import Belief
from .interface import Estimate, Estimator, Registration, Settings

MESH_SHAPE = (ROWS, COLS, 2)
COVARIANCE_SHAPE = (ROWS, COLS, 3)


class EstimateError(ValueError):
    """A plugin's estimate that cannot be used."""


def bare_registration(name: str, factory: Callable[[str], Any]) -> Registration:
    """The registration of a bare factory ``factory(scenario) -> estimator``: no model file,
    no fusion, no true mesh."""

    def build(scenario: str, path: Path | None, settings: Settings) -> Estimator:
        return _adapted(factory(scenario), name)

    return Registration(name, build)


def _adapted(estimator: Any, name: str) -> Estimator:
    full = callable(getattr(estimator, "estimate_full", None))
    if full and all(hasattr(estimator, a) for a in ("method", "needs_true_mesh", "fuses")):
        return estimator
    if not full and not callable(getattr(estimator, "estimate", None)):
        raise TypeError(f"method {name!r}: its factory returned a {type(estimator).__name__}, "
                        "which has no estimate(observation) -> mesh")
    return _MeshOnly(estimator, name, full)


class _MeshOnly:
    """A plugin estimator seen through the full interface."""

    needs_true_mesh = False
    fuses = False

    def __init__(self, inner: Any, method: str, full: bool = False) -> None:
        self.inner, self.method, self._full = inner, method, full

    def estimate_full(self, observation: Observation, true_mesh: np.ndarray | None = None,
                      prior: Belief | None = None) -> Estimate:
        if self._full:
            return self.inner.estimate_full(observation)
        return Estimate(self.inner.estimate(observation), None)

    def estimate(self, observation: Observation,
                 true_mesh: np.ndarray | None = None) -> np.ndarray:
        return self.estimate_full(observation, true_mesh).mesh


class _Checked:
    """A plugin estimator whose every estimate is checked (``check_estimate``)."""

    def __init__(self, inner: Estimator, method: str) -> None:
        self.inner, self.method = inner, method
        self.needs_true_mesh = bool(getattr(inner, "needs_true_mesh", False))
        self.fuses = bool(getattr(inner, "fuses", False))

    def __getattr__(self, name: str) -> Any:  # propagate, robustness, ... of a full plugin
        return getattr(self.inner, name)

    def estimate_full(self, observation: Observation, true_mesh: np.ndarray | None = None,
                      prior: Belief | None = None) -> Estimate:
        # A plugin that needs neither need not take ``true_mesh`` or ``prior``.
        if prior is not None:
            result = self.inner.estimate_full(observation, true_mesh, prior)
        elif true_mesh is not None:
            result = self.inner.estimate_full(observation, true_mesh)
        else:
            result = self.inner.estimate_full(observation)
        return check_estimate(result, self.method)

    def estimate(self, observation: Observation,
                 true_mesh: np.ndarray | None = None) -> np.ndarray:
        return self.estimate_full(observation, true_mesh).mesh


def checked(estimator: Estimator, entry: Registration) -> Estimator:
    """``estimator`` (a plugin's) with every estimate checked."""
    return _Checked(estimator, entry.name)


def check_estimate(result: Any, method: str) -> Estimate:
    """``result`` as a float32 ``Estimate``; EstimateError saying what is wrong with it."""
    if isinstance(result, np.ndarray):
        result = Estimate(result, None)
    if not isinstance(result, Estimate):
        raise EstimateError(f"method {method!r} returned a {type(result).__name__}, not an "
                            "Estimate or a (30, 30, 2) mesh")
    mesh = _finite(result.mesh, MESH_SHAPE, "mesh", method)
    covariance = None
    if result.covariance is not None:
        covariance = _finite(result.covariance, COVARIANCE_SHAPE, "covariance", method)
        xx, xy, yy = covariance[..., 0], covariance[..., 1], covariance[..., 2]
        if (xx < 0).any() or (yy < 0).any() or (xx * yy - xy * xy < -1e-12).any():
            raise EstimateError(f"method {method!r}: its covariance is not positive "
                                "semi-definite at every vertex")
    modes = None
    if result.modes is not None:
        if covariance is None:
            raise EstimateError(f"method {method!r}: posterior modes need a covariance")
        modes = np.asarray(result.modes)
        if modes.ndim != 4 or modes.shape[1:] != MESH_SHAPE:
            raise EstimateError(f"method {method!r}: modes of shape {modes.shape}, "
                                f"not (r, {ROWS}, {COLS}, 2)")
        modes = _finite(modes, modes.shape, "modes", method)
    return Estimate(mesh, covariance, result.belief, modes, int(result.discounted))


def _finite(values: Any, shape: tuple[int, ...], what: str, method: str) -> np.ndarray:
    array = np.asarray(values)
    if array.shape != shape:
        raise EstimateError(f"method {method!r}: its {what} has shape {array.shape}, "
                            f"not {shape}")
    if not np.issubdtype(array.dtype, np.number):
        raise EstimateError(f"method {method!r}: its {what} is {array.dtype}, not numbers")
    array = np.ascontiguousarray(array, dtype=np.float32)
    if not np.isfinite(array).all():
        raise EstimateError(f"method {method!r}: its {what} has {int((~np.isfinite(array)).sum())}"
                            " NaN or inf value(s)")
    return array
