"""Baseline plans: geometry-only (Metashape-like) and oblique photogrammetry, analytic counts on planes."""

import dataclasses
import math

import numpy as np
import pytest
import trimesh

from semplan_ops.evaluation.baseline_kinds import BASELINE_ROUTE
from semplan_ops.evaluation.baselines import (geometric_viewpoints, oblique_viewpoints, orientation_bins, sector_offset,
                                              site_ground_z)
from semplan_ops.core.labels import BUILDING, GROUND
from semplan_ops.core.params import CameraParams, ReportParams, RouteParams, ViewpointParams
from semplan_ops.route.aco import check_tour, solve_aco, solve_lkh
from semplan_ops.viewpoints.strips import VIEW_COLUMNS, strip_spacings

CAM = CameraParams()


def grid_mesh(x1, y1, nx, ny, z=0.0):
    xs, ys = np.linspace(0, x1, nx + 1), np.linspace(0, y1, ny + 1)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    v = np.stack([gx.ravel(), gy.ravel(), np.full(gx.size, z)], axis=1)
    idx = np.arange(v.shape[0]).reshape(nx + 1, ny + 1)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    return v, np.vstack([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])


def test_geometric_flat_plane_analytic_grid():
    params, report = ViewpointParams(), ReportParams()
    across, along = strip_spacings(params.distance_m, CAM, report.geometric_forward_overlap,
                                   report.geometric_side_overlap)
    # A 4 x 6 cell plane at 80 % / 70 %; triangles small enough that no centroid sits on a cell edge.
    v, f = grid_mesh(4 * across, 6 * along, 32, 48)
    views = geometric_viewpoints(v, f, params, CAM, face_labels=np.full(len(f), GROUND), report=report)
    assert list(views.columns) == list(VIEW_COLUMNS)
    # One view over the centre of each cell of the site-wide grid: 4 strips of 6, the views scale with area.
    assert len(views) == 24
    assert np.allclose(views["z"], params.distance_m) and np.allclose(views["pitch_deg"], -90.0)
    assert np.allclose(views["yaw_deg"], 0.0)
    xs = np.sort(views.groupby("strip_id")["x"].mean().to_numpy())
    assert np.allclose(xs, (np.arange(4) + 0.5) * across, atol=1e-6)
    assert views["strip_id"].nunique() == 4
    for _, s in views.groupby("strip_id"):
        assert len(s) == 6 and np.allclose(s["x"], s["x"].iloc[0])
        assert np.allclose(np.sort(s["y"]), (np.arange(6) + 0.5) * along, atol=1e-6)
        assert np.all(np.diff(s.sort_values("strip_order")["y"].to_numpy()) > 0)
    assert set(views["class"]) == {"ground"} and set(views["capture"]) == {"distance"}
    assert np.allclose(views["gsd_m"], 15.0 * CAM.pixel_size_m / CAM.focal_length_m)


def test_geometric_views_scale_with_area_not_patches():
    # A plane cut into 400 disconnected 2 m tiles (canopy noise) gets as many views as the whole plane.
    report = ReportParams()
    v, f = grid_mesh(80.0, 80.0, 80, 80)
    whole = geometric_viewpoints(v, f, face_labels=np.full(len(f), GROUND), report=report)
    # duplicate every face's vertices: no face shares an edge any more
    v2 = v[f].reshape(-1, 3)
    f2 = np.arange(len(v2)).reshape(-1, 3)
    split = geometric_viewpoints(v2, f2, face_labels=np.full(len(f2), GROUND), report=report)
    assert len(split) == len(whole)


def test_geometric_box_gets_facade_and_roof_views():
    # A 20 m cube on nothing: the 4 walls (facing 0/90/180/270 deg) and the roof get views, the
    # underside (pitch out of the gimbal range) none.
    box = trimesh.creation.box(extents=(20, 20, 20))
    box = box.subdivide().subdivide().subdivide()
    v = np.asarray(box.vertices) + [0, 0, 10]
    f = np.asarray(box.faces)
    views = geometric_viewpoints(v, f, face_labels=np.full(len(f), BUILDING))
    n = views[["target_nx", "target_ny", "target_nz"]].to_numpy()
    roof = n[:, 2] > 0.99
    walls = np.abs(n[:, 2]) < 0.01
    assert roof.sum() > 0 and walls.sum() > 0 and (roof | walls).all()
    # Views stand 15 m off their surface along the normal.
    off = views[["x", "y", "z"]].to_numpy() - views[["target_x", "target_y", "target_z"]].to_numpy()
    assert np.allclose(np.linalg.norm(off, axis=1), 15.0)
    headings = np.round(np.degrees(np.arctan2(n[walls, 0], n[walls, 1])) % 360).astype(int)
    assert set(headings) == {0, 90, 180, 270}
    assert np.all(views.loc[walls, "pitch_deg"].abs() < 1e-6)


