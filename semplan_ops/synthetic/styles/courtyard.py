"""Style "courtyard": a closed perimeter block (yard 14-20 m a side, wings 9-12 m, eaves ~15 m, ring
hipped or flat roof) near the site centre, seven small two-storey houses (<= 70 m^2, gable or hipped) 4-12 m
from it and 4 m from each other, a paved yard (sometimes with a tree in it), a garden pond beside a house,
trees overhanging house roofs, a road with cars and tree clusters on gentle terrain."""

from __future__ import annotations

import math

import numpy as np
from shapely.geometry import Point, box

from semplan_ops.core.errors import ParameterError
from semplan_ops.core.params import SynthParams
from semplan_ops.synthetic.buildings import make_building
from semplan_ops.synthetic.mesh import Layout
from semplan_ops.synthetic.roads import place_cars, place_roads
from semplan_ops.synthetic.styles.common import count_dropped, fits, frame, place
from semplan_ops.synthetic.terrain import Terrain
from semplan_ops.synthetic.vegetation import make_tree, overhanging_trees, place_trees
from semplan_ops.synthetic.water import WaterBody, pond_beside

N_HOUSES = 7


def layout(rng, params: SynthParams, half: float, variety) -> Layout:
    terrain = Terrain(rng, params.terrain_amplitude_m, half)
    inner = box(-half, -half, half, half).buffer(-6.0)
    angle = rng.uniform(0, math.pi)
    block = place(rng, lambda: make_building("block", rng, rng.uniform(-0.15, 0.15, 2) * half, angle),
                  lambda b: inner.contains(b.footprint), 100)
    if block is None:
        raise ParameterError(f"courtyard site: a perimeter block does not fit on a {params.size_m} m site; "
                         "raise [synth] size_m (>= 70 m)")
    buildings = [block]
    u, v = frame(angle)
    reach = max(block.length, block.width) / 2 + 22.0

    def propose():
        du, dv = rng.uniform(-reach, reach, 2)
        turn = angle + (math.pi / 2 if rng.uniform() < 0.5 else 0.0) + rng.normal(0, 0.05)
        return make_building("house", rng, np.asarray(block.center) + du * u + dv * v, turn)

    def ok(h):
        fp = h.footprint
        others = [b.footprint for b in buildings[1:]]
        return fits(fp, inner, others, 4.0) and 4.0 <= fp.distance(block.footprint) <= 12.0

    for _ in range(N_HOUSES):
        h = place(rng, propose, ok, 400)
        if h is not None:
            buildings.append(h)
    fps = [b.footprint for b in buildings]
    yard = block.footprint.interiors[0]
    yard_poly = type(block.footprint)(yard)
    paved = [(yard_poly, "paving" if rng.uniform() < 0.6 else "gravel")]
    trees = []
    if rng.uniform() < 0.5:  # a tree in the yard, crown 1.5 m off the walls
        r = min(3.5, (math.sqrt(yard_poly.area) / 2 - 1.5) / 1.35)
        c = np.asarray(yard_poly.centroid.coords[0]) + rng.normal(0, 1.0, 2)
        if r > 1.5 and yard_poly.buffer(-1.5).contains(Point(c).buffer(r * 1.35)):
            trees.append(make_tree(rng, c, r, rng.uniform(8.0, 13.0), variety.tree_shapes[0]))
    pond = pond_beside(rng, buildings[int(rng.integers(1, len(buildings)))].footprint if len(buildings) > 1
                       else block.footprint, fps, half, radius=(3.5, 6.5), gap=(3.0, 6.0))
    ponds = [pond] if pond is not None else []
    houses = buildings[1:]
    over = overhanging_trees(rng, houses, 3, half, avoid=ponds, shapes=variety.tree_shapes)
    trees += over
    roads = place_roads(rng, 1, half, fps + ponds + [t.crown for t in trees])
    cars = place_cars(rng, min(params.n_cars, 4), roads, buildings, half)
    regular = place_trees(rng, params.n_trees, half, buildings, ponds, roads, cars, variety.tree_shapes)
    trees += regular
    waters = [WaterBody(p, "pond", variety.water_colour("dark")) for p in ponds]
    dropped = count_dropped(houses=(N_HOUSES, len(houses)), pond=(1, len(ponds)), overhanging_trees=(3, len(over)),
                            road=(1, len(roads)), cars=(min(params.n_cars, 4), len(cars)),
                            trees=(params.n_trees, len(regular)))
    return Layout(half, terrain, buildings, waters, roads, cars, trees, paved, dropped)
