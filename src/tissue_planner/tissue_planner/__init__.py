"""tissue_planner."""
