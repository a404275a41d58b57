"""The paper's study: its conditions, their parameters, launching graphs for them, the report,
and the experiment that runs them all (``tissue-experiment``)."""

import tissue_contract  # noqa: F401  first: it pins the numerical kernels before numpy loads
