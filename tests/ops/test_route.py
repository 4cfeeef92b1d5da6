"""Battery sorties (dynamic programming) and the route table (DESIGN.md route.parquet)."""

import itertools

import numpy as np
import pandas as pd
import pytest

from semplan_ops.route.aco import solve_aco
from semplan_ops.route.energy import EnergyModel, build_energy_graph
from semplan_ops.core.params import RouteParams
from semplan_ops.route.rows import ROUTE_COLUMNS, ROUTE_TABLE_COLUMNS, home_legs, leg_starts, sortie_ends
from semplan_ops.route.sorties import plan_sorties, route_summary, route_table, tour_units
from semplan_ops.safety.shell import DSMShell, ShellCollider
from semplan_ops.core.errors import InfeasiblePlanError

D_SAFE = 5.0


@pytest.fixture(scope="module")
def scene():
    """A 20 m box building between two facade-like strips (15 m off its west and east walls, 8 and 12 m
    up) plus point views around it; home in the south-west corner."""
    elev = np.zeros((90, 90))
    elev[35:55, 35:55] = 20.0
    collider = ShellCollider(DSMShell(elevation=elev, cell_size=1.0, origin_xy=np.zeros(2), base_z=-1.0))
    k = np.arange(5)
    west = np.c_[np.full(5, 20.0), 37 + 4 * k, np.full(5, 8.0)]
    east = np.c_[np.full(5, 70.0), 53 - 4 * k, np.full(5, 12.0)]
    points = np.array([[45, 15, 10], [45, 75, 14], [15, 15, 30], [75, 75, 30], [45, 45, 30]], dtype=float)
    xyz = np.vstack([west, east, points])
    views = pd.DataFrame({"view_id": np.arange(100, 100 + len(xyz)), "x": xyz[:, 0], "y": xyz[:, 1],
                          "z": xyz[:, 2], "pitch_deg": np.linspace(-10, -60, len(xyz)), "yaw_deg": 90.0,
                          "strip_id": np.r_[np.full(5, 1), np.full(5, 2), np.full(5, -1)],
                          "strip_order": np.r_[k, k, np.zeros(5, dtype=int)]})
    model = EnergyModel.from_params(RouteParams())
    graph = build_energy_graph(views, collider, D_SAFE, model, home=[3, 3, 0])
    route = solve_aco(graph, RouteParams(seed=0))
    return views, collider, model, graph, route


def _table(scene, params):
    views, collider, model, graph, route = scene
    sorties = plan_sorties(graph, route, params)
    return sorties, route_table(graph, sorties, model)


def test_route_table_columns_and_one_photo_per_view(scene):
    views, _, model, graph, route = scene
    sorties, table = _table(scene, RouteParams())
    assert list(table.columns) == list(ROUTE_TABLE_COLUMNS)
    assert table["order"].tolist() == list(range(len(table)))
    photos = table[table.view_id >= 0]
    assert sorted(photos.view_id) == sorted(views.view_id)
    assert sorties.n_sorties == 1
    assert table.leg_energy_j.sum() == pytest.approx(route.energy_j)
    row = photos.set_index("view_id").loc[views.view_id]
    assert np.allclose(row[["x", "y", "z"]].to_numpy(), views[["x", "y", "z"]].to_numpy())
    assert np.allclose(row.pitch_deg.to_numpy(), views.pitch_deg.to_numpy())
    assert table[["pitch_deg", "yaw_deg"]].notna().all().all()


def test_strips_are_flown_whole_and_in_order(scene):
    views, *_ = scene
    for params in (RouteParams(), RouteParams(battery_wh=2.5)):
        _, table = _table(scene, params)
        photos = table[table.view_id >= 0].reset_index(drop=True)
        for sid in (1, 2):
            ordered = views[views.strip_id == sid].sort_values("strip_order").view_id.tolist()
            rows = photos.index[photos.view_id.isin(ordered)]
            assert rows.max() - rows.min() == len(ordered) - 1  # contiguous among the photos
            assert photos.sortie[rows].nunique() == 1
            flown = photos.view_id[rows].tolist()
            assert flown in (ordered, ordered[::-1])


