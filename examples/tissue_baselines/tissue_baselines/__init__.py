"""Two estimator plugins for ``tissue_estimator`` that interpolate the observed displacements
over the reference sheet, with no prior and no training: ``idw`` (inverse-distance weighting)
and ``tps`` (a smoothing thin-plate spline). Each module's ``make(scenario)`` is the factory its
entry point in the group ``tissue_estimator.methods`` names (setup.py)."""
