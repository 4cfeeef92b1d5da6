"""Water bodies of the synthetic generator: ponds, rivers and harbour basins, flat and below the ground."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from shapely.geometry import LineString, Polygon, box

#: Water colours (RGB in [0, 1]) a water body can take; "blue-grey" is the suburb style's.
WATER_COLORS: dict[str, tuple[float, float, float]] = {
    "blue-grey": (0.25, 0.34, 0.40),
    "dark": (0.09, 0.11, 0.12),
    "green": (0.20, 0.31, 0.22),
    "brown": (0.36, 0.30, 0.20),
    "reflecting grey": (0.56, 0.59, 0.62),
}


@dataclass(frozen=True)
class WaterBody:
    """A flat water surface. outline: shapely Polygon (LOCAL m); kind: "pond" | "river" | "basin";
    colour: a WATER_COLORS name; drop: the surface lies this far below the lowest ground on its rim, m
    (None = 0.3-0.5 m drawn when meshing); bank: the ground within this distance eases down to the
    water's rim height (a bank), m (0 = the terrain meets the water edge as it is)."""

    outline: Polygon
    kind: str = "pond"
    colour: str = "blue-grey"
    drop: float | None = None
    bank: float = 0.0


def blob(rng, center, radius, n=48) -> Polygon:
    """A smooth random star-shaped blob (radius varies by up to ~30 %)."""
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    r = radius * (1 + 0.18 * np.cos(t - rng.uniform(0, 6.3)) + 0.10 * np.cos(2 * t - rng.uniform(0, 6.3))
                  + 0.05 * np.cos(3 * t - rng.uniform(0, 6.3)))
    return Polygon(np.column_stack([center[0] + r * np.cos(t), center[1] + r * np.sin(t)]))


def place_ponds(rng, n_water: int, half: float, buildings, radius=(9.0, 16.0), gap=6.0) -> list[Polygon]:
    """Up to `n_water` blob ponds inside the site (5 m margin), more than `gap` m from every footprint and
    4 m from each other (300 tries each)."""
    site_inner = box(-half, -half, half, half).buffer(-5.0)
    fps = [b.footprint for b in buildings]
    waters: list[Polygon] = []
    for _ in range(n_water):
        for _ in range(300):
            w = blob(rng, rng.uniform(-half, half, 2), rng.uniform(*radius))
            if site_inner.contains(w) and all(w.distance(f) > gap for f in fps) and \
                    all(w.distance(o) > 4.0 for o in waters):
                waters.append(w)
                break
    return waters


def pond_beside(rng, building_fp: Polygon, others, half: float, radius=(8.0, 13.0), gap=(4.0, 8.0),
                tries: int = 200) -> Polygon | None:
    """A blob pond `gap` m (drawn) from `building_fp` and more than 3 m from the polygons `others`,
    inside the site (3 m margin); None when none fits in `tries`."""
    site_inner = box(-half, -half, half, half).buffer(-3.0)
    for _ in range(tries):
        r = rng.uniform(*radius)
        g = rng.uniform(*gap)
        ring = building_fp.exterior
        p = np.asarray(ring.interpolate(rng.uniform(0, ring.length)).coords[0])
        out = p - np.asarray(building_fp.centroid.coords[0])
        out /= max(np.linalg.norm(out), 1e-9)
        w = blob(rng, p + out * (r * 1.35 + g), r)
        if site_inner.contains(w) and w.distance(building_fp) >= gap[0] * 0.5 and \
                all(w.distance(o) > 3.0 for o in others):
            return w
    return None


def river(rng, half: float, direction: np.ndarray, offset: float, width=(18.0, 26.0)) -> Polygon:
    """A gently meandering river across the whole site along `direction` (2,), its centre line `offset` m
    from the site centre across it; width varies smoothly within `width` (m). Clipped to the site plus 1 m."""
    d = np.asarray(direction, dtype=np.float64) / np.linalg.norm(direction)
    n = np.array([-d[1], d[0]])
    s = np.linspace(-1.6 * half, 1.6 * half, 161)
    wl = rng.uniform(120.0, 260.0)
    centre = offset + rng.uniform(1.0, 4.0) * np.sin(2 * np.pi * s / wl + rng.uniform(0, 2 * np.pi))
    lo, hi = width
    w = lo + (hi - lo) * (0.5 + 0.5 * np.sin(2 * np.pi * s / rng.uniform(90.0, 200.0) + rng.uniform(0, 2 * np.pi)))
    axis = s[:, None] * d + centre[:, None] * n
    left = axis + (w / 2)[:, None] * n
    right = axis - (w / 2)[:, None] * n
    # Clipped 1 m outside the site so the border's own vertices lie in the water.
    poly = Polygon(np.concatenate([right, left[::-1]])).intersection(box(-half - 1, -half - 1, half + 1, half + 1))
    if poly.geom_type != "Polygon":  # a meander touching a corner: keep the main channel
        poly = max(poly.geoms, key=lambda g: g.area)
    return poly


def river_widths(outline: Polygon, direction: np.ndarray, within: Polygon, step: float = 5.0) -> np.ndarray:
    """Widths (k,) of a river outline measured across `direction` every `step` m along it, m; only cuts
    lying wholly in `within` (e.g. the site, where the outline is not clipped) count."""
    d = np.asarray(direction, dtype=np.float64) / np.linalg.norm(direction)
    n = np.array([-d[1], d[0]])
    minx, miny, maxx, maxy = outline.bounds
    r = math.hypot(maxx - minx, maxy - miny)
    c = np.asarray(outline.centroid.coords[0])
    out = []
    for s in np.arange(-r, r, step):
        p = c + s * d
        cut = LineString([p - r * n, p + r * n]).intersection(outline)
        if not cut.is_empty and cut.length > 0 and within.contains(cut):
            out.append(cut.length)
    return np.asarray(out)
