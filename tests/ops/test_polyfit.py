"""Polyfit building models (§3.4.1) on synthetic buildings of known shape and on hand-made edge cases."""

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import trimesh

import semplan_ops.targets.polyfit.fallback as fallback
import semplan_ops.targets.polyfit.model as polyfit_model
import semplan_ops.targets.polyfit.selection as selection

from semplan_ops.core.labels import BUILDING, GROUND, fold_sum_labels
from semplan_ops.core.mesh_io import load_mesh
from semplan_ops.core.params import SynthParams, TargetParams
from semplan_ops.targets.polyfit import (COLUMNS, Planes, building_regions, building_summary, buildings_line,
    candidate_faces, choose_model, detect_planes, footprint_walls, merge_planes, model_edges_closed, model_mesh,
    reconstruct_building, reconstruct_buildings, region_base_heights, sample_region)
from semplan_ops.targets.polyfit.selection import milp_outcome
from semplan_ops.synthetic.generator import building_scene, generate_site
from semplan_ops.core.errors import BuildingWarning, InputError

PARAMS = TargetParams(sample_spacing_m=0.7)


def _true_facets(surface: trimesh.Trimesh) -> int:
    """Planar faces of the true surface: coplanar triangle groups plus lone triangles."""
    groups = surface.facets
    return len(groups) + len(surface.faces) - sum(len(g) for g in groups)


def _hausdorff(a: trimesh.Trimesh, b: trimesh.Trimesh, n: int = 2000) -> float:
    """Symmetric Hausdorff distance (m) from exact point-to-surface distances of even samples."""
    pa, _ = trimesh.sample.sample_surface_even(a, n, seed=1)
    pb, _ = trimesh.sample.sample_surface_even(b, n, seed=2)
    return max(np.abs(trimesh.proximity.closest_point(b, pa)[1]).max(),
               np.abs(trimesh.proximity.closest_point(a, pb)[1]).max())


def _as_polygons(table):
    return [np.asarray(v, dtype=np.float64) for v in table["vertices"]]


def _cube_polygons(lo=0.0, hi=1.0):
    """Outward CCW polygons of an axis-aligned cube."""
    c = np.array([[lo, lo, lo], [hi, lo, lo], [hi, hi, lo], [lo, hi, lo],
                  [lo, lo, hi], [hi, lo, hi], [hi, hi, hi], [lo, hi, hi]])
    quads = [[0, 3, 2, 1], [4, 5, 6, 7], [0, 1, 5, 4], [1, 2, 6, 5], [2, 3, 7, 6], [3, 0, 4, 7]]
    return [c[q] for q in quads]


def _grid(n, step, z_of_xy):
    """Triangulated height-field grid of n x n vertices, spacing step (m), centred on (0, 0)."""
    x = (np.arange(n) - (n - 1) / 2) * step
    gx, gy = np.meshgrid(x, x, indexing="ij")
    verts = np.column_stack([gx.ravel(), gy.ravel(), z_of_xy(gx.ravel(), gy.ravel())])
    idx = np.arange(n * n).reshape(n, n)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    faces = np.concatenate([np.column_stack([a, b, c]), np.column_stack([a, c, d])])
    return verts, faces


@pytest.mark.parametrize("kind", ["box", "L", "gable", "tower"])
def test_synthetic_building_is_closed_close_and_compact(kind):
    """Acceptance: closed model, Hausdorff <= 0.5 m to the true surface, <= 2x its facet count."""
    site = building_scene(kind, seed=3)
    table, reports = reconstruct_buildings(site.vertices, site.faces, fold_sum_labels(site.labels), PARAMS)
    assert [r["status"] for r in reports] == ["ok"], reports
    rep = reports[0]
    assert rep["closed"] and rep["milp_status"] == "optimal" and not rep["simplified"]
    assert rep["milp_vars"] > 0 and rep["milp_constraints"] > 0 and rep["n_candidates"] >= len(table)
    polys = _as_polygons(table)
    assert model_edges_closed(polys)
    truth = site.buildings[0].surface
    model = trimesh.Trimesh(*model_mesh(polys))  # merges the shared vertices
    assert _hausdorff(model, truth) <= 0.5
    assert len(table) <= 2 * _true_facets(truth)
    # outward orientation: positive volume close to the truth, every edge used once in each direction
    assert model.volume == pytest.approx(truth.volume, rel=0.03)
    assert model.is_winding_consistent and model.is_watertight


