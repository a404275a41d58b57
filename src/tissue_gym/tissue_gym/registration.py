"""The environments' ids, registered with Gymnasium: one per scenario.

``import tissue_gym`` registers them (so does ``gymnasium.make("tissue_gym:<id>")``, which
imports the module named before the colon: Gymnasium 1.x's way to a plugin's environments;
its 0.26-0.29 releases also imported the ``gymnasium.envs`` entry points of setup.py).
"""
from __future__ import annotations

import gymnasium as gym

NAMESPACE = "tissue_gym"
ENV_IDS = {"paper": f"{NAMESPACE}/SheetPaper-v0", "beyond_edge": f"{NAMESPACE}/SheetBeyondEdge-v0"}
"""Scenario -> environment id (``tissue_model.scenarios.SCENARIOS``)."""
ENTRY_POINT = "tissue_gym.env:SheetEnv"
VECTOR_ENTRY_POINT = "tissue_gym.vector:SheetVectorEnv"
"""``gymnasium.make_vec(id, num_envs=N)`` (its default mode, ``vector_entry_point``): N episodes
batched in one ``SheetVectorEnv``."""


def register_envs() -> None:
    """Register every scenario's environment (again: a no-op)."""
    for scenario, env_id in ENV_IDS.items():
        if env_id not in gym.registry:
            gym.register(env_id, entry_point=ENTRY_POINT,
                         vector_entry_point=VECTOR_ENTRY_POINT, kwargs={"scenario": scenario},
                         disable_env_checker=False)
