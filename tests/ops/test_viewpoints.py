"""Flight strips, line strips, point-target greedy selection, class tables and merge (§3.4.2)."""

import math

import numpy as np
import pandas as pd
import pytest
import scipy.sparse as sp
import shapely
import trimesh

from semplan_ops.viewpoints.camera import footprint_m
from semplan_ops.core.params import CameraParams, ViewpointParams
from semplan_ops.viewpoints.reconstructability import MeshRaycaster, reconstructability, visibility
from semplan_ops.viewpoints.coverage import polygon_samples, surface_reconstructability
from semplan_ops.viewpoints.strips import (VIEW_COLUMNS, class_viewpoints, line_strip, merge_viewpoints,
                                    point_candidates, prune_redundant_strips, select_point_views, strip_spacings,
                                    surface_strips)
from semplan_ops.core.errors import ParameterError

CAM = CameraParams()
GSD15 = 15.0 * 3.3e-6 / 12e-3


def rect(w, h, angle_deg=0.0, z=0.0):
    c, s = math.cos(math.radians(angle_deg)), math.sin(math.radians(angle_deg))
    pts = [(x * c - y * s, x * s + y * c, z) for x, y in [(0, 0), (w, 0), (w, h), (0, h)]]
    return shapely.Polygon(pts)


def spacing_along(res):
    """Median distance between consecutive samples of a strip, and between neighbouring strips."""
    s, strip = res["samples"], res["strip"]
    along = np.concatenate([np.linalg.norm(np.diff(s[strip == k], axis=0), axis=1) for k in np.unique(strip)])
    first = np.array([s[strip == k][0] for k in np.unique(strip)])
    d = res["strip_direction"]
    across = first - np.outer((first - first[0]) @ d, d)  # remove the along-strip component
    return along, np.linalg.norm(np.diff(across, axis=0), axis=1)


@pytest.mark.parametrize("angle", [0.0, 30.0])
def test_flat_100x60_spacings_and_count(angle):
    res = surface_strips(rect(100, 60, angle), [0, 0, 1], 15.0, CAM, 0.65, 0.5)
    strip_sp = 0.5 * GSD15 * 5280
    sample_sp = 0.35 * GSD15 * 3956
    assert (res["strip_spacing_m"], res["sample_spacing_m"]) == pytest.approx((strip_sp, sample_sp))
    along, across = spacing_along(res)
    np.testing.assert_allclose(along, sample_sp, atol=0.01)
    np.testing.assert_allclose(across, strip_sp, atol=0.01)
    # strips run along the 100 m side (fewest strips): ceil(60/10.89) + 1 = 7 strips x ceil(100/5.711) = 18.
    assert res["n_strips"] == math.ceil(60 / strip_sp) + 1 == 7
    assert len(res["samples"]) == 7 * math.ceil(100 / sample_sp) == 126
    np.testing.assert_allclose(abs(res["strip_direction"] @ [math.cos(math.radians(angle)),
                                                           math.sin(math.radians(angle)), 0]), 1, atol=1e-9)
    # centred placement: first/last sample at most half a spacing inside the ends, outer strips at most
    # half a spacing outside the outline
    local = res["samples"][:, :2] @ np.array([[math.cos(math.radians(angle)), -math.sin(math.radians(angle))],
                                              [math.sin(math.radians(angle)), math.cos(math.radians(angle))]])
    assert local[:, 0].min() == pytest.approx((100 - 17 * sample_sp) / 2, abs=1e-6)
    assert local[:, 1].min() == pytest.approx((60 - 6 * strip_sp) / 2, abs=1e-6)
    assert -strip_sp / 2 <= local[:, 1].min() <= 0
    # nadir views 15 m above, yaw along the strip heading so the image width runs across the strips
    np.testing.assert_allclose(res["positions"][:, 2], 15.0)
    np.testing.assert_allclose(res["pitch_deg"], -90.0)
    heading_error = np.abs(np.mod(res["yaw_deg"] - (90 - angle) + 90, 180) - 90)  # heading +-180 alike
    np.testing.assert_allclose(heading_error, 0, atol=1e-6)