def test_output_table_normals_areas_and_ccw_vertices():
    site = building_scene("gable", seed=1)
    table, _ = reconstruct_buildings(site.vertices, site.faces, fold_sum_labels(site.labels), PARAMS)
    assert list(table.columns) == COLUMNS
    assert table["building_id"].dtype == np.int64 and table["face_id"].dtype == np.int64
    assert (table["face_id"].to_numpy() == np.arange(len(table))).all()
    polys = _as_polygons(table)
    interior = np.vstack(polys).mean(axis=0)
    for p, (_, row) in zip(polys, table.iterrows()):
        n = np.array([row.nx, row.ny, row.nz])
        newell = np.cross(p, np.roll(p, -1, axis=0)).sum(axis=0)
        # CCW seen from outside: the vertex order's Newell normal is the stored outward normal
        assert np.linalg.norm(n) == pytest.approx(1.0)
        assert newell / np.linalg.norm(newell) == pytest.approx(n, abs=1e-6)
        assert row.area == pytest.approx(0.5 * np.linalg.norm(newell))
        # the gable house is convex: its centroid lies behind every face
        assert n @ (interior - p.mean(axis=0)) < 0
    # two roof faces sloping up to the ridge, one horizontal bottom facing down
    assert (table["nz"] < -0.99).sum() == 1
    assert ((table["nz"] > 0.2) & (table["nz"] < 0.99)).sum() == 2


def test_building_regions_filters_by_area_and_height():
    def z(x, y):
        tall = (np.abs(x - 8) <= 4) & (np.abs(y) <= 4)     # 8 x 8 m, 6 m high: a building
        low = (np.abs(x + 8) <= 4) & (np.abs(y) <= 4)      # 8 x 8 m, 1 m high: too low
        spike = (np.abs(x) < 0.1) & (np.abs(y - 8) < 0.1)  # one vertex 3 m up: 6 faces, ~12 m^2
        return np.where(tall, 6.0, np.where(low, 1.0, np.where(spike, 3.0, 0.0)))
    verts, faces = _grid(41, 1.0, z)
    labels = np.where(verts[faces, 2].max(axis=1) > 0.5, BUILDING, GROUND).astype(np.int8)
    regions, rejections = building_regions(verts, faces, labels, TargetParams())
    assert len(regions) == 1
    assert verts[faces[regions[0]], 0].mean() == pytest.approx(8.0, abs=0.5)
    reasons = sorted(r["reason"].split()[0] for r in rejections)
    assert reasons == ["area", "height"]
    assert region_base_heights(verts, faces, labels, regions) == pytest.approx([0.0])
    # the stage reports the rejected regions too, with building_id -1 and the reason
    table, reports = reconstruct_buildings(verts, faces, labels, PARAMS)
    assert sorted((r["building_id"], r["status"]) for r in reports) == [(-1, "skipped"), (-1, "skipped"), (0, "ok")]
    assert set(table["building_id"]) == {0}


def test_degenerate_region_is_skipped():
    # a 20 m x 20 m ramp rising 4 m: area and height pass, but every point lies on one plane
    verts, faces = _grid(21, 1.0, lambda x, y: 0.2 * x)
    labels = np.full(len(faces), BUILDING, dtype=np.int8)
    table, reports = reconstruct_buildings(verts, faces, labels, PARAMS)
    assert len(reports) == 1 and reports[0]["status"] == "skipped"
    assert "degenerate" in reports[0]["reason"]
    # no building left behind: too flat for a 2.5D prism, the region's plane segment is its target
    assert list(table.columns) == COLUMNS and set(table["model"]) == {"segments"}
    assert reports[0]["model"] == "segments" and "degenerate" in reports[0]["model_reason"]
    assert table["area"].sum() == pytest.approx(20.0 * np.hypot(20.0, 4.0), rel=0.1)


def test_no_building_faces_gives_empty_table_and_warning():
    verts, faces = _grid(11, 1.0, lambda x, y: 0.0 * x)
    labels = np.full(len(faces), GROUND, dtype=np.int8)
    with pytest.warns(BuildingWarning):
        table, reports = reconstruct_buildings(verts, faces, labels, PARAMS)
    assert table.empty and list(table.columns) == COLUMNS and reports == []
    with pytest.raises(InputError, match="face_labels"):
        reconstruct_buildings(verts, faces, labels[:-1], PARAMS)


