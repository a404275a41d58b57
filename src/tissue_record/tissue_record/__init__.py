"""A run's files without ROS: the run-folder layout, metrics, params files and bags (writing,
reading, recovering). Used by the runner, the study, the report and offline tools."""

import tissue_contract  # noqa: F401  first: it pins the numerical kernels before numpy loads
