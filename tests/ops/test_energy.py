"""Energy model (§3.6) and the collapsed energy graph."""

import math

import numpy as np
import pandas as pd
import pytest

from semplan_ops.route.energy import G_ACC, EnergyGraph, EnergyModel, _blocked, _dilated_shell, build_energy_graph
from semplan_ops.core.params import MissionParams, RouteParams
from semplan_ops.safety.shell import DSMShell, ShellCollider
from semplan_ops.core.errors import InfeasiblePlanError, ParameterError

D_SAFE = 5.0


def box_scene(height=20.0):
    """80 m x 80 m flat ground (z = 0) with a 20 m x 20 m box building of `height` in the middle."""
    elev = np.zeros((80, 80))
    elev[30:50, 30:50] = height
    return ShellCollider(DSMShell(elevation=elev, cell_size=1.0, origin_xy=np.zeros(2), base_z=-1.0))


def views_table(xyz, strip_id=None, strip_order=None):
    n = len(xyz)
    xyz = np.asarray(xyz, dtype=float)
    return pd.DataFrame({"view_id": np.arange(n), "x": xyz[:, 0], "y": xyz[:, 1], "z": xyz[:, 2],
                         "pitch_deg": -30.0, "yaw_deg": 90.0,
                         "strip_id": np.full(n, -1) if strip_id is None else strip_id,
                         "strip_order": np.zeros(n, dtype=int) if strip_order is None else strip_order})


def test_level_leg_100m_equals_formula_by_hand():
    model = EnergyModel.from_params(RouteParams())
    e = model.leg_energy([[0, 0, 10]], [[100, 0, 10]])[0]
    mg = 0.915 * 9.80665
    area = 4 * math.pi * 0.1194 ** 2
    p_ideal = mg ** 1.5 / math.sqrt(2 * 1.225 * area)
    p_rated = 77 * 3600 / (45 * 60)
    eta = p_ideal / p_rated
    drag = 0.5 * 1.0 * 1.225 * 0.0283 * 5.0 ** 2 * 100
    assert e == pytest.approx(100 * mg ** 1.5 / (5.0 * math.sqrt(2 * 1.225 * area)) / eta + drag, rel=1e-3)
    # Without calibration the model is the paper's formula exactly.
    paper = EnergyModel.from_params(RouteParams(calibrate_hover=False))
    by_hand = 100 * mg ** 1.5 / (5.0 * math.sqrt(2 * 1.225 * 0.1791)) + drag
    assert paper.leg_energy([[0, 0, 10]], [[100, 0, 10]])[0] == pytest.approx(by_hand, rel=1e-12)


def test_hover_calibration_matches_rated_endurance():
    model = EnergyModel.from_params(RouteParams())
    assert model.hover_power_w == pytest.approx(77 * 3600 / 2700)
    assert 0.3 < model.efficiency < 0.5
    assert model.photo_energy == pytest.approx(model.hover_power_w * 2.0)
    assert model.battery_percent(77 * 3600) == pytest.approx(100.0)


def test_climb_costs_more_than_the_descent_back():
    model = EnergyModel.from_params(RouteParams())
    up = model.leg_energy([[0, 0, 10]], [[30, 0, 40]])[0]
    down = model.leg_energy([[30, 0, 40]], [[0, 0, 10]])[0]
    assert up - down == pytest.approx(0.915 * G_ACC * 30)
    flat = EnergyModel.from_params(RouteParams(climb_work=False))
    assert flat.leg_energy([[0, 0, 10]], [[30, 0, 40]])[0] == pytest.approx(down)


def test_bad_vehicle_parameters_name_the_key():
    base = dict(mass_kg=0.915, speed_m_s=5.0, air_density=1.225, rotor_area_m2=0.18, drag_coefficient=1.0,
                frontal_area_m2=0.03, battery_wh=77.0, hover_endurance_min=45.0)
    with pytest.raises(InfeasiblePlanError, match=r"\[route\] speed_m_s"):
        EnergyModel(**{**base, "speed_m_s": 0.0})
    with pytest.raises(InfeasiblePlanError, match=r"\[route\] battery_wh"):
        EnergyModel(**{**base, "battery_wh": -1.0})
    with pytest.raises(ParameterError, match="speed_m_s"):
        RouteParams(speed_m_s=-2.0)