def test_images_cover_the_polygon():
    res = surface_strips(rect(100, 60), [0, 0, 1], 15.0, CAM, 0.65, 0.5)
    fw, fh = footprint_m(15.0, CAM)
    g = np.stack(np.meshgrid(np.linspace(0, 100, 51), np.linspace(0, 60, 31)), -1).reshape(-1, 2)
    # nadir heading east: image width along y (across), height along x (along the strip)
    dx = np.abs(g[:, None, 0] - res["samples"][None, :, 0])
    dy = np.abs(g[:, None, 1] - res["samples"][None, :, 1])
    assert ((dx <= fh / 2) & (dy <= fw / 2)).any(axis=1).all()


def test_hole_splits_lines_into_strips():
    outer = [(0, 0, 0), (60, 0, 0), (60, 50, 0), (0, 50, 0)]
    hole = [(20, 5, 0), (40, 5, 0), (40, 45, 0), (20, 45, 0)]
    res = surface_strips(shapely.Polygon(outer, [hole]), [0, 0, 1], 15.0, CAM, 0.65, 0.5)
    strip_sp = 0.5 * GSD15 * 5280
    n_lines = math.ceil(50 / strip_sp) + 1
    lines = (50 - (n_lines - 1) * strip_sp) / 2 + np.arange(n_lines) * strip_sp
    # a line is split where the hole is more than half a strip spacing away from the polygon on both sides
    crossing = ((lines > 5 + strip_sp / 2) & (lines < 45 - strip_sp / 2)).sum()
    assert crossing == 2
    assert res["n_strips"] == n_lines + crossing
    core = shapely.Polygon([(20, 5 + strip_sp / 2), (40, 5 + strip_sp / 2), (40, 45 - strip_sp / 2), (20, 45 - strip_sp / 2)])
    inside = shapely.contains_xy(core, res["samples"][:, 0], res["samples"][:, 1])
    assert not inside[np.abs(res["samples"][:, 0] - 30) < 10 - 0.35 * GSD15 * 3956 / 2].any()


def test_facade_facing_north():
    wall = shapely.Polygon([(40, 0, 0), (0, 0, 0), (0, 0, 12), (40, 0, 12)])
    res = surface_strips(wall, [0, 1, 0], 15.0, CAM, 0.65, 0.5)
    np.testing.assert_allclose(res["pitch_deg"], 0.0, atol=1e-9)
    np.testing.assert_allclose(res["yaw_deg"], 180.0, atol=1e-9)
    np.testing.assert_allclose(res["positions"][:, 1], 15.0)
    # roll 0 => image width horizontal => strips are vertical lines spaced along the wall
    np.testing.assert_allclose(abs(res["strip_direction"][2]), 1.0)
    assert res["n_strips"] == math.ceil(40 / (0.5 * GSD15 * 5280)) + 1
    assert len(res["samples"]) == res["n_strips"] * math.ceil(12 / (0.35 * GSD15 * 3956))
    assert res["samples"][:, 2].min() > 0  # no view below the wall's foot


def test_underside_is_out_of_gimbal():
    res = surface_strips(rect(20, 10), [0, 0, -1], 15.0, CAM, 0.65, 0.5)
    assert not res["in_gimbal"] and len(res["samples"]) == 0


def test_line_strip_spacing():
    n = np.array([0.0, -1.0, 1.0]) / math.sqrt(2)
    res = line_strip(shapely.LineString([(0, 0, 10), (30, 0, 10)]), n, 15.0, CAM, 0.65)
    sp_ = 0.35 * GSD15 * 3956
    assert len(res["samples"]) == math.ceil(30 / sp_)
    np.testing.assert_allclose(np.diff(res["samples"][:, 0]), sp_, atol=0.01)
    np.testing.assert_allclose(res["positions"] - res["samples"], np.tile(15 * n, (len(res["samples"]), 1)))
    np.testing.assert_allclose(res["pitch_deg"], -45.0)
    np.testing.assert_allclose(res["yaw_deg"], 0.0, atol=1e-9)  # looks north at a south-facing eave
    assert (res["strip"] == 0).all() and (res["order"] == np.arange(len(res["samples"]))).all()


