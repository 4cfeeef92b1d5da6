"""Plan evaluation: baselines, coverage by reconstructability, the plan report."""
