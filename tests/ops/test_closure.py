"""No building left behind (Polyfit fallback) and coverage closure on hard scenes (issue 14)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import open3d as o3d
import pandas as pd
import pytest
import shapely

import semplan_ops.targets.polyfit.model as polyfit_model
from hard_scenes import courtyard_scene, draped_scene, flat
from semplan_ops.core.errors import InputError
from semplan_ops.core.params import PlanParams
from semplan_ops.safety.shell import ShellCollider, adjust_viewpoints, build_dsm_shell
from semplan_ops.safety.skyview import raise_low_views
from semplan_ops.targets.decomposition import photo_targets
from semplan_ops.targets.outlines import _empty_table
from semplan_ops.targets.polyfit import building_summary, buildings_line, model_edges_closed, reconstruct_buildings
from semplan_ops.core.labels import BUILDING, VEGETATION
from semplan_ops.viewpoints.camera import footprint_m, pitch_yaw_from_direction
from semplan_ops.evaluation.evaluate import evaluate_views
from semplan_ops.evaluation.completeness import closure_lines
from semplan_ops.viewpoints.closure import OPEN_REASONS, candidate_views, close_coverage, mesh_class_samples
from semplan_ops.viewpoints.reconstructability import MeshRaycaster, reconstructability, visibility
from semplan_ops.viewpoints.strips import class_viewpoints, merge_viewpoints

P = PlanParams()


def _empty_milp(cand, *args, **kwargs):
    return np.zeros(len(cand.face_plane), bool), {"milp_vars": 0, "milp_constraints": 0, "milp_status": "empty",
                                                  "objective": 0.0}


def _heights(bp: pd.DataFrame) -> dict:
    out = {}
    for b, g in bp.groupby("building_id"):
        z = np.concatenate([np.asarray(np.stack(v))[:, 2] for v in g["vertices"]])
        out[int(b)] = (float(z.min()), float(z.max()))
    return out


def _plan(v, f, lab, bp):
    """Building targets -> strips -> safety shell -> sky view: the final views before closure."""
    tg = photo_targets(bp, _empty_table(), P.targets)
    rc = MeshRaycaster(v, f)
    views, _ = merge_viewpoints({"building": class_viewpoints(tg, "building", P.viewpoints, P.camera)}, tg, rc,
                                P.viewpoints, P.camera)
    col = ShellCollider(build_dsm_shell(v, f, P.safety.cell_size_m))
    safe = adjust_viewpoints(views, col, P.safety)
    kept = safe[safe["safety_status"] != "dropped"].reset_index(drop=True)
    heights = _heights(bp)
    hb = pd.DataFrame({"building_id": list(heights), "base_z": [a for a, _ in heights.values()],
                       "top_z": [b for _, b in heights.values()]})
    return tg, rc, col, safe, raise_low_views(kept, hb, rc, col, P.skyview, P.safety), heights


@pytest.fixture(scope="module")
def courtyard():
    v, f, lab = courtyard_scene(seed=3)
    bp, reports = reconstruct_buildings(v, f, lab, P.targets)
    return (v, f, lab, bp, reports, *_plan(v, f, lab, bp))


def test_empty_milp_gets_a_closed_2d5_fallback_and_views(courtyard, monkeypatch):
    v, f, lab = courtyard[:3]
    monkeypatch.setattr(polyfit_model, "select_faces", _empty_milp)
    bp, reports = reconstruct_buildings(v, f, lab, P.targets)
    built = [r for r in reports if r["building_id"] >= 0]
    assert len(built) == 2 and {r["model"] for r in built} == {"2.5d"}
    assert all("selected no faces (HiGHS: empty)" in r["model_reason"] for r in built)
    for b, g in bp.groupby("building_id"):
        assert model_edges_closed([np.asarray(np.stack(p)) for p in g["vertices"]])
    summary = building_summary(bp)
    # the courtyard block keeps its yard: footprint 40^2 - 20^2 m^2, height 15 m
    block = min(summary, key=lambda s: s["x"])
    assert block["footprint_m2"] == pytest.approx(1200.0, rel=0.05) and block["height_m"] == pytest.approx(15.0, abs=0.3)
    house = max(summary, key=lambda s: s["x"])
    assert house["footprint_m2"] == pytest.approx(66.0, rel=0.15)
    line = buildings_line(summary, (1000.0, 2000.0, 0.0))
    assert line.startswith("2 buildings: 2 fallback 2.5D (MILP empty) at 99")
    tg = photo_targets(bp, _empty_table(), P.targets)
    views = class_viewpoints(tg, "building", P.viewpoints, P.camera)
    assert set(views["building_id"]) == set(bp["building_id"])
    # facades of the yard get views (the yard's walls face inwards)
    yard = (np.abs(views["target_x"] + 10) <= 10.5) & (np.abs(views["target_y"]) <= 10.5)
    assert yard.sum() > 10


def test_polyfit_models_the_courtyard_site(courtyard):
    reports = courtyard[4]
    assert [r["model"] for r in reports if r["building_id"] >= 0] == ["polyfit", "polyfit"]
    assert all(r["model_distance_m"] < P.targets.fallback_max_distance_m for r in reports if r["building_id"] >= 0)


def test_closure_adds_safe_views_and_closes_the_yard_above_target(courtyard):
    v, f, lab, bp, reports, tg, rc, col, safe, final_in, heights = courtyard
    # the shell drops the yard's corner views and moves a quarter of its wall views
    yard = (np.abs(safe["target_x"] + 10) <= 11) & (np.abs(safe["target_y"]) <= 11)
    status = safe.loc[yard, "safety_status"].value_counts()
    assert status.get("dropped", 0) >= 8 and status.get("moved", 0) >= 8
    block = max(heights, key=lambda b: heights[b][1])     # 15 m eaves; the house's ridge is 8.5 m
    house = min(heights, key=lambda b: heights[b][1])
    params = replace(P.closure, building_target=0.995)
    final, patches, s = close_coverage(final_in, tg, rc, col, heights, params, P.viewpoints, P.camera, P.safety,
                                       P.skyview)
    assert s["building_coverage_before"][block] < 0.995 <= s["building_coverage_after"][block]
    added = final[final["closure_patch"] >= 0]
    assert len(added) == sum(s["views_added"].values()) > 0
    assert list(final.columns) == [*final_in.columns, "closure_patch"]
    in_yard = (np.abs(patches["x"] + 10) <= 10.5) & (np.abs(patches["y"]) <= 10.5)
    assert (patches.loc[in_yard, "status"] == "closed").sum() >= 3
    assert ((np.abs(added["x"] + 10) < 10) & (np.abs(added["y"]) < 10)).sum() >= 2
    assert final["view_id"].is_unique and (added["view_id"] > final_in["view_id"].max()).all()
    assert final["view_id"].iloc[:len(final_in)].tolist() == final_in["view_id"].tolist()
    assert (added["strip_id"] == -1).all() and (added["class"] == "building").all()
    # safe when made: the safety step would leave every added view where it is
    again = adjust_viewpoints(added, col, P.safety)
    assert (again["safety_status"] == "unchanged").all()
    assert added["pitch_deg"].between(P.camera.gimbal_pitch_min_deg, P.camera.gimbal_pitch_max_deg).all()
    # the house's west wall faces the block across 8 m: no pose 5 m clear of both is possible
    stuck = patches[(patches["status"] == "open") & (patches["building_id"] == house)]
    assert len(stuck) and set(stuck["reason"]) <= set(OPEN_REASONS)
    assert (stuck["x"] < 19).all()
    lines = closure_lines(s, patches, (1000.0, 0.0, 0.0))
    assert any(line.startswith("open patch") and f"building {house}" in line and " at 101" in line for line in lines)


def test_closure_without_holes_adds_nothing(courtyard):
    tg, rc, col, safe, final_in, heights = courtyard[5:]
    params = replace(P.closure, building_target=0.0, ground_target=0.0)
    final, patches, s = close_coverage(final_in, tg, rc, col, heights, params, P.viewpoints, P.camera, P.safety,
                                       P.skyview)
    assert len(final) == len(final_in) and not len(patches) and s["views_added"] == {} and s["n_samples"] == 0
    with pytest.raises(InputError, match="missing columns"):
        close_coverage(final_in.drop(columns=["yaw_deg"]), tg, rc, col, heights)


def test_low_facade_views_are_made_where_the_shell_holds_them(courtyard):
    v, f, lab, bp, reports, tg, rc, col = courtyard[:8]
    plain = class_viewpoints(tg, "building", P.viewpoints, P.camera)
    held = class_viewpoints(tg, "building", P.viewpoints, P.camera, P.safety)
    raised = held["z"].to_numpy() != plain["z"].to_numpy()
    assert held.attrs["raised_low_views"] == raised.sum() > 10
    floor = min(h[0] for h in _heights(bp).values()) + P.safety.d_safe + P.safety.cell_size_m
    assert (held.loc[raised, "z"] >= floor - 1e-6).all()
    # same distance to the same sample, now looking down at it
    d = lambda t: np.linalg.norm(t[["x", "y", "z"]].to_numpy() - t[["target_x", "target_y", "target_z"]].to_numpy(), axis=1)  # noqa: E731
    assert d(held)[raised] == pytest.approx(d(plain)[raised])
    assert (held.loc[raised, "pitch_deg"] < plain.loc[raised, "pitch_deg"]).all()
    moved = {name: (adjust_viewpoints(t, col, P.safety)["safety_status"] != "unchanged").sum()
             for name, t in (("plain", plain), ("held", held))}
    assert moved["held"] < 0.75 * moved["plain"]


def _canyon(gap_m: float):
    """Two 15 m blocks (50 x 14 m) either side of a street gap_m wide along x; (vertices, faces, collider)."""
    north = (lambda x, y: (np.abs(x) <= 25) & (y >= gap_m / 2) & (y <= gap_m / 2 + 14), flat(15.0))
    south = (lambda x, y: (np.abs(x) <= 25) & (y <= -gap_m / 2) & (y >= -gap_m / 2 - 14), flat(15.0))
    v, f, _ = draped_scene(80.0, [north, south])
    return v, f, ShellCollider(build_dsm_shell(v, f, P.safety.cell_size_m))


def test_canyon_foot_is_seen_from_over_the_eaves_clear_of_the_mesh():
    # an 8 m street between 15 m facades: no pose in the street is d_safe from both walls
    v, f, col = _canyon(8.0)
    centre, normal = np.array([[0.0, -4.0, 2.0]]), np.array([[0.0, 1.0, 0.0]])
    d = np.array([P.viewpoints.class_distance("building")])
    paper_like = replace(P.closure, tilt_steps_deg=(-15.0, 0.0, 15.0, 30.0, 45.0), reach_factor=1.0)
    pos, _, _, reach = candidate_views(centre, normal, d, col, paper_like, P.camera, P.safety)
    assert len(pos) == 0 and OPEN_REASONS[reach[0]] == "no safe pose"
    pos, owner, factor, reach = candidate_views(centre, normal, d, col, P.closure, P.camera, P.safety)
    assert len(pos) >= 5 and (owner == 0).all() and reach[0] == 2
    # every candidate stands over the eaves, d_safe clear of the mesh itself, and a route leg reaches it
    assert (pos[:, 2] >= 15.0 + P.safety.d_safe - 1e-6).all()
    clear = MeshRaycaster(v, f).scene.compute_distance(o3d.core.Tensor(pos.astype(np.float32))).numpy()
    assert clear.min() >= P.safety.d_safe
    assert not col.segments_blocked(pos, pos, P.safety.d_safe).any()
    assert (factor <= P.closure.reach_factor + 1e-9).all()
    # ... and looks down into the street at the facade foot (in the gimbal range, over the 8 m street)
    pitch, _ = pitch_yaw_from_direction(centre - pos)
    assert (pitch >= P.camera.gimbal_pitch_min_deg).all() and (pitch < -30.0).all()
    assert (np.abs(pos[:, 1]) <= 4.0 + 1e-6).sum() >= 1


def _wall_target(y: float, x0: float = -10.0, x1: float = 10.0, top: float = 15.0) -> pd.DataFrame:
    """photo_targets table of one building facade: x0..x1 at y, ground to `top`, facing +y."""
    g = shapely.Polygon([(x0, y, 0.0), (x1, y, 0.0), (x1, y, top), (x0, y, top)])
    return pd.DataFrame({"target_id": [0], "kind": ["surface"], "class": ["building"], "geometry": [shapely.to_wkb(g)],
                         "nx": [0.0], "ny": [1.0], "nz": [0.0], "area_m2": [(x1 - x0) * top], "length_m": [np.nan],
                         "building_id": [0], "source_id": [0]})


def _no_views() -> pd.DataFrame:
    ints = ("view_id", "building_id", "strip_id")
    return pd.DataFrame({c: pd.Series(dtype=object if c == "class" else ("int64" if c in ints else "float64"))
                         for c in ("view_id", "x", "y", "z", "pitch_deg", "yaw_deg", "class", "building_id",
                                   "target_x", "target_y", "target_z", "strip_id")})


def test_an_unseen_canyon_facade_is_closed_from_over_the_eaves():
    v, f, col = _canyon(8.0)
    rc = MeshRaycaster(v, f)
    final, patches, s = close_coverage(_no_views(), _wall_target(-4.0), rc, col, {0: (0.0, 15.0)}, P.closure,
                                       P.viewpoints, P.camera, P.safety, P.skyview)
    assert s["building_coverage_before"][0] == 0.0
    assert s["building_coverage_after"][0] >= P.closure.building_target
    added = final[final["closure_patch"] >= 0]
    assert len(added) == s["views_added"]["building"] > 0
    pos = added[["x", "y", "z"]].to_numpy(np.float64)
    clear = rc.scene.compute_distance(o3d.core.Tensor(pos.astype(np.float32))).numpy()
    assert clear.min() >= P.safety.d_safe and (pos[:, 2] >= 15.0 + P.safety.d_safe - 1e-6).all()
    assert (adjust_viewpoints(added, col, P.safety)["safety_status"] == "unchanged").all()
    assert not col.segments_blocked(pos, pos, P.safety.d_safe).any()


def test_a_canyon_foot_the_gimbal_cannot_reach_stays_open_and_is_named():
    # a gimbal that looks at most 30 deg down cannot see the street's facade foot from over the eaves
    v, f, col = _canyon(8.0)
    camera = replace(P.camera, gimbal_pitch_min_deg=-30.0)
    final, patches, s = close_coverage(_no_views(), _wall_target(-4.0), MeshRaycaster(v, f), col, {0: (0.0, 15.0)},
                                       P.closure, P.viewpoints, camera, P.safety, P.skyview)
    foot = patches[patches["z"] < 5.0]
    assert len(foot) and (foot["status"] == "open").all()
    assert set(foot["reason"]) <= {"no safe pose", "no sight line"}
    assert s["building_coverage_after"][0] < P.closure.building_target and s["groups_under_target"] == ["building 0"]
    lines = closure_lines(s, patches, (500.0, 0.0, 0.0))
    assert any(line.startswith("open patch") and "(building 0" in line and " at 49" in line for line in lines)


def _roof_target(half_x: float, half_y: float, top: float) -> pd.DataFrame:
    """photo_targets table of one flat roof |x| <= half_x, |y| <= half_y at z = top, facing up."""
    g = shapely.Polygon([(-half_x, -half_y, top), (half_x, -half_y, top), (half_x, half_y, top), (-half_x, half_y, top)])
    return pd.DataFrame({"target_id": [0], "kind": ["surface"], "class": ["building"], "geometry": [shapely.to_wkb(g)],
                         "nx": [0.0], "ny": [0.0], "nz": [1.0], "area_m2": [4 * half_x * half_y], "length_m": [np.nan],
                         "building_id": [0], "source_id": [0]})


def _face_walls_out(v: np.ndarray, f: np.ndarray) -> None:
    """The draped walls of a scene centred on (0, 0) are wound inwards: face them out (in place), as a
    photographed facade is."""
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    inward = (np.abs(n[:, 2]) < 1e-9) & (np.einsum("ij,ij->i", n[:, :2], v[f].mean(axis=1)[:, :2]) < 0)
    f[inward] = f[inward][:, ::-1]


def test_closure_closes_the_building_faces_the_evaluator_scores_not_only_the_targets():
    # the model has the roof only (a model that misses the walls): closing the targets leaves the walls
    # of the mesh unseen, which is where the report measures building coverage
    block = (lambda x, y: (np.abs(x) <= 10) & (np.abs(y) <= 6), flat(10.0))
    v, f, lab = draped_scene(60.0, [block])
    _face_walls_out(v, f)
    col = ShellCollider(build_dsm_shell(v, f, P.safety.cell_size_m))
    rc = MeshRaycaster(v, f)
    roof = _roof_target(10.0, 6.0, 10.0)
    mesh = mesh_class_samples(v, f, lab, P.report.samples_per_m2)
    params = replace(P.closure, mesh_building_target=0.9)
    only_targets, _, s0 = close_coverage(_no_views(), roof, rc, col, {0: (0.0, 10.0)}, params, P.viewpoints,
                                         P.camera, P.safety, P.skyview)
    final, patches, s = close_coverage(_no_views(), roof, rc, col, {0: (0.0, 10.0)}, params, P.viewpoints,
                                       P.camera, P.safety, P.skyview, mesh)
    assert s0["mesh_coverage_after"] == {} and s["mesh_coverage_before"] == {"building": 0.0}
    assert s["mesh_coverage_after"]["building"] >= 0.9 and s["building_coverage_after"][0] >= params.building_target
    assert len(final) > len(only_targets) and s["n_mesh_samples"] == len(mesh["points"])
    assert set(s["building_coverage_after"]) == {0} and (patches["building_id"] == 0).all()
    # the closure's figure is the evaluator's: same samples, same classes, same H
    scored = evaluate_views(v, f, lab, final, P.viewpoints, P.camera, P.report, raycaster=rc)
    assert scored["coverage_by_class"]["building"] == pytest.approx(s["mesh_coverage_after"]["building"], abs=1e-12)
    walls = final[(final["closure_patch"] >= 0) & (final["pitch_deg"] > -60.0)]
    assert len(walls) >= 4
    assert any("mesh faces" in line for line in closure_lines(s, patches))


def _tree_on_a_lawn():
    """A 100 m lawn with one tree clump: a dome canopy of radius 8 m, 3 m eaves draped to the ground (the
    crown sides a nadir flight barely sees) and a 10 m top, labelled vegetation; walls facing out.
    Returns (vertices, faces, labels, collider, raycaster)."""
    r = 8.0
    crown = (lambda x, y: np.hypot(x, y) <= r,
             lambda x, y: 3.0 + 7.0 * np.sqrt(np.clip(1.0 - (np.hypot(x, y) / r) ** 2, 0.0, 1.0)))
    v, f, lab = draped_scene(100.0, [crown])
    lab = np.where(lab == BUILDING, VEGETATION, lab)
    _face_walls_out(v, f)
    return v, f, lab, ShellCollider(build_dsm_shell(v, f, P.safety.cell_size_m)), MeshRaycaster(v, f)


def _nadir_sweep(half_m: float, altitude_m: float, forward: float, side: float) -> pd.DataFrame:
    """A nadir lawnmower over |x|, |y| <= half_m at altitude_m: the views of a terrain sweep (ground class)."""
    fw, fh = footprint_m(altitude_m, P.camera)
    xs = np.arange(-half_m, half_m + 1e-9, (1.0 - side) * float(fw))
    ys = np.arange(-half_m, half_m + 1e-9, (1.0 - forward) * float(fh))
    X, Y = (a.ravel() for a in np.meshgrid(xs, ys, indexing="ij"))
    n = len(X)
    return pd.DataFrame({"view_id": np.arange(n), "x": X, "y": Y, "z": np.full(n, altitude_m),
                         "pitch_deg": np.full(n, -90.0), "yaw_deg": np.zeros(n),
                         "class": np.full(n, "ground", dtype=object), "building_id": np.full(n, -1),
                         "target_x": X, "target_y": Y, "target_z": np.zeros(n), "strip_id": np.zeros(n, np.int64)})


def test_closure_sees_the_crown_sides_of_a_lone_tree_that_the_nadir_sweep_misses():
    v, f, lab, col, rc = _tree_on_a_lawn()
    nadir = _nadir_sweep(50.0, P.viewpoints.class_distance("ground"), P.viewpoints.vegetation_sweep_forward_overlap,
                         P.viewpoints.side_overlap)
    mesh = mesh_class_samples(v, f, lab, P.report.samples_per_m2, ("vegetation",))
    sides = np.abs(mesh["normals"][:, 2]) < 0.3
    assert set(mesh["cls"]) == {"vegetation"} and sides.mean() > 0.3
    no_targets = _wall_target(0.0).iloc[:0]
    # the old closure scores vegetation on the nadir targets only: without the mesh group it adds nothing
    old, _, s0 = close_coverage(nadir, no_targets, rc, col, {}, P.closure, P.viewpoints, P.camera, P.safety,
                                P.skyview)
    assert len(old) == len(nadir) and s0["mesh_coverage_after"] == {}
    before = evaluate_views(v, f, lab, nadir, P.viewpoints, P.camera, P.report, raycaster=rc)
    assert before["coverage_by_class"]["vegetation"] < P.closure.mesh_vegetation_target
    final, patches, s = close_coverage(nadir, no_targets, rc, col, {}, P.closure, P.viewpoints, P.camera, P.safety,
                                       P.skyview, mesh)
    assert s["mesh_coverage_before"]["vegetation"] == pytest.approx(before["coverage_by_class"]["vegetation"],
                                                                   abs=1e-12)
    assert s["mesh_coverage_after"]["vegetation"] >= P.closure.mesh_vegetation_target
    added = final[final["closure_patch"] >= 0]
    assert len(added) == s["views_added"]["vegetation"] > 0 and (added["class"] == "vegetation").all()
    # the evaluator agrees (same samples, same H) and the crown sides are what was closed
    after = evaluate_views(v, f, lab, final, P.viewpoints, P.camera, P.report, raycaster=rc)
    assert after["coverage_by_class"]["vegetation"] == pytest.approx(s["mesh_coverage_after"]["vegetation"], abs=1e-12)
    h_of = lambda views: reconstructability(  # noqa: E731
        mesh["points"][sides], mesh["normals"][sides], views[["x", "y", "z"]].to_numpy(np.float64),
        visibility(mesh["points"][sides], mesh["normals"][sides], views[["x", "y", "z"]].to_numpy(np.float64),
                   views["pitch_deg"].to_numpy(np.float64), views["yaw_deg"].to_numpy(np.float64), rc, P.camera,
                   P.viewpoints.d_max_factor * P.viewpoints.class_distance("vegetation"), P.viewpoints.ray_offset_m),
        P.viewpoints.d_max_factor * P.viewpoints.class_distance("vegetation"))
    assert np.mean(h_of(nadir) >= P.viewpoints.h_threshold) < 0.5
    assert np.mean(h_of(final) >= P.viewpoints.h_threshold) >= 0.9
    # oblique views from around the clump, safe and reachable like every closure view
    assert (added["pitch_deg"] > -75.0).all()
    azimuth = np.degrees(np.arctan2(added["y"], added["x"]))
    assert len(np.unique(np.floor(azimuth / 90.0))) >= 3
    assert (adjust_viewpoints(added, col, P.safety)["safety_status"] == "unchanged").all()
    pos = added[["x", "y", "z"]].to_numpy(np.float64)
    assert rc.scene.compute_distance(o3d.core.Tensor(pos.astype(np.float32))).numpy().min() >= P.safety.d_safe
    assert not col.segments_blocked(pos, pos, P.safety.d_safe).any()
    assert any("vegetation (mesh faces" in line and "views" in line for line in closure_lines(s, patches))


def test_prune_after_closure_drops_redundant_strips_and_keeps_the_mesh_coverage():
    import trimesh

    from semplan_ops.evaluation.samples import surface_samples
    from semplan_ops.viewpoints.closure import prune_after_closure
    from test_viewpoints import CAM, box_site

    targets, _ = box_site()
    box = trimesh.creation.box(extents=(20.0, 15.0, 10.0))
    box.apply_translation((10.0, 7.5, 5.0))
    rc = MeshRaycaster(np.asarray(box.vertices), np.asarray(box.faces))
    params = PlanParams().viewpoints
    single = class_viewpoints(targets, "building", params, CAM)
    twin = single.copy()  # the same strips again, 0.2 m aside: most samples far above H_T
    twin["x"] += 0.2
    twin["strip_id"] += single["strip_id"].max() + 1
    closed = single.iloc[:2].copy()  # two views as the closure adds them: stops, no strip
    closed["strip_id"] = -1
    views = pd.concat([single, twin, closed], ignore_index=True)
    out = prune_after_closure(views, box.vertices, box.faces, rc, params, CAM, 1.0)

    pts, nrm, _ = surface_samples(box.vertices, box.faces, 1.0)
    d_max = params.d_max_factor * params.distance_m

    def h_ok(v):
        vis = visibility(pts, nrm, v[["x", "y", "z"]].to_numpy(), v["pitch_deg"].to_numpy(), v["yaw_deg"].to_numpy(),
                         rc, CAM, d_max, params.ray_offset_m)
        return reconstructability(pts, nrm, v[["x", "y", "z"]].to_numpy(), vis, d_max) >= params.h_threshold

    before, after = h_ok(views), h_ok(out)
    assert len(out) < len(single) and out.attrs["pruned_views"] == len(views) - len(out)
    assert np.all(after[before])  # every sample at H >= H_T keeps it
    assert (out["strip_id"] == -1).sum() == 2  # views off strips are never pruned


def _greedy_reference(vis, n0, pos, pts, nrm, d_max, area, grp, need_ok, cost, h_t, min_gain, refuse):
    """The closure's greedy written straightforwardly: every round recomputes H of the selected views and
    every candidate's deficit decrease from scratch."""
    from semplan_ops.viewpoints.coverage import h_deficit
    from semplan_ops.viewpoints.reconstructability import reconstructability_gain

    selected = np.zeros(vis.shape[1], dtype=bool)
    selected[:n0] = True
    refused, chosen = set(), []
    while True:
        cols = np.flatnonzero(selected)
        h = reconstructability(pts, nrm, pos[cols], vis[:, cols], d_max)
        n_ok = np.bincount(grp[h >= h_t], minlength=len(need_ok))
        need = n_ok < need_ok - 1e-9
        if not need.any():
            return chosen, h
        open_row = (h < h_t) & need[grp]
        best, best_score = -1, -np.inf
        for u in range(n0, vis.shape[1]):
            if selected[u] or u - n0 in refused:
                continue
            rows = np.flatnonzero(vis[:, u].toarray().ravel() & open_row)
            _, dh = reconstructability_gain(u, pts, nrm, pos, vis, selected, d_max, rows=rows)
            g = float(np.sum(area[rows] * (h_deficit(h[rows], h_t) - h_deficit(h[rows] + dh, h_t))))
            if g >= min_gain and g / cost[u - n0] > best_score:
                best, best_score = u, g / cost[u - n0]
        if best < 0:
            n_cand = np.asarray(vis[:, n0:][:, ~selected[n0:]].sum(axis=1)).ravel()
            weight = np.where(open_row & (n_cand >= 2), area * h_deficit(h, h_t), 0.0)
            raw = vis[:, n0:].T @ weight
            ok = (raw >= min_gain) & ~selected[n0:] & ~np.isin(np.arange(len(raw)), list(refused))
            if not ok.any():
                return chosen, h
            best = n0 + int(np.argmax(np.where(ok, raw / cost, -np.inf)))
        if best - n0 in refuse and best - n0 not in refused:
            refused.add(best - n0)
            continue
        selected[best] = True
        chosen.append(best - n0)


