"""Plan evaluation: coverage by reconstructability against the hand formula, GSD statistics, clearance."""

import math

import numpy as np
import pandas as pd
import pytest

from semplan_ops.viewpoints.camera import pitch_yaw_from_direction
from semplan_ops.evaluation.evaluate import (acceptance, compare, evaluate_plan, leg_points, surface_samples)
from semplan_ops.core.labels import BUILDING, GROUND
from semplan_ops.core.params import CameraParams, ReportParams, ViewpointParams
from semplan_ops.core.errors import InputError

CAM = CameraParams()
PIX_F = CAM.pixel_size_m / CAM.focal_length_m


def grid_mesh(x0, x1, y0, y1, n=6, z=0.0):
    """A planar n x n-cell grid at height z, normals up."""
    xs, ys = np.linspace(x0, x1, n + 1), np.linspace(y0, y1, n + 1)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    v = np.stack([gx.ravel(), gy.ravel(), np.full(gx.size, z)], axis=1)
    idx = np.arange(v.shape[0]).reshape(n + 1, n + 1)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    return v, np.vstack([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])


def wall_mesh():
    """A 6 m x 6 m wall in the plane x = 0 (y in [-3, 3], z in [0, 6]) facing +x."""
    v, f = grid_mesh(-3, 3, 0, 6, n=4)
    wall = np.stack([np.zeros(len(v)), v[:, 0], v[:, 1]], axis=1)
    # grid normals are +z; (x, y, z) -> (0, x, y) maps +z to +x for this cyclic permutation.
    return wall, f


def views_table(positions, targets, classes):
    pos = np.asarray(positions, dtype=float)
    pitch, yaw = pitch_yaw_from_direction(np.asarray(targets, dtype=float) - pos)
    return pd.DataFrame({"view_id": np.arange(len(pos)), "x": pos[:, 0], "y": pos[:, 1], "z": pos[:, 2],
                         "pitch_deg": pitch, "yaw_deg": yaw, "class": classes})


def route_for(views, home):
    """Take-off transit above home, the views in order, landing at home (one sortie)."""
    h = np.asarray(home, dtype=float)
    xyz = np.vstack([h + [0, 0, 20], views[["x", "y", "z"]].to_numpy(), h])
    vid = np.r_[-1, views["view_id"].to_numpy(), -1]
    return pd.DataFrame({"order": np.arange(len(vid)), "view_id": vid, "x": xyz[:, 0], "y": xyz[:, 1],
                         "z": xyz[:, 2], "pitch_deg": 0.0, "yaw_deg": 0.0, "sortie": 1,
                         "leg_energy_j": 100.0})


def summary_for(route):
    return {"energy_wh": 1.0, "battery_pct": 2.0, "n_sorties": 1, "n_images": int((route.view_id >= 0).sum()),
            "path_length_m": 10.0, "sortie_energy_wh": [1.0]}


def hand_h(s, n, p1, p2, d_max):
    """Smith et al. H of one pair for samples (S, 3), normals (S, 3), written out from the paper."""
    u, v = p1 - s, p2 - s
    du, dv = np.linalg.norm(u, axis=1), np.linalg.norm(v, axis=1)
    alpha = np.arccos(np.clip(np.sum(u * v, 1) / (du * dv), -1, 1))
    cos_theta = np.minimum(np.sum(u * n, 1) / du, np.sum(v * n, 1) / dv)
    w1 = 1 / (1 + np.exp(-32 * (alpha - math.pi / 16)))
    w2 = 1 - np.minimum(np.maximum(du, dv) / d_max, 1)
    w3 = 1 - 1 / (1 + np.exp(-8 * (alpha - math.pi / 4)))
    return w1 * w2 * w3 * cos_theta


