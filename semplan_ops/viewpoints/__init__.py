"""Viewpoints (paper 3.4.2): camera model, reconstructability, flight strips and view selection."""
