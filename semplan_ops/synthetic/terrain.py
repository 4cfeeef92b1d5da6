"""Terrain of the synthetic generator: height fields z(x, y) in the LOCAL frame (metres)."""

from __future__ import annotations

import numpy as np


class Terrain:
    """Gentle terrain: a tilt plus three long waves, total range about `amplitude` metres."""

    def __init__(self, rng: np.random.Generator, amplitude: float, half: float):
        self.amplitude, self.half = amplitude, half
        self.tilt = rng.normal(0, 1, 2)
        self.tilt *= 0.35 / max(np.linalg.norm(self.tilt), 1e-9)
        self.k = rng.uniform(2 * np.pi / 250, 2 * np.pi / 80, (3, 1)) * \
            np.stack([np.cos(a := rng.uniform(0, np.pi, 3)), np.sin(a)], axis=1)
        self.phase = rng.uniform(0, 2 * np.pi, 3)

    def __call__(self, xy: np.ndarray) -> np.ndarray:
        """Heights (N,) at points (N,2), m."""
        waves = np.sin(xy @ self.k.T + self.phase).sum(axis=1) / 3.0
        return self.amplitude * 0.5 * (xy @ self.tilt / self.half + 0.65 * waves)


class SlopeTerrain:
    """A hillside rising `rise` metres across the site along the unit vector `direction` (2,), flat over the
    first `flat` fraction of the site (a floodplain, where a river runs), then a smooth S-shaped climb;
    gentle `Terrain` waves of `amplitude` metres on top."""

    def __init__(self, rng: np.random.Generator, rise: float, half: float, direction: np.ndarray,
                 flat: float = 0.25, amplitude: float = 1.0):
        self.rise, self.half, self.flat = rise, half, flat
        self.direction = np.asarray(direction, dtype=np.float64) / np.linalg.norm(direction)
        self.waves = Terrain(rng, amplitude, half)

    def along(self, xy: np.ndarray) -> np.ndarray:
        """Position across the slope (N,) in [0, 1] at the site's extent along `direction`."""
        extent = self.half * np.abs(self.direction).sum()
        return (xy @ self.direction + extent) / (2.0 * extent)

    def __call__(self, xy: np.ndarray) -> np.ndarray:
        t = np.clip((self.along(xy) - self.flat) / (1.0 - self.flat), 0.0, 1.0)
        return self.rise * t * t * (3.0 - 2.0 * t) + self.waves(xy)