def test_point_greedy_stops_before_redundant_candidates():
    # 12 point targets within 3 m of each other, no other views: one pair of views covers them all.
    rng = np.random.default_rng(0)
    s = np.column_stack([rng.uniform(0, 3, (12, 2)), np.zeros(12)])
    n = np.tile([0.0, 0.0, 1.0], (12, 1))
    cand = point_candidates(s, n, 30.0, tilt_deg=20.0, camera=CAM)
    assert len(cand["positions"]) == 60
    vis = visibility(s, n, cand["positions"], cand["pitch_deg"], cand["yaw_deg"], None, CAM, 60.0)
    chosen, h = select_point_views(s, n, np.full(12, 0.5), 60.0, vis, cand["positions"], 0, 1.3)
    assert 2 <= len(chosen) < 20
    assert len(set(chosen.tolist())) == len(chosen)
    assert (h >= 1.3).all()


def test_point_greedy_takes_nothing_when_already_covered():
    s, n = np.zeros((1, 3)), np.array([[0.0, 0, 1]])
    existing = np.array([[-6, 0, 15.0], [0, 0, 15.0], [6, 0, 15.0], [0, 6, 15.0], [0, -6, 15.0]])
    cand = point_candidates(s, n, 15.0, 20.0, CAM)
    pos = np.vstack([existing, cand["positions"]])
    vis = sp.csr_matrix(np.ones((1, len(pos)), dtype=bool))
    chosen, h = select_point_views(s, n, [1.0], 30.0, vis, pos, len(existing), 1.3)
    assert len(chosen) == 0 and h[0] >= 1.3


def test_point_greedy_cannot_help_isolated_unseen_point():
    s, n = np.zeros((1, 3)), np.array([[0.0, 0, 1]])
    cand = point_candidates(s, n, 30.0, 0.0, CAM)  # Eq. (6) only: one view, no pair possible
    vis = sp.csr_matrix(np.ones((1, 1), dtype=bool))
    chosen, h = select_point_views(s, n, [1.0], 60.0, vis, cand["positions"], 0, 1.3)
    assert len(chosen) == 0 and h[0] == 0.0


