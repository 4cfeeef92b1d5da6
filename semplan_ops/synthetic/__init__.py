"""Synthetic proxy-mesh sites with ground-truth labels."""
