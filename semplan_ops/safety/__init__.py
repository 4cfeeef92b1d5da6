"""Flight safety (paper 3.5): DSM safety shell and RTK sky-view check."""