def box_site():
    rows, tid = [], 0
    x0, y0, x1, y1, hgt = 0.0, 0.0, 20.0, 15.0, 10.0
    faces = [([(x0, y0, hgt), (x1, y0, hgt), (x1, y1, hgt), (x0, y1, hgt)], (0, 0, 1)),
             ([(x0, y0, 0), (x1, y0, 0), (x1, y0, hgt), (x0, y0, hgt)], (0, -1, 0)),
             ([(x1, y0, 0), (x1, y1, 0), (x1, y1, hgt), (x1, y0, hgt)], (1, 0, 0)),
             ([(x1, y1, 0), (x0, y1, 0), (x0, y1, hgt), (x1, y1, hgt)], (0, 1, 0)),
             ([(x0, y1, 0), (x0, y0, 0), (x0, y0, hgt), (x0, y1, hgt)], (-1, 0, 0)),
             ([(x0, y0, 0), (x0, y1, 0), (x1, y1, 0), (x1, y0, 0)], (0, 0, -1))]
    for c, n in faces:
        p = shapely.Polygon(c)
        rows.append(dict(target_id=tid, kind="surface", geometry=shapely.to_wkb(p), nx=n[0], ny=n[1], nz=n[2],
                         area_m2=float(p.area) or 1.0, length_m=0.0, building_id=0, **{"class": "building"}))
        tid += 1
    # Line targets on the shared edges (eaves and vertical corners), normal = sum of the two faces' normals.
    corners = [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]
    wall_n = [np.array(n, dtype=float) for _, n in faces[1:5]]
    for i in range(4):
        a, b = corners[i], corners[(i + 1) % 4]
        for line, n in ((((*a, hgt), (*b, hgt)), wall_n[i] + [0, 0, 1]),
                        (((*a, 0), (*a, hgt)), wall_n[i] + wall_n[i - 1])):
            n = n / np.linalg.norm(n)
            geom = shapely.LineString(line)
            rows.append(dict(target_id=tid, kind="line", geometry=shapely.to_wkb(geom), nx=n[0], ny=n[1], nz=n[2],
                             area_m2=0.0, length_m=geom.length, building_id=0, **{"class": "building"}))
            tid += 1
    g = shapely.Polygon([(-30, -30, 0), (50, -30, 0), (50, 45, 0), (-30, 45, 0)], [[(0, 0, 0), (20, 0, 0), (20, 15, 0), (0, 15, 0)]])
    rows.append(dict(target_id=tid, kind="surface", geometry=shapely.to_wkb(g), nx=0.0, ny=0.0, nz=1.0,
                     area_m2=float(g.area), length_m=0.0, building_id=-1, **{"class": "ground"}))
    for k, (x, y) in enumerate([(80.0, 80.0), (81.0, 80.5), (35.0, 30.0)]):
        rows.append(dict(target_id=tid + 1 + k, kind="point", geometry=shapely.to_wkb(shapely.Point(x, y, 0)),
                         nx=0.0, ny=0.0, nz=1.0, area_m2=0.5, length_m=0.0, building_id=-1, **{"class": "vegetation"}))
    box = trimesh.creation.box(extents=(20, 15, 10))
    box.apply_translation((10, 7.5, 5))
    ground = trimesh.Trimesh([(-60, -60, -0.01), (120, -60, -0.01), (120, 120, -0.01), (-60, 120, -0.01)],
                             [(0, 1, 2), (0, 2, 3)])
    mesh = trimesh.util.concatenate([box, ground])
    return pd.DataFrame(rows), MeshRaycaster(mesh.vertices, mesh.faces)


def test_class_tables_and_merge_on_a_box():
    targets, rc = box_site()
    params = ViewpointParams()
    tables = {c: class_viewpoints(targets, c, params, CAM) for c in ("building", "ground", "vegetation")}
    b = tables["building"]
    assert list(b.columns) == list(VIEW_COLUMNS)
    assert b.attrs["skipped_out_of_gimbal"] == 1  # the model's underside
    assert set(b["kind"]) == {"surface", "line"} and (b["distance_m"] == 15.0).all()
    assert (tables["ground"]["distance_m"] == 30.0).all()
    np.testing.assert_allclose(tables["ground"]["gsd_m"], 2 * GSD15)
    assert len(tables["vegetation"]) == 0  # vegetation has only point targets here
    views, summary = merge_viewpoints(tables, targets, rc, params, CAM)
    assert (views["view_id"] == np.arange(len(views))).all()
    strips = views[views["strip_id"] >= 0].groupby("strip_id")["class"].nunique()
    assert (strips == 1).all()
    assert views["strip_id"].max() + 1 == sum(t["strip_id"].nunique() for t in tables.values())
    pts = views[views["kind"] == "point"]
    assert (pts["strip_id"] == -1).all() and (pts["class"] == "vegetation").all()
    # the two isolated close points need their own views, the one over the ground strips needs none
    assert set(pts["target_id"]) <= {targets["target_id"].max() - 2, targets["target_id"].max() - 1}
    assert summary["point_targets"]["chosen"] == len(pts) >= 2
    assert summary["counts"]["building"] == {"surface": int((b["kind"] == "surface").sum()),
                                             "line": int((b["kind"] == "line").sum())}
    assert summary["reconstructability"]["building"]["fraction_h_ok"] >= 0.95