def test_wall_two_views_90_degree_parallax_matches_formula():
    v, f = wall_mesh()
    labels = np.full(len(f), BUILDING)
    c = np.array([0.0, 0.0, 3.0])
    r = 15 / math.sqrt(2)
    pos = np.array([c + [r, r, 0], c + [r, -r, 0]])
    views = views_table(pos, [c, c], ["building", "building"])
    route = route_for(views, [30, 0, 0])
    report = ReportParams(samples_per_m2=4.0)
    s, n, _ = surface_samples(v, f, report.samples_per_m2)
    h = hand_h(s, n, pos[0], pos[1], d_max=2 * 15.0)
    assert len(s) > 100 and np.all(h > 0)
    # Two views give one pair, so H < 1 everywhere: test the threshold between two hand values.
    hs = np.sort(h)
    k = len(hs) // 3
    thr = 0.5 * (hs[k] + hs[k + 1])
    params = ViewpointParams(h_threshold=thr)
    ev = evaluate_plan(v, f, labels, views, route, summary_for(route), params, CAM, report)
    assert ev["coverage_by_class"]["building"] == pytest.approx(np.mean(h >= thr), abs=1e-12)
    assert 0.5 < ev["coverage_by_class"]["building"] < 0.8
    assert ev["median_h_capped_by_class"]["building"] == pytest.approx(np.median(np.minimum(h, 5.0)), rel=1e-9)
    assert ev["samples_by_class"]["building"] == len(s)
    # At the wall centre alpha = 90 deg, theta = 45 deg, d = 15 m: the pair value from the paper.
    w1 = 1 / (1 + math.exp(-32 * (math.pi / 2 - math.pi / 16)))
    w3 = 1 - 1 / (1 + math.exp(-8 * (math.pi / 2 - math.pi / 4)))
    centre = hand_h(c[None], np.array([[1.0, 0, 0]]), pos[0], pos[1], 30.0)[0]
    assert centre == pytest.approx(w1 * 0.5 * w3 * math.cos(math.pi / 4), rel=1e-12)

    one = views.iloc[:1]
    route1 = route_for(one, [30, 0, 0])
    ev1 = evaluate_plan(v, f, labels, one, route1, summary_for(route1), params, CAM, report)
    assert ev1["coverage_by_class"]["building"] == 0.0
    assert ev1["median_h_capped_by_class"]["building"] == 0.0
    assert ev1["n_images"] == 1 and ev1["images_by_class"] == {"building": 1}


def test_surface_samples_are_area_proportional_and_on_the_faces():
    v, f = grid_mesh(0, 40, 0, 25, n=10)
    p, n, face = surface_samples(v, f, 2.0)
    assert abs(len(p) - 2.0 * 40 * 25) < 4 * math.sqrt(2000)
    assert np.allclose(p[:, 2], 0) and np.allclose(n, [0, 0, 1])
    assert p[:, 0].min() >= 0 and p[:, 0].max() <= 40 and p[:, 1].max() <= 25
    # Same seed, same samples: every plan is scored on the same points.
    assert np.array_equal(surface_samples(v, f, 2.0)[0], p)


def test_gsd_statistics_of_the_nearest_view():
    v, f = grid_mesh(-10, 10, -10, 10, n=4)
    labels = np.full(len(f), GROUND)
    pos = np.array([[0.0, 0, 30], [0.0, 0, 40]])
    views = views_table(pos, [[0, 0, 0], [0, 0, 0]], ["ground", "ground"])
    route = route_for(views, [0, 0, 0])
    report = ReportParams(samples_per_m2=2.0)
    ev = evaluate_plan(v, f, labels, views, route, summary_for(route), ViewpointParams(), CAM, report)
    s, _, _ = surface_samples(v, f, report.samples_per_m2)
    gsd = np.linalg.norm(s - pos[0], axis=1) * PIX_F
    g = ev["gsd_by_class"]["ground"]
    assert g["median_m"] == pytest.approx(np.median(gsd), rel=1e-9)
    assert g["p95_m"] == pytest.approx(np.percentile(gsd, 95), rel=1e-9)
    assert g["target_m"] == pytest.approx(30.0 * PIX_F)
    assert g["seen_fraction"] == 1.0

    # As building (d_max 30 m) only a view 40 m up sees it: no H, but its GSD still counts.
    far = views.iloc[1:]
    route = route_for(far, [0, 0, 0])
    ev = evaluate_plan(v, f, np.full(len(f), BUILDING), far, route, summary_for(route), ViewpointParams(), CAM,
                       report)
    assert ev["coverage_by_class"]["building"] == 0.0
    assert ev["gsd_by_class"]["building"]["median_m"] == pytest.approx(
        np.median(np.linalg.norm(s - pos[1], axis=1)) * PIX_F, rel=1e-9)


def tent_mesh():
    """Gable ridge along y at x = 0, z = 5, slopes down to z = 0 at x = +-5, y in [-10, 10]."""
    v = np.array([[-5, -10, 0], [0, -10, 5], [5, -10, 0], [-5, 10, 0], [0, 10, 5], [5, 10, 0]], dtype=float)
    f = np.array([[0, 1, 4], [0, 4, 3], [1, 2, 5], [1, 5, 4]])
    return v, f


