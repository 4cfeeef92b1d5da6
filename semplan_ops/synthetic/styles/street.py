"""Style "street": parallel rows of street blocks (12-16 m deep, eaves ~15 m, gable / hipped / flat roofs)
with streets 8-10 m wide between the facades and cross streets cutting the rows, the grid turned by up
to 15 deg; asphalt streets with parked cars, a few street trees in front of the facades, and trees on
the open ground around the grid, on gentle terrain."""

from __future__ import annotations

import math

import numpy as np
from shapely.geometry import LineString, box

from semplan_ops.core.errors import ParameterError
from semplan_ops.core.params import SynthParams
from semplan_ops.synthetic.buildings import make_building
from semplan_ops.synthetic.mesh import Layout
from semplan_ops.synthetic.roads import place_cars
from semplan_ops.synthetic.styles.common import count_dropped, frame
from semplan_ops.synthetic.terrain import Terrain
from semplan_ops.synthetic.vegetation import make_tree, place_trees

#: Street width between facing facades, m.
STREET_WIDTH = (8.0, 10.0)
_MARGIN = 10.0


def layout(rng, params: SynthParams, half: float, variety) -> Layout:
    terrain = Terrain(rng, params.terrain_amplitude_m, half)
    angle = math.radians(rng.uniform(-15.0, 15.0))
    u, v = frame(angle)
    side = (2 * half - 2 * _MARGIN) / (abs(math.cos(angle)) + abs(math.sin(angle)))
    a = side / 2
    # Rows across v: depth, then a street; the grid is centred on the site afterwards.
    rows, pos = [], 0.0
    while True:
        depth = rng.uniform(12.0, 16.0)
        if pos + depth > side:
            break
        rows.append((pos, depth))
        pos += depth + rng.uniform(*STREET_WIDTH)
    if len(rows) < 2:
        raise ParameterError(f"street site: {params.size_m} m holds fewer than two rows of blocks; raise [synth] "
                         "size_m (>= 80 m)")
    shift_v = (side - (rows[-1][0] + rows[-1][1])) / 2 - a
    # Cross streets: the same positions for every row, so they run straight across the grid.
    n_cross = 1 if side < 140 else 2
    cuts = np.sort(rng.uniform(-a + 22.0, a - 22.0, n_cross)) if side > 60 else np.zeros(0)
    cut_w = rng.uniform(*STREET_WIDTH, len(cuts))
    for i in range(1, len(cuts)):  # keep blocks >= 20 m long
        cuts[i] = max(cuts[i], cuts[i - 1] + cut_w[i - 1] / 2 + cut_w[i] / 2 + 20.0)
    edges = [-a] + [x for c, w in zip(cuts, cut_w) for x in (c - w / 2, c + w / 2)] + [a]
    buildings, roads = [], []
    for v0, depth in rows:
        vc = v0 + depth / 2 + shift_v
        for x0, x1 in zip(edges[0::2], edges[1::2]):
            if x1 - x0 < 12.0:
                continue
            c = (x0 + x1) / 2 * u + vc * v
            buildings.append(make_building("row", rng, c, angle, length=x1 - x0, width=depth))
    for (v0, d0), (v1, _) in zip(rows[:-1], rows[1:]):
        width = v1 - (v0 + d0)
        vm = v0 + d0 + width / 2 + shift_v
        roads.append((LineString([-a * u + vm * v, a * u + vm * v]), width))
    for c, w in zip(cuts, cut_w):
        lo, hi = rows[0][0] + shift_v, rows[-1][0] + rows[-1][1] + shift_v
        roads.append((LineString([c * u + lo * v, c * u + hi * v]), w))
    site = box(-half, -half, half, half)
    roads = [(line.intersection(site), w) for line, w in roads]
    cars = place_cars(rng, params.n_cars, roads[:len(rows) - 1], buildings, half, clear=0.8)
    # Street trees: on a street's centre line, crowns 2.5-3.5 m, below the eaves, in front of the facades.
    street_trees = []
    n_street = min(8, 2 * (len(rows) - 1))
    for _ in range(n_street):
        line, w = roads[int(rng.integers(len(rows) - 1))]
        p = np.asarray(line.interpolate(rng.uniform(0.1, 0.9), normalized=True).coords[0])
        if all(np.hypot(*(p - t.center)) > 12.0 for t in street_trees) and \
                all(np.hypot(*(p - c.center)) > 4.0 for c in cars):
            street_trees.append(make_tree(rng, p, rng.uniform(2.5, 3.5), rng.uniform(8.0, 13.0),
                                          variety.tree_shapes[0]))
    regular = place_trees(rng, params.n_trees, half, buildings, [], roads, cars, variety.tree_shapes)
    dropped = count_dropped(cars=(params.n_cars, len(cars)), street_trees=(n_street, len(street_trees)),
                            trees=(params.n_trees, len(regular)))
    return Layout(half, terrain, buildings, [], roads, cars, street_trees + regular, dropped=dropped)