def test_bad_parameters_rejected_before_work():
    for bad in (dict(forward_overlap=0.95), dict(side_overlap=-0.1), dict(distance_m=0.0),
                dict(distance_m=-15.0), dict(classes=("building", "roof"))):
        with pytest.raises(ParameterError):
            ViewpointParams(**bad)
    with pytest.raises(ParameterError, match="unknown class 'roof'"):
        class_viewpoints(pd.DataFrame(), "roof", ViewpointParams(), CAM)
    with pytest.raises(ParameterError, match="unknown class"):
        merge_viewpoints({"roofs": pd.DataFrame()}, pd.DataFrame(), None)
    assert strip_spacings(15.0, CAM, 0.65, 0.5) == pytest.approx((0.5 * GSD15 * 5280, 0.35 * GSD15 * 3956))


def test_class_keys_are_the_per_class_fields():
    changed = ViewpointParams(vegetation_multiplier=4.0)
    assert ViewpointParams.class_keys("vegetation") == ("vegetation_multiplier", "vegetation_sweep_forward_overlap")
    assert changed.class_distance("vegetation") == 60.0 and changed.class_distance("ground") == 30.0
    for cls in ("building", "ground", "water", "vegetation"):
        assert all(hasattr(changed, k) for k in ViewpointParams.class_keys(cls))
    with pytest.raises(ParameterError, match="unknown class"):
        ViewpointParams.class_keys("roof")


def test_line_strip_follows_a_closed_boundary():
    ring = shapely.LineString([(0, 0, 2), (40, 0, 2), (40, 20, 2), (0, 20, 2), (0, 0, 2)])
    res = line_strip(ring, [0, 0, 1], 30.0, CAM, 0.65)
    sp_ = 0.35 * 2 * GSD15 * 3956
    assert len(res["samples"]) == math.ceil(120 / sp_)
    assert shapely.distance(ring, shapely.points(res["samples"])).max() < 1e-9
    np.testing.assert_allclose(res["samples"][:, 2], 2.0)
    np.testing.assert_allclose(res["positions"][:, 2], 32.0)
    np.testing.assert_allclose(res["pitch_deg"], -90.0)
    # nadir line views head along the local boundary segment: east on the first side, north on the second
    first = res["samples"][:, 1] < 1e-9
    east = np.abs(res["samples"][:, 0] - 40) < 1e-9
    np.testing.assert_allclose(res["yaw_deg"][first & ~east], 90.0)


def test_small_patch_gets_one_centred_view():
    res = surface_strips(rect(4, 3), [0, 0, 1], 15.0, CAM, 0.65, 0.5)
    assert res["n_strips"] == 1 and len(res["samples"]) == 1
    np.testing.assert_allclose(res["samples"][0], [2, 1.5, 0], atol=1e-9)
    # just wider than half a strip spacing, or narrow but long (a tower wall): two lines
    w = 0.5 * GSD15 * 5280 / 2 + 0.1
    assert surface_strips(rect(20, w), [0, 0, 1], 15.0, CAM, 0.65, 0.5)["n_strips"] == 2
    wall = shapely.Polygon([(0, 0, 0), (5, 0, 0), (5, 0, 30), (0, 0, 30)])
    res = surface_strips(wall, [0, -1, 0], 15.0, CAM, 0.65, 0.5)
    assert res["n_strips"] == 2 and len(res["samples"]) == 2 * math.ceil(30 / (0.35 * GSD15 * 3956))


def building_samples(targets, spacing=math.sqrt(2.0)):
    """Grid samples (S, 3) and normals (S, 3) of the building surface targets a view can face (not the underside)."""
    surf = targets[(targets["kind"] == "surface") & (targets["class"] == "building") & (targets["nz"] > -0.5)]
    pts = [polygon_samples(shapely.from_wkb(g), (x, y, z), spacing) for g, x, y, z in
           surf[["geometry", "nx", "ny", "nz"]].itertuples(index=False)]
    nrm = [np.tile([x, y, z], (len(p), 1)) for p, (x, y, z) in zip(pts, surf[["nx", "ny", "nz"]].to_numpy())]
    return np.vstack(pts), np.vstack(nrm)


