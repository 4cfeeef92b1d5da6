"""Coverage scoring (semplan_ops.viewpoints.coverage) and the public gain queries it and the greedy use."""

import numpy as np
import pandas as pd
import scipy.sparse as sp
import shapely

from semplan_ops.core.params import CameraParams, ViewpointParams
from semplan_ops.viewpoints.coverage import class_d_max, polygon_samples, surface_reconstructability
from semplan_ops.viewpoints.reconstructability import ViewGains, pair_contribution
from semplan_ops.viewpoints.strips import class_viewpoints


def _ground(w=8.0, h=6.0, z=0.0):
    return shapely.force_3d(shapely.box(0, 0, w, h), z)


def test_polygon_samples_grid_in_plane():
    pts = polygon_samples(_ground(4, 3, 2.0), [0, 0, 1], 1.0)
    assert len(pts) == 12 and np.allclose(pts[:, 2], 2.0)
    assert shapely.contains_xy(shapely.box(0, 0, 4, 3), pts[:, 0], pts[:, 1]).all()
    wall = shapely.Polygon([(0, 0, 0), (5, 0, 0), (5, 0, 3), (0, 0, 3)])
    w = polygon_samples(wall, [0, -1, 0], 1.0)
    assert len(w) == 15 and np.allclose(w[:, 1], 0.0)
    tiny = polygon_samples(shapely.force_3d(shapely.box(0, 0, 0.2, 0.2), 1.0), [0, 0, 1], 1.0)
    assert len(tiny) == 1  # too small for the grid: its representative point


def test_surface_reconstructability_scores_strip_views():
    targets = pd.DataFrame({"target_id": [0], "kind": ["surface"], "class": ["ground"],
                            "geometry": [shapely.to_wkb(_ground(40, 30))], "nx": [0.0], "ny": [0.0], "nz": [1.0],
                            "area_m2": [1200.0], "length_m": [0.0], "building_id": [-1]})
    params, cam = ViewpointParams(), CameraParams()
    views = class_viewpoints(targets, "ground", params, cam)
    out = surface_reconstructability(views, targets, None, params, cam, samples_per_m2=0.25)
    # the ground's grid is its distance multiplier (2) x the 2 m building grid: 10 x 7 samples on 40 x 30 m
    assert params.multiplier("ground") == 2.0
    assert out["ground"]["n_samples"] == 70
    assert out["ground"]["fraction_h_ok"] > 0.9
    assert surface_reconstructability(views.iloc[:1], targets, None, params, cam, 0.25)["ground"]["fraction_h_ok"] == 0.0
    assert np.allclose(class_d_max(["ground", "building"], params),
                       [params.d_max_factor * params.class_distance("ground"), params.d_max_factor * params.distance_m])


def test_view_gains_sum_pair_contributions():
    s = np.array([[0.0, 0, 0], [4.0, 0, 0]])
    n = np.tile([0.0, 0, 1], (2, 1))
    pos = np.array([[0, 0, 15.0], [6, 0, 15.0], [-3, 5, 14.0], [2, -6, 16.0]])
    vis = sp.csr_matrix(np.ones((2, 4), dtype=bool))
    selected = np.array([True, True, False, False])
    g = ViewGains(s, n, pos, vis, 30.0).gain(3, [0, 1], selected)
    want = [sum(pair_contribution(s[i], n[i], pos[3], pos[w], 30.0) for w in (0, 1)) for i in range(2)]
    np.testing.assert_allclose(g, want, rtol=1e-12)