def test_oversized_arrangement_is_simplified():
    site = building_scene("L", seed=0)
    params = TargetParams(sample_spacing_m=0.7, max_candidate_faces=60)
    table, reports = reconstruct_buildings(site.vertices, site.faces, fold_sum_labels(site.labels), params)
    rep = reports[0]
    # the L needs 8 planes (104 candidates); dropping the two smallest walls leaves a closed box (54)
    assert rep["simplified"] and rep["n_planes"] == 6 and rep["n_candidates"] == 54
    assert rep["status"] == "ok" and rep["closed"]
    # the box is far from the L's samples: the closed 2.5D prism of the L's outline replaces it
    assert rep["model"] == "2.5d" and rep["model_reason"].startswith("poor Polyfit model")
    assert rep["model_distance_m"] < params.fallback_max_distance_m
    assert model_edges_closed(_as_polygons(table))


def test_cube_arrangement_has_nine_cells_per_plane():
    normal = np.array([[-1, 0, 0], [1, 0, 0], [0, -1, 0], [0, 1, 0], [0, 0, -1], [0, 0, 1]], dtype=float)
    offset = np.array([0.0, -1.0, 0.0, -1.0, 0.0, -1.0])
    cand = candidate_faces(normal, offset, np.full(3, -1.0), np.full(3, 2.0))
    assert len(cand.face_plane) == 54
    assert (np.bincount(cand.face_plane) == 9).all()
    sizes = np.array([len(f) for f in cand.edge_faces.values()])
    # the 12 cube-edge lines, 3 segments each inside the box, carry 4 faces; box-side edges carry 1
    assert (sizes == 4).sum() == 12 * 3 and set(sizes.tolist()) == {1, 4}
    # vertices are shared exactly: the cube corner (1, 1, 1) exists once
    assert (np.abs(cand.vertices - 1.0).max(axis=1) < 1e-9).sum() == 1


def test_plane_merging_follows_angle_and_support_rules():
    rng = np.random.default_rng(0)
    uv = rng.uniform(-5, 5, (400, 2))
    flat = np.column_stack([uv, np.zeros(400)])
    tilt = np.radians(4.0)
    tilted = np.column_stack([uv[:, 0], uv[:, 1], uv[:, 0] * np.tan(tilt)])        # 4 deg, overlapping
    parallel = np.column_stack([uv, np.full(400, 3.0)])                            # 0 deg, 3 m away
    wall = np.column_stack([np.full(400, 5.0), uv[:, 0], uv[:, 1] + 5])            # 90 deg
    pts = np.vstack([flat, tilted, parallel, wall])
    planes = Planes(np.array([[0, 0, 1.0], [-np.sin(tilt), 0, np.cos(tilt)], [0, 0, 1.0], [1.0, 0, 0]]),
                    np.array([0.0, 0.0, -3.0, -5.0]),
                    [np.arange(400), np.arange(400, 800), np.arange(800, 1200), np.arange(1200, 1600)])
    merged = merge_planes(pts, planes, TargetParams(ransac_distance_m=0.3))
    sizes = sorted(len(s) for s in merged.support)
    assert sizes == [400, 400, 800]
    big = merged.support[int(np.argmax([len(s) for s in merged.support]))]
    assert set(big.tolist()) == set(range(800))


def test_model_edges_closed():
    cube = _cube_polygons()
    assert model_edges_closed(cube)
    assert not model_edges_closed(cube[:-1])
    assert not model_edges_closed(cube + [cube[0]])  # bottom edges shared by three faces
    v, t = model_mesh(cube)
    mesh = trimesh.Trimesh(v, t)
    assert mesh.is_watertight and mesh.volume == pytest.approx(1.0)


def test_missing_facade_is_closed_by_a_footprint_wall():
    """A proxy without one facade (nadir imagery): a vertical plane on the footprint outline closes it."""
    site = building_scene("box", seed=3)
    labels = fold_sum_labels(site.labels).copy()
    tri = site.vertices[site.faces]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    labels[(labels == BUILDING) & (n[:, 0] > 0.9 * np.linalg.norm(n, axis=1))] = GROUND   # east facade
    table, reports = reconstruct_buildings(site.vertices, site.faces, labels, PARAMS)
    assert reports[0]["status"] == "ok" and reports[0]["n_footprint_walls"] == 1
    model = trimesh.Trimesh(*model_mesh(_as_polygons(table)))
    assert model.is_watertight and len(table) == 6
    assert _hausdorff(model, site.buildings[0].surface) <= 0.5