def test_prune_removes_redundant_strips_and_keeps_coverage():
    targets, rc = box_site()
    params = ViewpointParams()
    single = class_viewpoints(targets, "building", params, CAM)
    # the same strips flown twice (0.2 m apart): every sample is seen far above H_T
    twin = single.copy()
    twin["x"] += 0.2
    twin["strip_id"] += single["strip_id"].max() + 1
    ground = class_viewpoints(targets, "ground", params, CAM)
    ground["strip_id"] += twin["strip_id"].max() + 1
    views = pd.concat([single, twin, ground], ignore_index=True)
    views["safety_status"] = "unchanged"
    views.loc[views.index[:3], "safety_status"] = "dropped"
    out = prune_redundant_strips(views, *building_samples(targets), rc, params, CAM)
    bld = targets[targets["class"] == "building"]
    before = surface_reconstructability(views[views["safety_status"] != "dropped"], bld, rc, params, CAM, 0.5)
    after = surface_reconstructability(out[out["safety_status"] != "dropped"], bld, rc, params, CAM, 0.5)
    assert after["building"]["fraction_h_ok"] == before["building"]["fraction_h_ok"] >= 0.95
    kept = out[(out["class"] == "building") & (out["safety_status"] != "dropped")]
    assert len(kept) < len(single) - 3  # more than the duplicates go
    assert out.attrs["pruned_views"] == len(views) - len(out)
    # dropped rows are passed through untouched, other classes are never pruned
    assert (out["safety_status"] == "dropped").sum() == 3
    assert (out["class"] == "ground").sum() == len(ground)
    # a pruned strip is still one contiguous run of its strip order (one distance trigger fits it)
    for _, g in kept.groupby("strip_id"):
        o = np.sort(g["strip_order"].to_numpy())
        assert (np.diff(o) == 1).all()


def test_prune_keeps_every_view_a_sample_needs():
    # one wall, its strips only: every view is one some sample needs for H >= H_T, so all stay
    wall = shapely.Polygon([(0, 0, 0), (30, 0, 0), (30, 0, 10), (0, 0, 10)])
    targets = pd.DataFrame([dict(target_id=0, kind="surface", geometry=shapely.to_wkb(wall), nx=0.0, ny=-1.0, nz=0.0,
                                 area_m2=300.0, length_m=0.0, building_id=0, **{"class": "building"})])
    views = class_viewpoints(targets, "building", ViewpointParams(), CAM)
    out = prune_redundant_strips(views, *building_samples(targets), None, ViewpointParams(), CAM)
    before = surface_reconstructability(views, targets, None, ViewpointParams(), CAM, 0.5)["building"]
    after = surface_reconstructability(out, targets, None, ViewpointParams(), CAM, 0.5)["building"]
    assert after["fraction_h_ok"] == before["fraction_h_ok"] == 1.0
    assert len(out) == len(views) and out.attrs["pruned_views"] == 0