def test_blocked_leg_flies_over_the_shell_at_clearance():
    collider = box_scene()
    model = EnergyModel.from_params(RouteParams())
    views = views_table([[20, 40, 10], [60, 40, 12]])
    g = build_energy_graph(views, collider, D_SAFE, model, home=[5, 5, 0])
    assert collider.segments_blocked(np.array([[20, 40, 10.0]]), np.array([[60, 40, 12.0]]), D_SAFE)[0]
    mid = g.detour(0, 1)
    assert mid.shape == (2, 3)
    assert np.allclose(mid[:, :2], [[20, 40], [60, 40]])
    assert 20 + D_SAFE <= mid[0, 2] < 20 + D_SAFE + 3.0  # just above roof + clearance
    path = np.vstack([[20, 40, 10], mid, [60, 40, 12]])
    assert not collider.segments_blocked(path[:-1], path[1:], D_SAFE).any()
    i, j = (np.flatnonzero(g.node_view_ids == v)[0] for v in (0, 1))
    assert g.cost[i, j] == pytest.approx(model.path_energy(path))
    assert g.cost[j, i] == pytest.approx(model.path_energy(path[::-1]))


def test_cost_asymmetry_is_the_climb_potential():
    collider = box_scene()
    model = EnergyModel.from_params(RouteParams())
    rng = np.random.default_rng(1)
    xyz = np.c_[rng.uniform(0, 80, 30), rng.uniform(0, 80, 30), rng.uniform(26, 40, 30)]
    g = build_energy_graph(views_table(xyz), collider, D_SAFE, model, home=[5, 5, 0])
    z = g.node_xyz[:, 2]
    expected = model.weight_n * (z[None, :] - z[:, None])
    assert np.allclose(g.cost - g.cost.T, expected, atol=1e-6)
    assert np.all(np.isfinite(g.cost)) and np.all(np.diag(g.cost) == 0)


def test_strip_collapses_to_its_end_nodes():
    collider = box_scene()
    model = EnergyModel.from_params(RouteParams())
    xyz = [[10, 10 + 5 * k, 10 + k] for k in range(5)] + [[70, 70, 30]]
    views = views_table(xyz, strip_id=[7] * 5 + [-1], strip_order=[4, 3, 2, 1, 0, 0])
    g = build_energy_graph(views, collider, D_SAFE, model, home=[5, 5, 0])
    assert g.n_nodes == 1 + 2 + 1
    assert g.strip_ids.tolist() == [7]
    a, b = g.strip_nodes[0]
    assert g.node_partner[a] == b and g.node_partner[b] == a
    # strip_order decides the flight order inside the strip: view 4 first, view 0 last.
    assert g.strip_view_ids.tolist() == [4, 3, 2, 1, 0]
    assert g.node_view_ids[a] == 4 and g.node_view_ids[b] == 0
    pts = np.array(xyz[:5])[::-1]
    assert g.strip_cost[0, 0] == pytest.approx(model.path_energy(pts))
    assert g.strip_cost[0, 0] - g.strip_cost[0, 1] == pytest.approx(model.weight_n * (pts[-1, 2] - pts[0, 2]))


def test_to_arrays_round_trip():
    collider = box_scene()
    model = EnergyModel.from_params(RouteParams())
    views = views_table([[20, 40, 10], [60, 40, 12], [40, 10, 8], [40, 70, 8]], strip_id=[3, 3, -1, -1],
                        strip_order=[0, 1, 0, 0])
    g = build_energy_graph(views, collider, D_SAFE, model, home=[5, 5, 0])
    arrays = g.to_arrays()
    assert all(isinstance(v, np.ndarray) for v in arrays.values())
    g2 = EnergyGraph.from_arrays(arrays)
    assert np.array_equal(g2.cost, g.cost) and g2.n_detours == g.n_detours > 0
    for a, b in [(0, 1), (1, 0), (-1, 2), (2, 3)]:
        assert np.array_equal(g2.detour(a, b), g.detour(a, b))


