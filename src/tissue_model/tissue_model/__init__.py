"""The sheet model shared by simulator, estimator and planner: physics (pulls and relaxation),
rasterised exposure, scenarios, the nominal sensor model and the grasp rule.

Plain numpy; it depends on ``tissue_contract`` only.
"""

import tissue_contract  # noqa: F401  first: it pins the numerical kernels before numpy loads
