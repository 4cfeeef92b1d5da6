"""Ant colony optimisation (MMAS + 2-opt/Or-opt) and the LKH reference on the collapsed graph."""

import numpy as np
import pytest

from semplan_ops.route.aco import _local_search, _solver_matrix, check_tour, solve_aco, solve_lkh, solve_route, tour_energy
from semplan_ops.route.energy import EnergyModel, build_energy_graph
from semplan_ops.core.params import RouteParams
from route_scenes import box_site

D_SAFE = 5.0


def random_graph(n_points=40, n_strips=10, seed=0, obstacle=True):
    """Energy graph of random views over a 100 m x 100 m site (a 15 m high box in the middle), n_strips strips of 4."""
    views, collider = box_site(n_points, n_strips, seed, obstacle)
    model = EnergyModel.from_params(RouteParams())
    return build_energy_graph(views, collider, D_SAFE, model, home=[2, 2, 0])


def test_same_seed_gives_the_same_route():
    g = random_graph()
    a = solve_aco(g, RouteParams(seed=3, aco_iterations=60))
    b = solve_aco(g, RouteParams(seed=3, aco_iterations=60))
    assert np.array_equal(a.node_order, b.node_order) and a.energy_j == b.energy_j


def test_aco_matches_lkh_on_a_small_instance_and_keeps_strips_whole():
    g = random_graph(seed=1)
    lkh = solve_lkh(g, runs=3)
    for seed in (0, 1):
        aco = solve_aco(g, RouteParams(seed=seed))
        check_tour(g, aco.node_order)
        assert aco.energy_j <= 1.01 * lkh.energy_j
    check_tour(g, lkh.node_order)
    pos = np.argsort(lkh.node_order)
    gap = np.abs(pos[g.strip_nodes[:, 0]] - pos[g.strip_nodes[:, 1]])
    assert np.all((gap == 1) | (gap == g.n_nodes - 1))


def test_tour_energy_is_the_directed_sum_and_direction_free():
    g = random_graph(n_points=10, n_strips=3, seed=2)
    r = solve_aco(g, RouteParams(aco_iterations=30))
    t = r.node_order
    legs = 0.0
    for a, b in zip(t, np.roll(t, -1)):
        if g.node_partner[a] == b:
            s = np.searchsorted(g.strip_ids, g.node_strip[a])
            legs += g.strip_cost[s, 0] if g.strip_nodes[s, 0] == a else g.strip_cost[s, 1]
        else:
            legs += g.cost[a, b]
    assert r.energy_j == pytest.approx(legs + g.n_photos * g.photo_energy_j)
    # Climbs and descents cancel around a closed tour: flying it backwards costs the same.
    backwards = np.r_[t[0], t[1:][::-1]]
    assert tour_energy(g, backwards) == pytest.approx(r.energy_j, rel=1e-12)


def test_local_search_untangles_a_circle():
    n = 40
    ang = np.linspace(0, 2 * np.pi, n, endpoint=False)
    xy = np.c_[np.cos(ang), np.sin(ang)] * 100
    d = np.linalg.norm(xy[:, None] - xy[None], axis=2)
    cand = np.argsort(d + np.diag(np.full(n, np.inf)), axis=1)[:, :10].astype(np.int64)
    t = np.random.default_rng(0).permutation(n).astype(np.int64)
    _local_search(d, t, cand, np.full(n, -1, dtype=np.int64), np.ones(n, dtype=bool))
    length = sum(d[a, b] for a, b in zip(t, np.roll(t, -1)))
    assert length == pytest.approx(n * 2 * 100 * np.sin(np.pi / n), rel=1e-9)


def test_local_search_never_breaks_a_forced_edge():
    rng = np.random.default_rng(4)
    n = 30
    xy = rng.uniform(0, 100, (n, 2))
    d = np.linalg.norm(xy[:, None] - xy[None], axis=2)
    partner = np.full(n, -1, dtype=np.int64)
    partner[[0, 17, 5, 22]] = [17, 0, 22, 5]  # two far-apart "strips"
    d[0, 17] = d[17, 0] = d[5, 22] = d[22, 5] = 0.0
    cand = np.argsort(d + np.diag(np.full(n, np.inf)), axis=1)[:, :8].astype(np.int64)
    t = np.r_[0, 17, 5, 22, np.setdiff1d(np.arange(n), [0, 17, 5, 22])].astype(np.int64)
    rng.shuffle(t[4:])
    _local_search(d, t, cand, partner, np.ones(n, dtype=bool))
    pos = np.argsort(t)
    for a, b in ((0, 17), (5, 22)):
        assert abs(pos[a] - pos[b]) in (1, n - 1)
    assert np.array_equal(np.sort(t), np.arange(n))


def test_solve_route_dispatches_on_solver():
    g = random_graph(n_points=8, n_strips=2, seed=5, obstacle=False)
    assert solve_route(g, RouteParams(solver="lkh")).solver == "lkh"
    assert solve_route(g, RouteParams(aco_iterations=10)).solver == "aco"


def test_solver_matrix_zeroes_strip_edges_and_is_symmetric():
    g = random_graph(n_points=5, n_strips=3, seed=6)
    d = _solver_matrix(g)
    assert np.allclose(d, d.T)
    assert np.all(d[g.strip_nodes[:, 0], g.strip_nodes[:, 1]] == 0)


def test_switch_charge_between_classes_not_between_buildings():
    # groups: home -1, buildings 0 and 1, ground -3, vegetation -4
    g = random_graph(n_points=5, n_strips=0, seed=6)
    g.node_cluster = np.array([-1, 0, 1, 0, -3, -4], dtype=np.int64)[:g.n_nodes]
    d = _solver_matrix(g, cluster_switch_j=400.0) - _solver_matrix(g)
    assert d[1, 2] == 0 and d[1, 3] == 0  # building to building: no charge
    assert d[1, 4] == 400 and d[4, 5] == 400 and d[2, 5] == 400  # building / ground / vegetation
    assert np.all(d[0] == 0) and np.all(d[:, 0] == 0)  # home legs
