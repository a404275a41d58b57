"""The simulator: ``world.SheetWorld`` (episodes, observations, pulls) and its node ``sim_node``.

``world`` is plain numpy on top of ``tissue_model``; ``sim_node`` is the ROS shell around it.
"""

import tissue_contract  # noqa: F401  first: it pins the numerical kernels before numpy loads
