"""Photo targets (paper 3.4.1): Polyfit building models, terrain outlines, target decomposition."""