def prune_reference(views, samples, normals, raycaster, params, camera):
    """The pruning greedy written straightforwardly: visibility per range on the tiled samples, and
    every removal test recomputes the capped H of the samples the removed views see from scratch.
    Returns the kept rows like `prune_redundant_strips`."""
    out = views.reset_index(drop=True)
    active = (out["safety_status"] != "dropped").to_numpy() if "safety_status" in out else np.ones(len(out), bool)
    cand = active & (out["class"] == "building").to_numpy() & (out["strip_id"].to_numpy() >= 0)
    ranges = np.unique([params.d_max_factor * params.class_distance(c) for c in params.classes])
    dmax = np.repeat(ranges, len(samples))
    pts, nrm = np.tile(samples, (len(ranges), 1)), np.tile(normals, (len(ranges), 1))
    cap = params.prune_h_factor * params.h_threshold
    pos = out[["x", "y", "z"]].to_numpy(np.float64)
    vis = visibility(pts, nrm, pos, out["pitch_deg"].to_numpy(), out["yaw_deg"].to_numpy(), raycaster, camera,
                     dmax, params.ray_offset_m).tocsc()
    keep = active.copy()

    def capped_h(rows, live):
        sub = vis[:, np.flatnonzero(live)].tocsr()[rows]
        return np.minimum(reconstructability(pts[rows], nrm[rows], pos[live], sub, dmax[rows], h_cap=cap), cap)

    h0 = capped_h(np.arange(len(pts)), active)
    protect = h0 >= params.h_threshold

    def removable(idx):
        rows = np.flatnonzero(np.asarray(vis[:, idx].sum(axis=1)).ravel() > 0)
        rows = rows[protect[rows]]
        keep[idx] = False
        if len(rows) and (capped_h(rows, keep) < h0[rows] - 1e-9).any():
            keep[idx] = True
            return False
        return True

    sid, order = out["strip_id"].to_numpy(), out["strip_order"].to_numpy()
    members = {k: np.flatnonzero(cand & (sid == k)) for k in np.unique(sid[cand]).tolist()}
    by_size = sorted(members, key=lambda k: (len(members[k]), k))
    n_strips = sum(removable(members[k]) for k in by_size)
    for k in by_size:
        run = members[k][keep[members[k]]]
        run = run[np.argsort(order[run], kind="stable")]
        lo, hi = 0, len(run) - 1
        while lo < hi and removable(run[lo:lo + 1]):
            lo += 1
        while hi > lo and removable(run[hi:hi + 1]):
            hi -= 1
    return out[keep | ~active].reset_index(drop=True), n_strips


@pytest.mark.parametrize("jitter", [0.0, 1.5])
@pytest.mark.parametrize("bound_factor", [1.0, 2.0])
def test_prune_equals_the_straightforward_greedy(jitter, bound_factor, monkeypatch):
    # overlapping strips (the box's strips flown twice, the twin moved by a random offset) and ground
    # views that see the walls at the ground's range: whole strips and strip ends go, others stay.
    # The pruning follows most samples by a lower bound of H (bound_factor x the cap; at 1.0 nearly every
    # protected sample): its choices are still those of the exact greedy.
    import semplan_ops.viewpoints.strips as strips_module

    monkeypatch.setattr(strips_module, "_PRUNE_BOUND_FACTOR", bound_factor)
    targets, rc = box_site()
    params = ViewpointParams()
    single = class_viewpoints(targets, "building", params, CAM)
    twin = single.copy()
    rng = np.random.default_rng(3)
    twin[["x", "y", "z"]] += 0.2 + jitter * rng.standard_normal((len(twin), 3))
    twin["strip_id"] += single["strip_id"].max() + 1
    ground = class_viewpoints(targets, "ground", params, CAM)
    ground["strip_id"] += twin["strip_id"].max() + 1
    views = pd.concat([single, twin, ground], ignore_index=True)
    views["safety_status"] = "unchanged"
    views.loc[views.index[[2, 40]], "safety_status"] = "dropped"
    samples, normals = building_samples(targets, 1.0)
    out = prune_redundant_strips(views, samples, normals, rc, params, CAM)
    ref, n_strips = prune_reference(views, samples, normals, rc, params, CAM)
    assert 0 < out.attrs["pruned_views"] < (views["class"] == "building").sum() - len(single) // 2
    pd.testing.assert_frame_equal(out, ref)
    assert out.attrs["pruned_strips"] == n_strips
    # views were taken off strip ends too, not only whole strips
    kept_strips = set(out.loc[out["class"] == "building", "strip_id"])
    assert any(0 < (out["strip_id"] == k).sum() < (views["strip_id"] == k).sum() for k in kept_strips)
