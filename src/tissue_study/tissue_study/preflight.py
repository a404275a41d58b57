"""A plugin estimator tried before its conditions start: one seeded observation, in process.

A plugin that does not load, whose factory raises, or whose estimate raises, has the wrong
shape or a NaN (``tissue_estimator.plugin.check_estimate``) fails its conditions with one line
saying so, before any graph runs them; the other conditions run. The built-ins are not tried
(the suite does). No rclpy.
"""
from __future__ import annotations

import functools

import numpy as np

from tissue_estimator.registry import METHODS, broken_methods, is_builtin, make_estimator
from tissue_model.observation import observe
from tissue_model.scenarios import get_scenario, sample_states

PREFLIGHT_SEED = 12345
"""The seed of the state and the observation a plugin is tried on."""


@functools.cache
def preflight(method: str, scenario: str) -> str | None:
    """None if ``method`` is a built-in, an outside node's name, or a plugin that answers a
    seeded observation of ``scenario`` with a usable estimate; else one line why not."""
    broken = broken_methods().get(method)
    if broken is not None:
        return f"estimator plugin {method!r} does not load: {broken}"
    if method not in METHODS or is_builtin(method):
        return None
    try:
        estimator = make_estimator(method, scenario)
        rng = np.random.default_rng(PREFLIGHT_SEED)
        state = sample_states(get_scenario(scenario), rng, 1).states[0]
        observation = observe(state, rng)
        estimator.estimate_full(observation, state if estimator.needs_true_mesh else None)
    except Exception as err:  # noqa: BLE001 - whatever a plugin raises is its line
        return f"estimator plugin {method!r} failed on a {scenario} observation: " \
               f"{type(err).__name__}: {err}"
    return None
