"""Training: fitting and training the estimators' model files (``tissue-train``, ``cli``), and
what only training and the benchmarks need: the states after planner pulls (``rollouts``), the
geometry-regularised loss (``losses``). Torch lives here: neither the estimators nor the node
import this package; a method's ``Registration.trainer`` names its trainer here.

- ``learned_mlp``: the PCA and the paper's MLP (``tissue_estimator.learned_mlp``).
- ``gaussian_prior``: the ``gaussian`` model file (``tissue_estimator.gaussian_prior``).
- ``residual_mlp``: the residual network (``tissue_estimator.residual_mlp``).
"""
