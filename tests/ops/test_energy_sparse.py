"""The sparse energy graph of big sites (issue 18): k nearest legs per node, the rest costed on demand."""

import numpy as np
import pytest

from semplan_ops.core.errors import InfeasiblePlanError, ParameterError
from semplan_ops.core.params import RouteParams
from semplan_ops.route.aco import check_tour, solve_aco, solve_lkh, tour_energy
from semplan_ops.route.energy import EnergyGraph, EnergyModel, build_energy_graph
from semplan_ops.route.sorties import plan_sorties, route_table, shell_violations
from route_scenes import box_site

D_SAFE = 5.0
HOME = [2.0, 2.0, 0.0]


def scene(n_points=40, n_strips=8, seed=0):
    """Views over a 100 m x 100 m site with a 20 m box (15 m high) in the middle: n_strips strips of 4
    views and n_points point views, all at least D_SAFE clear of the shell."""
    return box_site(n_points, n_strips, seed, point_z=(8.0, 40.0), clear_of=D_SAFE + 0.5)


def graphs(neighbours=6, **kw):
    views, collider = scene(**kw)
    model = EnergyModel.from_params(RouteParams())
    dense = build_energy_graph(views, collider, D_SAFE, model, HOME)
    sparse = build_energy_graph(views, collider, D_SAFE, model, HOME, neighbours=neighbours, dense_max_nodes=3)
    return dense, sparse, collider, model


def test_small_graphs_stay_dense_and_big_ones_store_a_few_legs_per_node():
    dense, sparse, _, _ = graphs()
    n = dense.n_nodes
    assert not dense.is_sparse and dense.cost.shape == (n, n)
    assert sparse.is_sparse and sparse.cost.size == 0
    assert sparse.n_legs < 0.5 * dense.n_legs
    # Every node keeps its 6 nearest, its strip partner and home; home keeps every node.
    degree = np.diff(sparse.leg_ptr)
    assert degree[0] == n - 1 and degree[1:].min() >= 7
    for a, b in sparse.strip_nodes:
        assert sparse.stored_leg(a, b) >= 0 and sparse.stored_leg(b, a) >= 0
    # The stored legs are the dense graph's, exactly.
    src = np.repeat(np.arange(n), degree)
    np.testing.assert_allclose(sparse.leg_cost, dense.cost[src, sparse.leg_to], rtol=1e-12)
    np.testing.assert_array_equal(sparse.node_xyz, dense.node_xyz)


def test_sparse_tour_costs_what_the_dense_tour_costs():
    dense, sparse, _, _ = graphs()
    a = solve_aco(dense, RouteParams())
    b = solve_aco(sparse, RouteParams())
    check_tour(sparse, b.node_order)
    assert b.energy_j == pytest.approx(tour_energy(sparse, b.node_order))
    assert b.energy_j <= 1.01 * a.energy_j
    assert b.energy_j <= 1.01 * solve_lkh(dense, runs=3).energy_j
    # The same tour on either graph: equal where the tour flies stored legs.
    assert tour_energy(dense, b.node_order) == pytest.approx(b.energy_j, rel=0.01)


def test_on_demand_legs_are_safe_and_never_cheaper_than_the_exact_leg():
    dense, sparse, collider, model = graphs(neighbours=3)
    n = dense.n_nodes
    ii, jj = np.nonzero(~np.eye(n, dtype=bool))
    demand = np.array([sparse.stored_leg(i, j) < 0 for i, j in zip(ii, jj)])
    ii, jj = ii[demand], jj[demand]
    assert len(ii) > 500 and np.all(ii > 0) and np.all(jj > 0)
    cost = sparse.leg_costs(ii, jj)
    assert np.all(cost >= dense.cost[ii, jj] - 1e-6)
    detoured = 0
    for i, j, e in zip(ii, jj, cost):
        va, vb = sparse.node_view_ids[i], sparse.node_view_ids[j]
        mid = sparse.detour(va, vb)
        path = np.vstack([sparse.node_xyz[i], mid, sparse.node_xyz[j]])
        assert not np.any(collider.segments_blocked(path[:-1], path[1:], D_SAFE))
        assert model.path_energy(path) == pytest.approx(e)
        detoured += len(mid) > 0
    # Legs across the box go over it.
    assert detoured > 50


def test_sorties_and_route_table_on_a_sparse_graph():
    _, sparse, collider, model = graphs()
    params = RouteParams(battery_wh=8.0)
    sorties = plan_sorties(sparse, solve_aco(sparse, params), params)
    assert sorties.n_sorties >= 2 and np.all(sorties.energy_j <= params.usable_battery_j)
    table = route_table(sparse, sorties, model)
    assert table.groupby("sortie")["leg_energy_j"].sum().to_numpy() == pytest.approx(sorties.energy_j)
    assert set(table.loc[table["view_id"] >= 0, "view_id"]) == set(sparse.view_ids)
    bad = shell_violations(table, sparse.home, collider, D_SAFE)
    assert len(bad["legs_too_close"]) == 0 and len(bad["views_too_close"]) == 0


def test_sparse_graph_round_trips_through_arrays():
    _, sparse, _, _ = graphs()
    arrays = sparse.to_arrays()
    assert all(isinstance(v, np.ndarray) for v in arrays.values())
    back = EnergyGraph.from_arrays(arrays)
    assert back.is_sparse and back.demand_cell == sparse.demand_cell
    for key, value in arrays.items():
        np.testing.assert_array_equal(back.to_arrays()[key], value)
    n = sparse.n_nodes
    a, b = np.nonzero(~np.eye(n, dtype=bool))
    np.testing.assert_array_equal(back.leg_costs(a, b), sparse.leg_costs(a, b))
    for va, vb in [(-1, 5), (3, 30), (30, 3)]:
        np.testing.assert_array_equal(back.detour(va, vb), sparse.detour(va, vb))


def test_sparse_parameters_are_validated():
    with pytest.raises(ParameterError, match="graph_neighbours"):
        RouteParams(graph_neighbours=1)
    with pytest.raises(ParameterError, match="dense_graph_max_nodes"):
        RouteParams(dense_graph_max_nodes=2)


def test_lkh_reads_every_leg_of_a_sparse_graph(monkeypatch):
    from semplan_ops.route import aco

    _, sparse, _, _ = graphs()
    n = sparse.n_nodes
    full = sparse.dense_cost()
    a, b = np.nonzero(~np.eye(n, dtype=bool))
    np.testing.assert_array_equal(full[a, b], sparse.leg_costs(a, b))
    assert np.all(np.diag(full) == 0)
    lkh = solve_lkh(sparse, runs=3)
    check_tour(sparse, lkh.node_order)
    assert solve_aco(sparse, RouteParams()).energy_j <= 1.01 * lkh.energy_j
    monkeypatch.setattr(aco, "_LKH_MAX_SPARSE_NODES", n - 1)
    with pytest.raises(InfeasiblePlanError, match="solver"):
        solve_lkh(sparse)