def test_home_legs_take_off_vertically():
    collider = box_scene()
    model = EnergyModel.from_params(RouteParams())
    g = build_energy_graph(views_table([[10, 20, 15]]), collider, D_SAFE, model, home=[5, 5, 0])
    out = g.detour(-1, 0)
    assert np.allclose(out[0], g.takeoff) and np.allclose(g.takeoff[:2], [5, 5]) and g.takeoff[2] >= D_SAFE
    assert np.allclose(g.detour(0, -1)[-1], g.takeoff)
    assert g.cost[0, 1] == pytest.approx(model.path_energy(np.vstack([[5, 5, 0], out, [10, 20, 15]])))


def test_home_inside_a_building_is_rejected():
    collider = box_scene()
    model = EnergyModel.from_params(RouteParams())
    with pytest.raises(InfeasiblePlanError, match=r"\[site\] takeoff"):
        build_energy_graph(views_table([[10, 20, 15]]), collider, D_SAFE, model, home=[40, 40, 0])


def test_grid_shortcuts_agree_with_the_collider():
    collider = box_scene(height=25.0)
    rng = np.random.default_rng(3)
    p = np.c_[rng.uniform(-5, 85, (4000, 2)), rng.uniform(0, 40, 4000)]
    q = np.c_[rng.uniform(-5, 85, (4000, 2)), rng.uniform(0, 40, 4000)]
    fast, _ = _blocked(collider, _dilated_shell(collider.shell, D_SAFE), p, q, D_SAFE)
    exact = collider.segments_blocked(p, q, D_SAFE)
    assert 0.1 < exact.mean() < 0.9
    assert np.array_equal(fast, exact)


def test_blur_limit_sets_the_strip_speed_by_hand():
    from semplan_ops.core.params import CameraParams
    from semplan_ops.route.energy import strip_speed

    cam = CameraParams(exposure_s=1 / 500, min_shot_interval_s=0.7)
    # blur: v x 1/500 s <= 1 cm / 2  ->  v <= 2.5 m/s (photos 10 m apart allow 14.3 m/s)
    assert strip_speed(0.01, 10.0, cam, 5.0) == pytest.approx(2.5)
    # shot interval: 1.4 m apart / 0.7 s -> 2.0 m/s
    assert strip_speed(0.01, 1.4, cam, 5.0) == pytest.approx(2.0)
    # coarse GSD, wide spacing: the survey speed
    assert strip_speed(0.05, 30.0, cam, 5.0) == pytest.approx(5.0)
    with pytest.raises(ParameterError, match="exposure_s"):
        CameraParams(exposure_s=0.0)


def _strip_views(capture, pitch=-90.0):
    xyz = np.array([[10.0, 10 + 8 * k, 30.0] for k in range(5)])
    v = views_table(xyz, strip_id=[3] * 5, strip_order=list(range(5)))
    v["pitch_deg"] = pitch
    v["target_x"], v["target_y"], v["target_z"] = xyz[:, 0], xyz[:, 1], 0.0
    v["capture"] = capture
    return v