def test_real_sum_tile():
    """Real SUM tile (Helsinki): the building cut by the tile border gets a closed model that lies on its
    samples; the two facade fragments (one plane each) are degenerate for Polyfit and keep their plane
    segments as targets."""
    path = Path(__file__).resolve().parents[3] / "shared" / "data" / "external" / "sum_tiny_test_c.ply"
    if not path.exists():
        pytest.skip(f"{path} not present")
    mesh = load_mesh(path)
    table, reports = reconstruct_buildings(mesh.vertices, mesh.faces, mesh.gt_labels, TargetParams())
    status = sorted((r["status"], r["reason"].split(":")[0]) for r in reports if r["building_id"] >= 0)
    assert status == [("ok", ""), ("skipped", "degenerate region"), ("skipped", "degenerate region")]
    ok = next(r for r in reports if r["status"] == "ok")
    # the facade fragments are not left behind: their plane segments are their targets
    assert sorted(r["model"] for r in reports if r["building_id"] >= 0) == ["polyfit", "segments", "segments"]
    model = trimesh.Trimesh(*model_mesh(_as_polygons(table[table["building_id"] == ok["building_id"]])))
    assert model.is_watertight and model.volume > 0
    regions, _ = building_regions(mesh.vertices, mesh.faces, mesh.gt_labels, TargetParams())
    pts, _ = sample_region(mesh.vertices, mesh.faces, regions[ok["building_id"]], 0.5)
    dist = np.abs(trimesh.proximity.closest_point(model, pts)[1])
    assert np.percentile(dist, 90) <= 0.5


def test_region_sloping_to_the_ground_needs_the_footprint_wall_fallback():
    """A noisy dome labelled building (e.g. a misclassified tree) reaches the ground all round: the
    footprint walls meant for missing facades are not proposed there, nothing closes without walls, and
    the fallback with a wall on every footprint edge gives a closed model."""
    rng = np.random.default_rng(0)
    dome = lambda x, y: np.where(np.hypot(x, y) < 8, 6 * np.cos(np.hypot(x, y) / 16 * np.pi), 0.0)  # noqa: E731
    verts, faces = _grid(61, 0.5, dome)
    verts[:, 2] += np.where(verts[:, 2] > 0, rng.normal(0, 0.4, len(verts)), 0.0)
    labels = np.where(verts[faces, 2].max(axis=1) > 0.3, BUILDING, GROUND).astype(np.int8)
    params = TargetParams()
    regions, _ = building_regions(verts, faces, labels, params)
    pts, nrm = sample_region(verts, faces, regions[0], params.sample_spacing_m)
    planes = detect_planes(pts, nrm, params)
    args = (pts, planes.normal, planes.offset, 0.0, max(params.alpha_m, 2 * params.sample_spacing_m), params)
    assert len(footprint_walls(*args)[1]) == 0
    assert len(footprint_walls(*args, every_edge=True)[1]) >= 4
    table, reports = reconstruct_buildings(verts, faces, labels, params)
    assert reports[0]["status"] == "ok" and reports[0]["n_footprint_walls"] >= 4
    assert model_edges_closed(_as_polygons(table))


def test_unwelded_mesh_gives_the_same_regions():
    """A mesh split at texture seams (here: every triangle with its own vertices) stays connected."""
    site = building_scene("box", seed=2)
    labels = fold_sum_labels(site.labels)
    welded, _ = building_regions(site.vertices, site.faces, labels, PARAMS)
    soup_v = site.vertices[site.faces].reshape(-1, 3)
    soup_f = np.arange(len(soup_v)).reshape(-1, 3)
    soup, _ = building_regions(soup_v, soup_f, labels, PARAMS)
    assert len(welded) == len(soup) == 1 and np.array_equal(np.sort(welded[0]), np.sort(soup[0]))
    table, reports = reconstruct_buildings(soup_v, soup_f, labels, PARAMS)
    assert reports[0]["status"] == "ok" and len(table) == 6


def _region_samples(site, params=PARAMS):
    labels = fold_sum_labels(site.labels)
    regions, _ = building_regions(site.vertices, site.faces, labels, params)
    base = region_base_heights(site.vertices, site.faces, labels, regions)
    pts, nrm = sample_region(site.vertices, site.faces, regions[0], params.sample_spacing_m, seed=0)
    return pts, nrm, float(base[0])