def test_min_clearance_of_views_and_legs():
    v, f = tent_mesh()
    pos = np.array([[-10.0, 0, 8], [10.0, 0, 8]])
    views = views_table(pos, [[0, 0, 5], [0, 0, 5]], ["building", "building"])
    route = route_for(views, [-10, 0, 0])
    ev = evaluate_plan(v, f, np.full(len(f), BUILDING), views, route, summary_for(route), ViewpointParams(), CAM,
                       ReportParams())
    # Leg between the views passes 3 m over the ridge; each view is 13 / sqrt(2) m from its slope.
    assert ev["min_clearance_legs_m"] == pytest.approx(3.0, abs=1e-4)
    assert ev["min_clearance_views_m"] == pytest.approx(13 / math.sqrt(2), abs=1e-4)
    assert ev["min_clearance_m"] == pytest.approx(3.0, abs=1e-4)
    assert ev["worst_leg_order"] == 2
    # The vertical landing at home is not an en-route leg; with it the take-off point counts too.
    pts, leg = leg_points(route)
    assert set(leg.tolist()) == {1, 2}
    pts_all, _ = leg_points(route, home=[-10, 0, 0], include_home_legs=True)
    assert len(pts_all) > len(pts)


def test_route_views_must_be_known():
    v, f = tent_mesh()
    views = views_table(np.array([[-10.0, 0, 8]]), [[0, 0, 5]], ["building"])
    route = route_for(views, [-10, 0, 0])
    route.loc[1, "view_id"] = 7
    with pytest.raises(InputError, match="view_id"):
        evaluate_plan(v, f, np.full(len(f), BUILDING), views, route, summary_for(route))


def test_compare_ratios_and_deltas():
    def ev(n, e, cov, gsd):
        return {"n_images": n, "energy_wh": e, "battery_pct": e, "n_sorties": 1, "path_length_m": 2 * e,
                "images_by_class": {"building": n}, "coverage_by_class": {"building": cov}, "min_clearance_m": 5.0,
                "gsd_by_class": {"building": {"median_m": gsd}}}

    c = compare(ev(70, 63, 0.97, 0.004), {"geometric": ev(100, 100, 0.95, 0.004), "oblique": ev(50, 30, 0.2, 0.014)})
    g = c["baselines"]["geometric"]
    assert g["images_ratio"] == pytest.approx(0.70) and g["energy_ratio"] == pytest.approx(0.63)
    # the paper's model is proportional to the distance flown: its ratio is the path ratio
    assert g["paper_energy_ratio"] == pytest.approx(126 / 200) == g["path_ratio"]
    assert c["headline"]["images_ratio"] == pytest.approx(0.70)
    assert c["headline"]["energy_ratio_paper_model"] == pytest.approx(0.63)
    assert g["coverage_delta"]["building"] == pytest.approx(0.02)
    assert c["baselines"]["oblique"]["gsd_median_ratio"]["building"] == pytest.approx(3.5)
    assert c["baselines"]["oblique"]["figures"]["n_images"] == 50
    assert any("0.700x" in line for line in c["comparison_lines"])


def test_acceptance_targets():
    def ev(n, e, cov_b, cov_g, gsd):
        return {"n_images": n, "energy_wh": e, "battery_pct": e, "n_sorties": 1, "path_length_m": e,
                "images_by_class": {}, "coverage_by_class": {"building": cov_b, "ground": cov_g},
                "min_clearance_m": 5.0, "gsd_by_class": {"building": {"median_m": gsd}, "ground": {"median_m": gsd}}}

    plan = ev(44, 50, 0.96, 0.92, 0.004)
    acc = acceptance(compare(plan, {"geometric": ev(100, 100, 0.95, 0.96, 0.004),
                                    "oblique": ev(50, 30, 0.0, 0.3, 0.0118)}))
    assert acc["images_ratio"]["ok"] and acc["energy_ratio_paper_model"]["ok"] and acc["coverage_delta_building"]["ok"]
    # Ground loses 4 points (> 3): missed, by how much is in value.
    assert not acc["coverage_delta_ground"]["ok"] and acc["coverage_delta_ground"]["value"] == pytest.approx(-0.04)
    assert not acc["building_gsd_vs_oblique"]["ok"] and acc["building_gsd_vs_oblique"]["value"] == pytest.approx(2.95)
