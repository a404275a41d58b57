"""tissue_estimator."""
