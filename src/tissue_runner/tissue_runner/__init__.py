"""tissue_runner."""
