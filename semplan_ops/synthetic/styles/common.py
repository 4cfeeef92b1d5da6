"""Placement helpers shared by the site styles."""

from __future__ import annotations

import math

import numpy as np
from shapely.geometry import Polygon


def fits(fp: Polygon, inner: Polygon, others, gap: float) -> bool:
    """Whether footprint `fp` lies in `inner` and at least `gap` m from every polygon of `others`."""
    return inner.contains(fp) and all(fp.distance(o) >= gap for o in others)


def place(rng, propose, accept, tries: int = 300):
    """The first of `tries` proposals `propose()` that `accept(x)` takes, or None."""
    for _ in range(tries):
        x = propose()
        if accept(x):
            return x
    return None


def frame(angle: float):
    """(u, v) unit vectors (2,) of a frame turned by `angle` rad about z."""
    return np.array([math.cos(angle), math.sin(angle)]), np.array([-math.sin(angle), math.cos(angle)])


def count_dropped(**wanted_and_placed) -> dict[str, int]:
    """{name: wanted - placed} for the names that lost something; arguments are (wanted, placed) pairs."""
    return {k: w - p for k, (w, p) in wanted_and_placed.items() if w > p}