def test_poor_polyfit_model_is_never_kept_when_a_fallback_is_closer():
    """A closed Polyfit model 8 m above the region is poor. The gable hall's flat-roofed 2.5D prism lies
    1.1 m (p90) from the samples, beyond fallback_max_distance_m too, so the region's plane segments
    (closest) replace the poor model, and the reason gives both distances."""
    site = building_scene("hall", seed=1, roof="gable")
    pts, nrm, base = _region_samples(site, TargetParams())
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    cube = [p * (hi - lo) + lo + [0.0, 0.0, 8.0] for p in _cube_polygons()]
    report = {"status": "ok", "reason": ""}
    polys, norms, fit = choose_model(pts, nrm, base, cube, [np.zeros(3)] * 6, report, TargetParams())
    assert fit["model"] == "segments" and polys is not cube
    assert fit["model_reason"].startswith("poor Polyfit model: p90 distance")
    assert "2.5D: p90 distance 1.1" in fit["model_reason"]
    assert fit["model_distance_m"] <= TargetParams().fallback_max_distance_m
    # with a looser limit the prism is good enough: the closed 2.5D model replaces the poor Polyfit one
    loose = TargetParams(fallback_max_distance_m=1.5)
    _, _, fit = choose_model(pts, nrm, base, cube, [np.zeros(3)] * 6, report, loose)
    assert fit["model"] == "2.5d" and fit["model_reason"].startswith("poor Polyfit model")


def test_poor_polyfit_model_kept_only_when_closest_and_the_reason_says_so(monkeypatch):
    """When every fallback is farther than the poor Polyfit model, the model stays and its reason says it
    was kept and why; the building table carries that reason, never a bare "poor" on a Polyfit row."""
    site = building_scene("hall", seed=1, roof="gable")
    pts, nrm, base = _region_samples(site, TargetParams())
    good, _, rep = reconstruct_building(pts, nrm, base, TargetParams())
    assert rep["status"] == "ok"
    strict = TargetParams(fallback_max_distance_m=1e-3)
    monkeypatch.setattr(fallback, "segment_model", lambda *a, **k: ([], []))
    monkeypatch.setattr(polyfit_model, "segment_model", lambda *a, **k: ([], []))
    polys, _, fit = choose_model(pts, nrm, base, good, [np.zeros(3)] * len(good), rep, strict)
    assert fit["model"] == "polyfit" and polys is good
    assert "kept: no fallback is closer" in fit["model_reason"] and "no plane segments" in fit["model_reason"]


def test_milp_time_limit_falls_back_to_the_2d5_model_the_same_way_every_run(monkeypatch):
    """A solve stopped by the safety time limit has a machine-dependent incumbent (here: HiGHS's optimum
    reported as stopped by time): it is discarded, and the building gets its 2.5D model with the reason,
    identically on every run."""
    real = selection.milp

    def timed_out(*args, **kwargs):
        res = real(*args, **kwargs)
        res.status, res.message = 1, "Time limit reached. (HiGHS Status 13: model_status is Time limit reached)"
        return res

    monkeypatch.setattr(selection, "milp", timed_out)
    site = building_scene("box", seed=2)
    params = TargetParams(sample_spacing_m=0.7)
    runs = [reconstruct_buildings(site.vertices, site.faces, fold_sum_labels(site.labels), params) for _ in range(2)]
    for table, reports in runs:
        rep = reports[0]
        assert rep["milp_status"] == "time limit" and rep["status"] == "failed"
        assert rep["model"] == "2.5d" and "time limit" in rep["model_reason"]
        assert buildings_line(building_summary(table)).startswith("1 building: 1 fallback 2.5D (MILP time limit)")
    pd.testing.assert_frame_equal(runs[0][0], runs[1][0])


def test_repeated_runs_give_the_same_models():
    """Seeded samples and RANSAC, and a node-limited branch and bound: the same site gives the same
    building table twice, also when the node limit stops the search."""
    site = building_scene("L", seed=0)
    labels = fold_sum_labels(site.labels)
    for params in (PARAMS, TargetParams(sample_spacing_m=0.7, milp_node_limit=1)):
        (t1, r1), (t2, r2) = (reconstruct_buildings(site.vertices, site.faces, labels, params) for _ in range(2))
        pd.testing.assert_frame_equal(t1, t2)
        assert [r["milp_status"] for r in r1] == [r["milp_status"] for r in r2]
        assert r1[0]["milp_status"] in ("optimal", "node limit") and r1[0]["milp_nodes"] <= max(params.milp_node_limit, 1)


