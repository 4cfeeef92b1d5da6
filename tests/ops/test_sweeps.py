"""Terrain sweeps (viewpoints.sweeps): one boustrophedon pattern per region, terrain-following altitude."""

import math

import numpy as np
import pandas as pd
import shapely

from semplan_ops.core.params import CameraParams, ViewpointParams
from semplan_ops.safety.shell import DSMShell
from semplan_ops.viewpoints.strips import strip_spacings
from semplan_ops.viewpoints.sweeps import sweep_regions, sweep_viewpoints


def _targets(polys, z=0.0, cls="ground"):
    rows = []
    for k, p in enumerate(polys):
        c = np.asarray(p.exterior.coords)
        zz = np.full(len(c), z) if np.isscalar(z) else z(c[:, :2])
        rows.append({"target_id": k, "kind": "surface", "class": cls,
                     "geometry": shapely.to_wkb(shapely.Polygon(np.column_stack([c, zz]))),
                     "nx": 0.0, "ny": 0.0, "nz": 1.0, "area_m2": p.area, "length_m": 0.0, "building_id": -1})
    return pd.DataFrame(rows)


def _shell(elev_fn, lo=-20.0, size=(260, 160)):
    x = lo + np.arange(size[0]) + 0.5
    y = lo + np.arange(size[1]) + 0.5
    gx, gy = np.meshgrid(x, y, indexing="ij")
    return DSMShell(elevation=elev_fn(gx, gy), cell_size=1.0, origin_xy=np.array([lo, lo]), base_z=-50.0)


def _boustrophedon_length(views):
    pts = []
    for k, (_, g) in enumerate(views.sort_values(["strip_id", "strip_order"]).groupby("strip_id", sort=True)):
        xyz = g[["x", "y", "z"]].to_numpy()
        pts.append(xyz if k % 2 == 0 else xyz[::-1])
    p = np.vstack(pts)
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())


def test_flat_field_is_one_sweep_of_lawnmower_length():
    field = shapely.box(0, 0, 200, 100)
    params = ViewpointParams()
    views = sweep_viewpoints(_targets([field]), "ground", _shell(lambda x, y: np.zeros_like(x)), params)
    d = params.class_distance("ground")
    s, _ = strip_spacings(d, CameraParams(), params.forward_overlap, params.side_overlap)
    n_lines = math.ceil(100 / s) + 1
    assert views.attrs["sweep_regions"] == 1
    assert views["strip_id"].nunique() == n_lines
    # strips run along the long side (few, long strips), nadir, 30 m above the field, on the move
    assert np.allclose(views["z"], d) and np.allclose(views["pitch_deg"], -90.0)
    assert np.allclose(np.mod(views["yaw_deg"], 180.0), 90.0)
    assert (views["capture"] == "distance").all()
    analytic = n_lines * 200.0 + (n_lines - 1) * s
    assert abs(_boustrophedon_length(views) - analytic) <= 0.05 * analytic


def test_adjacent_polygons_merge_and_far_band_stays_apart():
    a, b = shapely.box(0, 0, 60, 100), shapely.box(61, 0, 120, 100)
    c = shapely.box(130, 0, 190, 100)
    regions, member = sweep_regions([a, b, c], np.array([0.0, 1.0, 20.0]), gap_m=5.0, band_m=8.0)
    assert len(regions) == 2 and member[0] == member[1] != member[2]
    # the 1 m gap between a and b is closed: one region, one pattern
    assert regions[member[0]].geom_type == "Polygon"


def test_altitude_follows_a_slope():
    slope = 0.2
    field = shapely.box(0, 0, 200, 100)
    views = sweep_viewpoints(_targets([field], z=lambda xy: slope * xy[:, 0]), "ground",
                             _shell(lambda x, y: slope * x), ViewpointParams())
    d = ViewpointParams().class_distance("ground")
    above = views["z"] - slope * views["x"]
    assert np.all(np.abs(above - d) < 1.5)


def test_strip_capture_needs_a_fixed_gimbal_and_two_views():
    from semplan_ops.viewpoints.columns import strip_capture

    sid = np.array([0, 0, 0, 1, 1, 2, -1, -1])
    pitch = np.array([-90, -90, -90, -30, -20, -90, -90, -90.0])
    yaw = np.array([359.9, 0.1, 0.0, 90, 90, 0, 0, 0.0])
    # strip 0: yaw wraps at north but stays fixed; strip 1: the pitch changes; strip 2: one view; -1: points
    assert strip_capture(sid, pitch, yaw).tolist() == ["distance"] * 3 + ["stop"] * 5


def test_vegetation_sweeps_fly_their_own_forward_overlap():
    params = ViewpointParams()
    field = shapely.box(0, 0, 200, 100)
    shell = _shell(lambda x, y: np.zeros_like(x))
    veg = sweep_viewpoints(_targets([field], cls="vegetation"), "vegetation", shell, params)
    d = params.class_distance("vegetation")
    _, along = strip_spacings(d, CameraParams(), params.vegetation_sweep_forward_overlap, params.side_overlap)
    strip = veg[veg["strip_id"] == veg["strip_id"].iloc[0]].sort_values("strip_order")
    assert np.allclose(np.abs(np.diff(strip[["x", "y"]].to_numpy(), axis=0)).sum(axis=1), along)
    assert params.vegetation_sweep_forward_overlap > params.forward_overlap


def test_trees_on_a_lawn_join_the_lawns_sweep_and_a_far_grove_keeps_its_own():
    params = ViewpointParams()
    lawn = shapely.box(0, 0, 200, 100)
    trees = [shapely.Point(x, 50).buffer(4.0) for x in (40.0, 100.0, 160.0)]
    grove = shapely.box(400, 0, 460, 60)
    ground = _targets([lawn])
    veg = _targets(trees + [grove], z=2.0, cls="vegetation")
    veg["target_id"] += len(ground)
    targets = pd.concat([ground, veg], ignore_index=True)
    shell = _shell(lambda x, y: np.zeros_like(x), size=(500, 160))
    g = sweep_viewpoints(targets, "ground", shell, params)
    v = sweep_viewpoints(targets, "vegetation", shell, params)
    # one lawnmower over the lawn and its trees, at the ground's distance and the trees' forward overlap
    assert g.attrs["sweep_regions"] == 1 and g.attrs["joined_targets"] == 3
    assert np.allclose(g["z"], params.class_distance("ground")) and (g["class"] == "ground").all()
    _, along = strip_spacings(params.class_distance("ground"), CameraParams(), params.vegetation_sweep_forward_overlap,
                              params.side_overlap)
    strip = g[g["strip_id"] == g["strip_id"].iloc[0]].sort_values("strip_order")
    assert np.allclose(np.linalg.norm(np.diff(strip[["x", "y"]].to_numpy(), axis=0), axis=1), along)
    # the grove 200 m away is the vegetation's own sweep, at its own distance
    assert v.attrs["sweep_regions"] == 1 and v.attrs["joined_targets"] == 0
    assert (v["x"] > 300).all() and np.allclose(v["z"], params.class_distance("vegetation"))
