"""Roads and cars of the synthetic generator (cars are small boxes, labelled ground as SUM's vehicle folds)."""

from __future__ import annotations

import math

import numpy as np
from shapely.geometry import LineString, box

from semplan_ops.core.labels import GROUND
from semplan_ops.synthetic.buildings import Extrusion


def place_roads(rng, n_roads: int, half: float, obstacles, width=(6.0, 7.5)) -> list[tuple[LineString, float]]:
    """Straight roads across the site, clear of the `obstacles` polygons by 2 m: (centre line, width m)."""
    site = box(-half, -half, half, half)
    roads = []
    for _ in range(n_roads):
        for _ in range(300):
            p = rng.uniform(-half, half, 2)
            a = rng.uniform(0, math.pi)
            d = np.array([math.cos(a), math.sin(a)]) * 3 * half
            line = LineString([p - d, p + d]).intersection(site)
            w = rng.uniform(*width)
            if line.is_empty or line.length < half:
                continue
            strip = line.buffer(w / 2, cap_style="flat")
            if all(strip.distance(o) > 2.0 for o in obstacles):
                roads.append((line, w))
                break
    return roads


def place_cars(rng, n_cars: int, roads, buildings, half: float, clear: float = 3.0) -> list[Extrusion]:
    """Cars on the roads, aligned with them, 1 m apart, `clear` m from footprints and 1 m inside the site."""
    cars: list[Extrusion] = []
    if not roads:
        return cars
    fps = [b.footprint for b in buildings]
    inner = box(-half, -half, half, half).buffer(-1.0)
    for _ in range(n_cars):
        for _ in range(100):
            line, width = roads[rng.integers(len(roads))]
            (x0, y0), (x1, y1) = line.coords[0], line.coords[-1]
            heading = math.atan2(y1 - y0, x1 - x0)
            p = np.array(line.interpolate(rng.uniform(0.05, 0.95), normalized=True).coords[0])
            p += np.array([-math.sin(heading), math.cos(heading)]) * rng.choice([-1, 1]) * width / 4
            length, w = rng.uniform(4.0, 4.8), rng.uniform(1.7, 1.9)
            h = rng.uniform(1.4, 1.6)
            ring = np.array([(-length / 2, -w / 2), (length / 2, -w / 2), (length / 2, w / 2), (-length / 2, w / 2)])
            car = Extrusion("car", "flat", (float(p[0]), float(p[1])), heading, ring, length, w, h, h, GROUND)
            fp = car.footprint
            road = line.buffer(width / 2, cap_style="flat")
            if road.contains(fp) and inner.contains(fp) and all(fp.distance(o.footprint) > 1.0 for o in cars) and \
                    all(fp.distance(f) > clear for f in fps):
                cars.append(car)
                break
    return cars
