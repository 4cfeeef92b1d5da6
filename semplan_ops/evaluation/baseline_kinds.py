"""The comparison baselines by name (`evaluation.baselines.baseline_views` builds them), in a module of
their own so the asset definitions name them without importing the baseline builders (open3d)."""

BASELINE_KINDS = ("geometric", "oblique")
