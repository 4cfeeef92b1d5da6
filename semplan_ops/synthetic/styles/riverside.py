"""Style "riverside": terrain rising `terrain_rise_m` (20 m) across the site from a floodplain, a river
18-26 m wide along the floodplain (banks easing down to it), two or three sheds with mono-pitch roofs
4-10 m from the river, a six-storey slab and two-storey houses up the hillside, a road along the
slope, trees overhanging the sheds and tree clusters."""

from __future__ import annotations

import math

import numpy as np
from shapely.geometry import box

from semplan_ops.core.errors import ParameterError
from semplan_ops.core.params import SynthParams
from semplan_ops.synthetic.buildings import make_building
from semplan_ops.synthetic.mesh import Layout
from semplan_ops.synthetic.roads import place_cars, place_roads
from semplan_ops.synthetic.styles.common import count_dropped, fits, place
from semplan_ops.synthetic.terrain import SlopeTerrain
from semplan_ops.synthetic.vegetation import overhanging_trees, place_trees
from semplan_ops.synthetic.water import WaterBody, river

#: River width range, m.
RIVER_WIDTH = (18.0, 26.0)
#: Fraction of the site (along the slope) that is floodplain.
FLOODPLAIN = 0.3


def slope_direction(rng) -> np.ndarray:
    """Uphill unit vector (2,): an axis direction turned by up to 10 deg (the river then crosses the site)."""
    a = int(rng.integers(4)) * math.pi / 2 + math.radians(rng.uniform(-10.0, 10.0))
    return np.array([math.cos(a), math.sin(a)])


def layout(rng, params: SynthParams, half: float, variety) -> Layout:
    d = slope_direction(rng)
    terrain = SlopeTerrain(rng, params.terrain_rise_m, half, d, FLOODPLAIN,
                           amplitude=min(params.terrain_amplitude_m, 1.5))
    extent = half * np.abs(d).sum()
    # River centre at 12 % of the way up, running across the slope.
    along_c = extent * (2 * 0.12 - 1)
    flow = np.array([-d[1], d[0]])
    water = river(rng, half, flow, -along_c, RIVER_WIDTH)
    inner = box(-half, -half, half, half).buffer(-6.0)
    angle = math.atan2(flow[1], flow[0])
    buildings = []

    n_sheds = int(rng.integers(2, 4))
    for _ in range(n_sheds):
        def propose():
            t = rng.uniform(-0.8, 0.8) * half
            off = along_c + rng.uniform(RIVER_WIDTH[1] / 2 + 8.0, RIVER_WIDTH[1] / 2 + 22.0)
            return make_building("shed", rng, t * flow + off * d, angle + rng.normal(0, 0.08) +
                                 (math.pi if rng.uniform() < 0.5 else 0.0))

        def ok(b):
            g = b.footprint.distance(water)
            return fits(b.footprint, inner, [o.footprint for o in buildings], 8.0) and 4.0 <= g <= 10.0
        b = place(rng, propose, ok, 300)
        if b is not None:
            buildings.append(b)
    n_sheds_placed = len(buildings)
    uphill = [("slab", 1)] + [("house", int(rng.integers(2, 4)))]
    wanted_up = sum(n for _, n in uphill)
    for kind, n in uphill:
        for _ in range(n):
            def propose(kind=kind):
                t = rng.uniform(-0.85, 0.85) * half
                lo = 0.4 if kind == "slab" else 0.35
                off = extent * (2 * rng.uniform(lo, 0.85) - 1)
                return make_building(kind, rng, t * flow + off * d, angle + rng.normal(0, 0.1))

            taken = [o.footprint for o in buildings] + [water]
            b = place(rng, propose, lambda b: fits(b.footprint, inner, taken, 12.0), 300)
            if b is not None:
                buildings.append(b)
    if not buildings:
        raise ParameterError(f"riverside site: no building fits on a {params.size_m} m site; raise [synth] size_m")
    fps = [b.footprint for b in buildings]
    sheds = buildings[:n_sheds_placed]
    over = overhanging_trees(rng, sheds, 2, half, avoid=[water], shapes=variety.tree_shapes)
    roads = place_roads(rng, 1, half, fps + [water] + [t.crown for t in over])
    cars = place_cars(rng, min(params.n_cars, 4), roads, buildings, half)
    regular = place_trees(rng, params.n_trees, half, buildings, [water], roads, cars, variety.tree_shapes)
    waters = [WaterBody(water, "river", variety.water_colour("brown"), bank=5.0)]
    dropped = count_dropped(sheds=(n_sheds, n_sheds_placed),
                            hillside_buildings=(wanted_up, len(buildings) - n_sheds_placed),
                            overhanging_trees=(2, len(over)), road=(1, len(roads)),
                            cars=(min(params.n_cars, 4), len(cars)), trees=(params.n_trees, len(regular)))
    return Layout(half, terrain, buildings, waters, roads, cars, over + regular, dropped=dropped)
