"""tissue_planner."""

import tissue_contract  # noqa: F401  first: it pins the numerical kernels before numpy loads