def test_no_leg_comes_closer_than_d_safe_to_the_shell(scene):
    _, collider, _, graph, _ = scene
    for params in (RouteParams(), RouteParams(battery_wh=2.5)):
        _, table = _table(scene, params)
        xyz = table[["x", "y", "z"]].to_numpy()
        a, b = xyz[:-1], xyz[1:]
        # The vertical take-off and landing at home are the only legs allowed near the ground.
        at_home = np.all(np.isclose(a, graph.home), axis=1) | np.all(np.isclose(b, graph.home), axis=1)
        blocked = collider.segments_blocked(a, b, D_SAFE * (1 - 1e-9))
        assert not blocked[~at_home].any()
        vertical = np.all(np.isclose(a[at_home, :2], b[at_home, :2]), axis=1)
        assert vertical.all()
    # The building sits between the two strips: some leg must have gone over it.
    assert (table.view_id == -1).sum() > 2 * table.sortie.nunique()


def test_each_sortie_fits_the_usable_battery(scene):
    _, _, model, graph, route = scene
    params = RouteParams(battery_wh=2.5)
    sorties, table = _table(scene, params)
    cap = 0.8 * 2.5 * 3600
    assert sorties.n_sorties > 1
    per = table.groupby("sortie").leg_energy_j.sum().to_numpy()
    assert np.allclose(per, sorties.energy_j)
    assert np.all(per <= cap + 1e-6)
    starts = table.groupby("sortie").head(1)
    ends = table.groupby("sortie").tail(1)
    assert np.allclose(starts[["x", "y"]].to_numpy(), graph.home[:2])
    assert np.allclose(ends[["x", "y", "z"]].to_numpy(), graph.home)
    summary = route_summary(table, graph.home, EnergyModel.from_params(params))
    assert summary["n_sorties"] == sorties.n_sorties and summary["n_images"] == 15
    assert summary["energy_wh"] == pytest.approx(per.sum() / 3600)
    assert summary["battery_pct"] == pytest.approx(per.sum() / (2.5 * 3600) * 100)
    assert summary["path_length_m"] > 0


def test_sortie_split_is_the_cheapest_feasible_one(scene):
    _, _, _, graph, route = scene
    params = RouteParams(battery_wh=2.5)
    sorties = plan_sorties(graph, route, params)
    entry, exit_ = tour_units(graph, route.node_order)
    k = len(entry)
    cap = sorties.capacity_j

    def energy(a, b):
        e = graph.cost[0, entry[a]] + graph.cost[exit_[b], 0]
        e += sum(graph.cost[exit_[u], entry[u + 1]] for u in range(a, b))
        for u in range(a, b + 1):
            e += graph.photo_energy_j
            if graph.node_partner[entry[u]] >= 0:
                s = np.searchsorted(graph.strip_ids, graph.node_strip[entry[u]])
                e += (graph.strip_cost[s, 0] if graph.strip_nodes[s, 0] == entry[u] else graph.strip_cost[s, 1])
                e += 4 * graph.photo_energy_j
        return e

    best = np.inf
    for cuts in itertools.product([False, True], repeat=k - 1):
        bounds = [0] + [i + 1 for i, c in enumerate(cuts) if c] + [k]
        es = [energy(a, b - 1) for a, b in zip(bounds[:-1], bounds[1:])]
        if max(es) <= cap:
            best = min(best, sum(es))
    assert sorties.energy_j.sum() == pytest.approx(best)


def test_battery_smaller_than_one_out_and_back_names_the_parameter(scene):
    _, _, _, graph, route = scene
    with pytest.raises(InfeasiblePlanError, match=r"\[route\] battery_wh"):
        plan_sorties(graph, route, RouteParams(battery_wh=0.5))


def test_home_legs_are_each_sorties_take_off_and_landing():
    sortie = np.array([1, 1, 1, 1, 2, 2, 2])
    first, last = sortie_ends(sortie)
    assert np.flatnonzero(first).tolist() == [0, 4] and np.flatnonzero(last).tolist() == [3, 6]
    assert np.flatnonzero(home_legs(sortie)).tolist() == [0, 3, 4, 6]
    xyz = np.arange(21.0).reshape(7, 3)
    home = np.array([-1.0, -1.0, -1.0])
    starts = leg_starts(xyz, sortie, home)
    assert (starts[[0, 4]] == home).all() and (starts[5] == xyz[4]).all()


def test_usable_battery_is_fraction_of_capacity():
    assert RouteParams(battery_wh=100.0, usable_battery_fraction=0.5).usable_battery_j == pytest.approx(180000.0)
