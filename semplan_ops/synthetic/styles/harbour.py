"""Style "harbour": the sea along one side of the site and a basin cut into the land from it (25-40 m wide,
40-70 m long), one flat water surface 1.5-2.5 m below paved quays; warehouses (gabled halls, mono-pitch
and flat sheds) 4-8 m from the quay edges, a six-storey slab behind them, a road behind the quays with
cars, and a few trees, on nearly flat ground."""

from __future__ import annotations

import math

import numpy as np
import shapely
from shapely.geometry import box

from semplan_ops.core.errors import ParameterError
from semplan_ops.core.params import SynthParams
from semplan_ops.synthetic.buildings import make_building
from semplan_ops.synthetic.mesh import Layout
from semplan_ops.synthetic.roads import place_cars, place_roads
from semplan_ops.synthetic.styles.common import count_dropped, fits, frame, place
from semplan_ops.synthetic.terrain import Terrain
from semplan_ops.synthetic.vegetation import place_trees
from semplan_ops.synthetic.water import WaterBody

#: Basin width range, m.
BASIN_WIDTH = (25.0, 40.0)
_QUAY = 14.0


def layout(rng, params: SynthParams, half: float, variety) -> Layout:
    terrain = Terrain(rng, min(params.terrain_amplitude_m, 0.8), half)
    turn = int(rng.integers(4)) * math.pi / 2
    seaward, across = frame(turn)
    sea_depth = rng.uniform(25.0, 40.0) * params.size_m / 200.0
    width = rng.uniform(*BASIN_WIDTH)
    length = min(rng.uniform(40.0, 70.0), 2 * half - sea_depth - 30.0)
    offset = rng.uniform(-0.3, 0.3) * half
    # In the frame (s along `seaward`, t along `across`): the sea is s < -half + sea_depth, the basin a
    # rectangle from the sea inland.
    s0 = -half + sea_depth
    out = half + 1.0  # the water runs 1 m past the border so the border's vertices lie in it
    corners = np.array([[-out, -out], [s0, -out], [s0, offset - width / 2], [s0 + length, offset - width / 2],
                        [s0 + length, offset + width / 2], [s0, offset + width / 2], [s0, out], [-out, out]])
    water = shapely.Polygon(corners[:, :1] * seaward + corners[:, 1:] * across)
    quay = water.buffer(_QUAY, join_style="mitre").difference(water).intersection(box(-half, -half, half, half))
    inner = box(-half, -half, half, half).buffer(-6.0)
    angle = turn
    buildings = []
    kinds = [("hall", {}), ("shed", {}), ("shed", {"roof": "flat"}), ("hall", {"roof": "flat"}), ("shed", {})]
    for kind, opts in kinds:
        def propose(kind=kind, opts=opts):
            if rng.uniform() < 0.6:  # along the basin
                s = rng.uniform(s0, s0 + length + 30.0)
                t = offset + rng.choice([-1, 1]) * (width / 2 + rng.uniform(8.0, 30.0))
            else:  # along the sea front
                s, t = s0 + rng.uniform(6.0, 20.0), rng.uniform(-half, half)
            return make_building(kind, rng, s * seaward + t * across, angle + rng.normal(0, 0.03), **opts)

        def ok(b):
            g = b.footprint.distance(water)
            return fits(b.footprint, inner, [o.footprint for o in buildings], 6.0) and 4.0 <= g <= 8.0
        b = place(rng, propose, ok, 400)
        if b is not None:
            buildings.append(b)
    n_sheds = len(buildings)

    def propose_slab():
        s = rng.uniform(s0 + 20.0, half - 10.0)
        t = rng.uniform(-half, half)
        return make_building("slab", rng, s * seaward + t * across, angle + math.pi / 2 * rng.integers(2))
    taken = [o.footprint for o in buildings] + [water]
    slab = place(rng, propose_slab, lambda b: fits(b.footprint, inner, taken, 12.0), 300)
    if slab is not None:
        buildings.append(slab)
    if not buildings:
        raise ParameterError(f"harbour site: no building fits beside the basin on a {params.size_m} m site; "
                         "raise [synth] size_m (>= 120 m)")
    fps = [b.footprint for b in buildings]
    paved = [(quay, "paving" if rng.uniform() < 0.5 else "asphalt")]
    roads = place_roads(rng, 1, half, fps + [water])
    cars = place_cars(rng, params.n_cars, roads, buildings, half)
    n_trees = max(0, params.n_trees // 3)
    trees = place_trees(rng, n_trees, half, buildings, [water, quay], roads, cars, variety.tree_shapes)
    waters = [WaterBody(water, "basin", variety.water_colour("dark" if rng.uniform() < 0.5 else "reflecting grey"),
                        drop=float(rng.uniform(1.5, 2.5)))]
    dropped = count_dropped(warehouses=(len(kinds), n_sheds), slab=(1, 0 if slab is None else 1), road=(1, len(roads)),
                            cars=(params.n_cars, len(cars)), trees=(n_trees, len(trees)))
    return Layout(half, terrain, buildings, waters, roads, cars, trees, paved, dropped)
