"""Style "suburb": the original generator's site (the bundled demo is seed 1) — a tower, L and U blocks,
gable, hipped and flat boxes scattered with `building_gap_m` clearance on gentle terrain, blob ponds,
straight roads with cars and tree clusters kept clear of the buildings."""

from __future__ import annotations

import math

import numpy as np
from shapely.geometry import box

from semplan_ops.core.errors import ParameterError
from semplan_ops.core.params import SynthParams
from semplan_ops.synthetic.buildings import Extrusion, make_building
from semplan_ops.synthetic.mesh import Layout
from semplan_ops.synthetic.roads import place_cars, place_roads
from semplan_ops.synthetic.terrain import Terrain
from semplan_ops.synthetic.vegetation import place_trees
from semplan_ops.synthetic.water import WaterBody, place_ponds


def site_kinds(params: SynthParams) -> list[str]:
    """The building kinds of a suburb site, large footprints first."""
    order = ["L", "U", "gable", "hipped", "box"]
    kinds = (["tower"] if params.include_tower and params.n_buildings > 0 else [])
    while len(kinds) < params.n_buildings:
        kinds.append(order[(len(kinds) - (1 if params.include_tower else 0)) % len(order)])
    # Large footprints first: rejection sampling then still finds room for the small ones.
    rank = {"U": 0, "L": 1, "tower": 2, "box": 3, "gable": 4, "hipped": 5}
    return sorted(kinds, key=rank.__getitem__)


def place_buildings(rng, params: SynthParams, half: float) -> list[Extrusion]:
    """Rejection-sample building poses keeping `building_gap_m` to each other and to the site border.
    When a building finds no room, the whole layout restarts with plans 15 % smaller (down to 38 %),
    so small sites still get every building."""
    inner = box(-half, -half, half, half).buffer(-params.building_gap_m)
    kinds = site_kinds(params)
    for scale in 0.85 ** np.arange(7):
        placed: list[Extrusion] = []
        for kind in kinds:
            for _ in range(200):
                angle = rng.uniform(0.0, math.pi)
                b = make_building(kind, rng, rng.uniform(-half, half, 2), angle, float(scale))
                fp = b.footprint
                if inner.contains(fp) and all(fp.distance(o.footprint) >= params.building_gap_m for o in placed):
                    placed.append(b)
                    break
            else:
                break
        if len(placed) == len(kinds):
            return placed
    raise ParameterError(
        f"synthetic site: could not place {len(kinds)} buildings ({', '.join(kinds)}) with "
        f"{params.building_gap_m} m gaps on a {params.size_m} m site, even at 38 % of their size; lower [synth] "
        "n_buildings or building_gap_m, or raise size_m")


def layout(rng, params: SynthParams, half: float, variety) -> Layout:
    """The suburb layout; `variety` (a `Variety`) gives the tree shapes and water colour."""
    terrain = Terrain(rng, params.terrain_amplitude_m, half)
    buildings = place_buildings(rng, params, half)
    ponds = place_ponds(rng, params.n_water, half, buildings)
    roads = place_roads(rng, params.n_roads, half, [b.footprint for b in buildings] + ponds)
    cars = place_cars(rng, params.n_cars, roads, buildings, half)
    trees = place_trees(rng, params.n_trees, half, buildings, ponds, roads, cars, variety.tree_shapes)
    waters = [WaterBody(p, "pond", variety.water_colour("blue-grey")) for p in ponds]
    dropped = {"ponds": params.n_water - len(ponds), "roads": params.n_roads - len(roads),
               "cars": params.n_cars - len(cars), "trees": params.n_trees - len(trees)}
    return Layout(half, terrain, buildings, waters, roads, cars, trees, dropped={k: v for k, v in dropped.items() if v})