def test_strip_on_the_move_costs_no_stops_and_flies_at_strip_speed():
    from semplan_ops.core.params import CameraParams
    from semplan_ops.route.aco import solve_route
    from semplan_ops.route.sorties import plan_sorties, route_table
    from semplan_ops.route.energy import strip_speed
    from semplan_ops.viewpoints.camera import gsd_from_distance

    collider = box_scene()
    model = EnergyModel.from_params(RouteParams())
    cam = CameraParams()
    moving = build_energy_graph(_strip_views("distance"), collider, D_SAFE, model, [5, 5, 0], cam)
    stopping = build_energy_graph(_strip_views("stop"), collider, D_SAFE, model, [5, 5, 0], cam)
    assert moving.view_on_move.all() and moving.n_stops == 0 and moving.strip_stops.tolist() == [0]
    assert not stopping.view_on_move.any() and stopping.n_stops == 5
    v = float(strip_speed(gsd_from_distance(30.0, cam), 8.0, cam, 5.0))
    assert moving.strip_speed[0] == pytest.approx(v) and v < 5.0
    # the strip's legs at strip speed plus the mission's settle hold at both of its ends
    assert model.strip_settle_s == MissionParams().settle_s > 0
    hold = model.hover_power_w * model.strip_settle_s
    assert moving.settle_energy_j == pytest.approx(hold) and stopping.settle_energy_j == pytest.approx(hold)
    assert moving.strip_cost[0, 0] == pytest.approx(32.0 * model.energy_per_metre_at(v) + 2 * hold)
    assert stopping.strip_cost[0, 0] == pytest.approx(32.0 * model.energy_per_metre_j)
    table = route_table(moving, plan_sorties(moving, solve_route(moving)), model)
    photos = table[table["view_id"] >= 0]
    assert (photos["capture"] == "distance").all() and (photos["strip_id"] == 3).all()
    assert (table.loc[table["view_id"] < 0, "capture"] == "stop").all()
    assert photos["speed_m_s"].iloc[1:].to_numpy() == pytest.approx(v)
    # no hover on the strip's photos: the strip's legs are the only energy of its rows after the first,
    # the last adding the settle hold at the strip's end
    inner = photos.iloc[1:]
    legs = 8.0 * model.energy_per_metre_at(v)
    assert inner["leg_energy_j"].to_numpy() == pytest.approx([legs, legs, legs, legs + hold])
    assert table["leg_energy_j"].sum() == pytest.approx(solve_route(moving).energy_j)
    # without a settle time nothing is held
    bare = build_energy_graph(_strip_views("distance"), collider, D_SAFE,
                              EnergyModel.from_params(RouteParams(), MissionParams(settle_s=0.0)), [5, 5, 0], cam)
    assert bare.strip_cost[0, 0] == pytest.approx(32.0 * model.energy_per_metre_at(v))
    # a gimbal that changes along the strip cannot be distance-triggered
    turning = _strip_views("distance", pitch=np.array([-90.0, -90, -80, -90, -90]))
    g = build_energy_graph(turning, collider, D_SAFE, model, [5, 5, 0], cam)
    assert not g.view_on_move.any() and g.n_stops == 5


def test_leg_goes_around_a_single_tall_block_when_cheaper():
    # a 10 m x 10 m block 60 m tall between two views at 10 m: over it is +2 x 55 m of climb and descent,
    # around it ~ +2 x 12 m at 10 m altitude
    elev = np.zeros((100, 100))
    elev[45:55, 45:55] = 60.0
    collider = ShellCollider(DSMShell(elevation=elev, cell_size=1.0, origin_xy=np.zeros(2), base_z=-1.0))
    model = EnergyModel.from_params(RouteParams())
    views = views_table([[20, 50, 10], [80, 50, 10]])
    g = build_energy_graph(views, collider, D_SAFE, model, home=[5, 5, 0])
    mid = g.detour(0, 1)
    assert len(mid) >= 1 and np.allclose(mid[:, 2], 10.0)  # at the current altitude
    path = np.vstack([[20, 50, 10], mid, [80, 50, 10]])
    assert not collider.segments_blocked(path[:-1], path[1:], D_SAFE).any()
    i, j = (np.flatnonzero(g.node_view_ids == v)[0] for v in (0, 1))
    assert g.cost[i, j] == pytest.approx(model.path_energy(path))
    over = np.array([[20, 50, 10], [20, 50, 65.5], [80, 50, 65.5], [80, 50, 10]])
    assert g.cost[i, j] < model.path_energy(over)
    assert g.detour_around.tolist() == [True]