def _roof_and_wall(rng, n=3000):
    """A flat roof at z = 6 (20 x 10 m), a wall x = 0 below it and 10 % scatter -> points (N, 3), normals (N, 3)."""
    roof = np.c_[rng.uniform(0, 20, n), rng.uniform(0, 10, n), 6 + rng.normal(0, 0.03, n)]
    wall = np.c_[rng.normal(0, 0.03, n // 2), rng.uniform(0, 10, n // 2), rng.uniform(0, 6, n // 2)]
    scatter = rng.uniform((0, 0, 0), (20, 10, 6), (n // 3, 3))
    normals = np.vstack([np.tile((0, 0, 1.0), (n, 1)), np.tile((1.0, 0, 0), (n // 2, 1)),
                         rng.normal(size=(n // 3, 3))])
    return np.vstack([roof, wall, scatter]), normals / np.linalg.norm(normals, axis=1, keepdims=True)


def test_ransac_finds_the_roof_and_the_wall_and_one_seed_gives_one_answer():
    """Iterated RANSAC finds the roof (most inliers) first, then the wall; the same seed gives the same
    planes bit for bit whatever ran before (open3d's threaded segment_plane did not), another seed the
    same planes to within the noise; collinear points give no plane."""
    rng = np.random.default_rng(3)
    pts, nrm = _roof_and_wall(rng)
    params = TargetParams()
    first = detect_planes(pts, nrm, params, seed=5)
    assert len(first) >= 2
    assert abs(first.normal[0, 2]) > 0.999 and abs(abs(first.offset[0]) - 6.0) < 0.05
    assert abs(first.normal[1, 0]) > 0.999 and abs(first.offset[1]) < 0.05
    assert len(first.support[0]) >= 0.95 * 3000 and len(first.support[1]) >= 0.95 * 1500
    detect_planes(*_roof_and_wall(np.random.default_rng(4)), params, seed=5)
    again = detect_planes(pts, nrm, params, seed=5)
    assert np.array_equal(first.normal, again.normal) and np.array_equal(first.offset, again.offset)
    assert all(np.array_equal(a, b) for a, b in zip(first.support, again.support))
    other = detect_planes(pts, nrm, params, seed=6)
    assert np.allclose(np.abs(other.normal[:2]), np.abs(first.normal[:2]), atol=1e-3)
    line = np.c_[np.linspace(0, 10, 200), np.zeros(200), np.zeros(200)]
    assert len(detect_planes(line, np.tile((0, 0, 1.0), (200, 1)), params)) == 0


def test_milp_outcome_names():
    assert milp_outcome(0, "Optimization terminated successfully.") == "optimal"
    assert milp_outcome(1, "Time limit reached. (HiGHS Status 13: ...)") == "time limit"
    assert milp_outcome(4, "The HiGHS status code was not recognized. (HiGHS Status 16: Solution limit reached)") \
        == "node limit"
    assert milp_outcome(2, "The problem is infeasible.") == "status 2: The problem is infeasible."


@pytest.mark.parametrize("style, n_buildings", [("harbour", 3), ("courtyard", 8)])
def test_every_building_of_the_site_gets_a_close_polyfit_model(style, n_buildings):
    """Seed-7 120 m sites whose MILP had no closed surface for one building ("HiGHS: empty", 2.5D fallback):
    - harbour: a mono-pitch shed 40 m from the frame origin, its 10 deg roof plane passing z = base
      there; the ground-duplicate test now reads a plane's height at its support, so the roof stays;
    - courtyard: a 56 m^2 gable house turned 37 deg with a crown over one corner; its walls meet 1 m
      beyond the samples' box, so the closing cell is tried again in a wider box."""
    site = generate_site(7, SynthParams(style=style, size_m=120.0))
    table, reports = reconstruct_buildings(site.vertices, site.faces, fold_sum_labels(site.labels), TargetParams())
    assert len(reports) == len(site.buildings) == n_buildings
    assert [r["model"] for r in reports] == ["polyfit"] * n_buildings, [r["model_reason"] for r in reports]
    assert max(r["model_distance_m"] for r in reports) <= 0.1
    if style == "courtyard":
        # the houses' box margin is 1 m; the one under the crown needed the wide box (4 x)
        houses = [r["box_margin_m"] for r in reports if r["footprint_m2"] < 100.0]
        assert len(houses) == 7 and sorted(houses) == [1.0] * 6 + [4.0]