def test_orientation_bins():
    n = np.array([[0, 0, 1], [0, 1, 0], [1, 0, 0], [0, -1, 0], [0, math.sin(0.7), math.cos(0.7)], [0, 0, -1]])
    b = orientation_bins(n)
    assert b[0] == 0
    assert len(set(b[1:4])) == 3 and all(9 <= x < 17 for x in b[1:4])
    assert 1 <= b[4] < 9 and b[5] >= 17


def test_sector_offset_centres_sectors_on_the_walls():
    # Walls facing 22.5 / 112.5 deg: sectors centred on them, boundaries 22.5 deg away.
    h = np.radians([22.5, 112.5, 202.5])
    n = np.stack([np.sin(h), np.cos(h), np.zeros(3)], axis=1)
    off = sector_offset(n, np.ones(3))
    assert off == pytest.approx(22.5, abs=1.0)
    assert len(set(orientation_bins(n + np.array([0.01, -0.01, 0]), off))) == 3


def test_oblique_grid_nadir_plus_four():
    v, f = grid_mesh(200, 150, 20, 15, z=2.0)
    labels = np.full(len(f), GROUND)
    report = ReportParams()
    params = ViewpointParams()
    views = oblique_viewpoints(v, f, report, params, CAM, face_labels=labels)
    across, along = strip_spacings(report.oblique_altitude_m, CAM, params.forward_overlap, params.side_overlap)
    nx, ny = math.ceil(200 / across) + 1, math.ceil(150 / along) + 1
    assert len(views) == 5 * nx * ny
    assert site_ground_z(v, f, labels) == pytest.approx(2.0)
    assert np.allclose(views["z"], 52.0)
    nadir = views[views["pitch_deg"] == -90.0]
    oblique = views[views["pitch_deg"] != -90.0]
    assert len(nadir) == nx * ny
    assert np.allclose(oblique["pitch_deg"], -45.0)
    assert sorted(oblique["yaw_deg"].round(6).unique()) == [0.0, 90.0, 180.0, 270.0]
    # The grid is centred on the extent (outer stations up to half a spacing outside); nadir axes over
    # the plane hit it 50 m below, as ground; the others see nothing.
    over = nadir["x"].between(0, 200) & nadir["y"].between(0, 150)
    assert over.sum() == (nx - 2) * (ny - 2)
    assert np.allclose(nadir.loc[over, "target_z"], 2.0, atol=1e-3) and set(nadir.loc[over, "class"]) == {"ground"}
    assert set(nadir.loc[~over, "class"]) == {"unclassified"}
    # Lawnmower: one strip per column, alternating north / south.
    assert views["strip_id"].nunique() == nx
    first = views[views["strip_id"] == 0].sort_values("strip_order")
    second = views[views["strip_id"] == 1].sort_values("strip_order")
    assert first["y"].iloc[-1] > first["y"].iloc[0] and second["y"].iloc[-1] < second["y"].iloc[0]
    assert (views.groupby("strip_id")["strip_order"].nunique() == 5 * ny).all()


def test_baseline_route_colony_flies_as_well_as_the_default():
    # the baselines' smaller ant colony (BASELINE_ROUTE) finds tours as short as the default colony's and
    # LKH's on a random instance with strips and an obstacle
    from test_aco import random_graph

    g = random_graph(n_points=60, n_strips=12, seed=4)
    lkh = solve_lkh(g, runs=3)
    for seed in (0, 1):
        small = solve_aco(g, dataclasses.replace(BASELINE_ROUTE, seed=seed))
        default = solve_aco(g, RouteParams(seed=seed))
        check_tour(g, small.node_order)
        assert small.energy_j <= 1.01 * lkh.energy_j
        assert small.energy_j <= 1.01 * default.energy_j
    assert (BASELINE_ROUTE.aco_ants, BASELINE_ROUTE.aco_stall_iterations) < (RouteParams().aco_ants,
                                                                              RouteParams().aco_stall_iterations)
    assert dataclasses.replace(BASELINE_ROUTE, aco_ants=RouteParams().aco_ants,
                               aco_stall_iterations=RouteParams().aco_stall_iterations) == RouteParams()
