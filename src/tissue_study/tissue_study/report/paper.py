"""The paper's figures, as printed: only the paper scenario is compared with them."""
from __future__ import annotations

from typing import Any

from ..study import STUDY_CANDIDATES


PAPER: dict[str, Any] = {
    "source": "Yang, Thompson, Konidaris: Deformable State Estimation for Autonomous Surgical "
              "Tissue Retraction Under Partial Observability",
    "scenario": "paper",
    "episodes": 200,
    "num_candidates": STUDY_CANDIDATES,
    "conditions": {
        "learned_1step": {"mean_improvement": 0.1055, "success_rate": 0.500},
        "oracle_1step": {"mean_improvement": 0.0989, "success_rate": 0.470},
        "naive_1step": {"mean_improvement": 0.0951, "success_rate": 0.455},
        "oracle_2step": {"mean_improvement": 0.0958, "success_rate": 0.450},
        "learned_2step": {"mean_improvement": 0.0941, "success_rate": 0.450, "recovery": 0.981},
    },
    "multi_step_gain_claimed": {"oracle": 0.073, "learned": 0.155},
    "oracle_analysis": {"candidates": [200, 500, 1000, 2000], "change_200_to_2000": 0.027,
                        "success_rate": 0.445, "ttest_ind_pvalue_200_vs_2000": 0.835},
    "distribution": {"fully_exposed_share": 0.57, "improvable_episodes": 89,
                     "oracle_successes_on_improvable": 89},
}
"""Keyed by our condition names (study.Condition.name). A constant as printed, written into
summary.json as it is."""
