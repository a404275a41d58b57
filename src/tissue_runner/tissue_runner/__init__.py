"""The runner node (``tissue-runner``): episodes through the graph, measured and recorded, and
replay of its bags (``tissue-replay``). Imports neither the study, the estimators, the planner
nor the simulator."""

import tissue_contract  # noqa: F401  first: it pins the numerical kernels before numpy loads

