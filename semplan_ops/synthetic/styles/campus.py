"""Style "campus": an L block and a U block (flat roofs), a domed tower (dome top 33-37 m),
a gabled hall (40-60 x 18-26 m) and a six-storey slab, 12 m apart, a pond 5-9 m beside one of them, a
paved plaza round the tower, roads with cars, trees overhanging the hall and the L block, and tree
clusters, on gentle terrain."""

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
from semplan_ops.synthetic.terrain import Terrain
from semplan_ops.synthetic.vegetation import overhanging_trees, place_trees
from semplan_ops.synthetic.water import WaterBody, pond_beside

KINDS = ("U", "L", "hall", "slab", "domed_tower")
_GAP = 12.0


def layout(rng, params: SynthParams, half: float, variety) -> Layout:
    terrain = Terrain(rng, params.terrain_amplitude_m, half)
    inner = box(-half, -half, half, half).buffer(-8.0)
    base_angle = rng.uniform(0, math.pi)
    for scale in 0.85 ** np.arange(6):
        buildings = []
        for kind in KINDS:
            def propose(kind=kind):
                turn = base_angle + rng.integers(4) * math.pi / 2 + rng.normal(0, 0.04)
                return make_building(kind, rng, rng.uniform(-half, half, 2), turn, float(scale))
            b = place(rng, propose, lambda b: fits(b.footprint, inner, [o.footprint for o in buildings], _GAP), 300)
            if b is None:
                break
            buildings.append(b)
        if len(buildings) == len(KINDS):
            break
    else:
        raise ParameterError(f"campus site: {', '.join(KINDS)} do not fit {_GAP} m apart on a {params.size_m} m "
                         "site, even at 44 % of their size; raise [synth] size_m (>= 150 m)")
    fps = [b.footprint for b in buildings]
    tower = buildings[KINDS.index("domed_tower")]
    plaza = tower.footprint.buffer(8.0, join_style="mitre").difference(tower.footprint)
    paved = [(plaza, "paving")]
    host = buildings[int(rng.integers(len(buildings)))]
    pond = pond_beside(rng, host.footprint, [f for f in fps if f is not host.footprint] + [plaza], half,
                       radius=(9.0, 14.0), gap=(5.0, 9.0))
    ponds = [pond] if pond is not None else []
    over = overhanging_trees(rng, [buildings[KINDS.index("hall")], buildings[KINDS.index("L")]], 3, half,
                             avoid=ponds + [plaza], shapes=variety.tree_shapes)
    roads = place_roads(rng, min(params.n_roads, 2), half, fps + ponds + [plaza] + [t.crown for t in over])
    cars = place_cars(rng, params.n_cars, roads, buildings, half)
    regular = place_trees(rng, params.n_trees, half, buildings, ponds + [plaza], roads, cars, variety.tree_shapes)
    waters = [WaterBody(p, "pond", variety.water_colour("green"), bank=3.0) for p in ponds]
    dropped = count_dropped(pond=(1, len(ponds)), overhanging_trees=(3, len(over)),
                            roads=(min(params.n_roads, 2), len(roads)), cars=(params.n_cars, len(cars)),
                            trees=(params.n_trees, len(regular)))
    return Layout(half, terrain, buildings, waters, roads, cars, over + regular, paved, dropped)