def test_closure_greedy_keeps_every_gain_exact_as_views_are_chosen():
    # a few planned views over a 40 x 40 m field and 120 candidates around it, two of the greedy's picks
    # refused (as the sky-view test refuses): the chosen views, in order, are those of the greedy that
    # recomputes every gain each round
    from semplan_ops.viewpoints.closure import _greedy

    rng = np.random.default_rng(7)
    pts = np.c_[rng.uniform(0, 40, (600, 2)), np.zeros(600)]
    nrm = np.tile([0.0, 0.0, 1.0], (600, 1))
    planned = np.c_[rng.uniform(5, 35, (6, 2)), np.full(6, 30.0)]
    cand = np.c_[rng.uniform(-10, 50, (120, 2)), rng.uniform(20, 40, 120)]
    pos = np.vstack([planned, cand])
    aim = np.c_[rng.uniform(0, 40, (len(pos), 2)), np.zeros(len(pos))]
    pitch, yaw = pitch_yaw_from_direction(aim - pos)
    d_max = np.where(pts[:, 0] < 20, 60.0, 90.0)
    vis = visibility(pts, nrm, pos, pitch, yaw, None, P.camera, d_max)
    grp = (pts[:, 1] > 20).astype(np.int64)
    area = rng.uniform(0.5, 1.5, 600)
    need_ok = np.array([0.99, 0.97]) * np.bincount(grp)
    cost = 20.0 + rng.uniform(0, 10, len(cand))
    h_t, min_gain, refuse = P.viewpoints.h_threshold, 0.05, {6, 37}
    h0 = reconstructability(pts, nrm, planned, vis[:, :6], d_max)
    n_ok = np.bincount(grp[h0 >= h_t], minlength=2)
    chosen, h = _greedy(vis, 6, pos, pts, nrm, d_max, h0.copy(), area, grp, n_ok, need_ok, cost, h_t, min_gain,
                        lambda c: c not in refuse)
    ref_chosen, ref_h = _greedy_reference(vis, 6, pos, pts, nrm, d_max, area, grp, need_ok, cost, h_t, min_gain,
                                          refuse)
    assert len(chosen) >= 5 and not refuse & set(chosen.tolist())
    assert chosen.tolist() == ref_chosen
    # H is followed while a sample counts (below h_t, its group short of its target): never overstated
    assert (h <= ref_h + 1e-9).all()
    assert (np.bincount(grp[h >= h_t], minlength=2) >= need_ok).all()
