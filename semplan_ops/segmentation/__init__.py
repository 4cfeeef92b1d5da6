"""Semantic segmentation of the proxy mesh (paper 3.3): plane segments, features, classification."""
