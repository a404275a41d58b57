"""tissue_estimator: sheet state estimators and the estimator node.

- ``registry``: the methods by name (``METHODS``, ``make_estimator``, ``default_model_path``,
  ``fusing_methods``), read from the entry-point group ``tissue_estimator.methods``.
- ``interface``: what every estimator shares and what a new one provides (``Estimate``,
  ``Estimator``, ``Registration``, ``Settings``, ``Trainer``).
- The estimators, each with its registration: ``residual_mlp``, ``gaussian``,
  ``pca_latent`` (``learned``, ``pca_map``), ``baselines`` (``naive``, ``oracle``).
- Their parts: ``belief`` (Gaussian beliefs: conditioning, propagation), ``robust`` (screens
  before conditioning), ``gaussian_prior`` (the scenario prior and the gaussian model file),
  ``learned_mlp`` (the paper's MLP and its model file), ``pca``, ``safetensors_file`` (model
  files), ``calibration`` (95% ellipse coverage), ``fusion`` (``BeliefFilter``, the recursive filter).
- ``estimator_node``: the ROS node.
- ``training``: ``tissue-train`` and what only training needs (torch); the node never imports it.
"""

import tissue_contract  # noqa: F401  first: it pins the numerical kernels before numpy loads
