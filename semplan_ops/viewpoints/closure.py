"""Coverage closure (beyond the paper; issue 14): close the holes the safety steps leave.

The planner is otherwise open-loop: views dropped or pushed away by the safety shell (§3.5.1) and the
sky-view raise (§3.5.2) are never replaced. This stage scores the FINAL, safe views on grid samples of
every class's surface targets (reconstructability H of Smith et al., `reconstructability`) and, as one
more group per class, on the evaluator's area samples of the building- and vegetation-labelled mesh faces
(`mesh_class_samples`, by the planner's own labels: what the report's coverage is measured on; a model
face set back or a wall foot the model cuts off is a hole there only, and so are the crown sides of the
trees, which the vegetation targets -- nadir polygons of the canopy -- leave out), finds the holes
(H < H_T), clusters them into patches, and adds views:

- candidates around each patch's mean normal n, aimed at the patch centre c, along n turned by
  `turn_steps_deg` in azimuth and tilted by `tilt_steps_deg` in elevation (up to 75 deg: from above,
  looking down into a canyon or a narrow yard): at f x d (f in `distance_factors`, d the class distance)
  and at the nearest safe distance up to `reach_factor` x d (`candidate_views`); and halfway between two
  photos of a terrain sweep within reach (`strip_gaps.gap_candidates`), where the drone flies anyway;
- each candidate passes the same tests as the planned views: gimbal pitch range, the safety shell
  (view box of side 2 d_safe, `ShellCollider.boxes_collide`, and clear of the d_safe-grown shell the
  route's legs are tested against, so a leg can reach it: `safe_poses`), the sight line to c
  (`shell.sight_lines_blocked`) and, for low building views, the sky-view ratio (`skyview.sky_view_ratio`);
- the survivors are chosen greedily by the decrease of the paper's deficit sum A_s (exp(H_T - H) - 1)+
  over the hole samples per added cost (one image = `image_cost_m` of flight, plus the distance to the
  nearest planned view; none for a view at a sweep's gap), until every group (each building; each other
  class) meets its target (`ClosureParams`) or no candidate adds anything. H is a sum over view pairs, so a sample no view sees
  gains nothing from one view: then the candidate seeing the most deficit that another candidate also
  sees is taken as a seed (as `strips.select_point_views` does). A crown-side patch gets oblique views
  at the vegetation distance from around its clump (its normal turned and tilted), and one such view
  sees the sides of every crown in its footprint that face it.

Patches that stay open get a reason: "gimbal limit" (no candidate within the gimbal range), "no safe
pose" (all in the gimbal range hit the shell), "no sight line" (all safe ones have the shell between
them and the patch), "sky view" (all low ones see too little sky), "no gain" (safe candidates exist
but add nothing, e.g. the proxy mesh occludes the patch).

All coordinates LOCAL metres.
"""

from __future__ import annotations

import math
import time

import numpy as np
import pandas as pd
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree
import scipy.sparse as sp

from semplan_ops.core.labels import PHOTO_CLASSES
from semplan_ops.core.params import (CameraParams, ClosureParams, SafetyParams, SkyViewParams,
                                     ViewpointParams)
from semplan_ops.core.errors import InputError
from semplan_ops.evaluation.samples import sample_classes, surface_samples
from semplan_ops.safety.shell import ShellCollider, sight_lines_blocked
from semplan_ops.safety.skyview import sky_view_ratio
from semplan_ops.viewpoints.camera import gsd_from_distance, pitch_yaw_from_direction
from semplan_ops.viewpoints.coverage import csr_to_csc, h_deficit, initial_gains, refresh_terms, take_view, target_samples
from semplan_ops.viewpoints.reconstructability import MeshRaycaster, reconstructability, visibility
from semplan_ops.viewpoints.strip_gaps import gap_candidates, strip_gaps
from semplan_ops.viewpoints.strips import prune_redundant_strips

#: Reasons a patch stays open, in test order (the furthest test any candidate passed names the reason).
OPEN_REASONS = ("gimbal limit", "no safe pose", "no sight line", "sky view", "no gain")
#: Columns of the patch table.
PATCH_COLUMNS = ("patch_id", "class", "building_id", "x", "y", "z", "nx", "ny", "nz", "hole_area_m2",
                 "open_area_m2", "views_added", "status", "reason")
#: Patch normals: holes whose normals differ by more than this are never in one patch.
_PATCH_NORMAL_DEG = 30.0
#: A target sample is buried when the point this many DSM cells out along its normal is inside the shell.
_BURIED_OFFSET_CELLS = 2.0
#: Target samples move onto the first proxy surface within this many DSM cells in front of or behind them.
_SNAP_CELLS = 2.0
#: Elevation of candidate directions is kept within [-_MAX_DOWN_DEG, 90] deg (views from below a facade).
_MAX_DOWN_DEG = 30.0


def mesh_class_samples(vertices, faces, face_labels, samples_per_m2: float, classes=("building",)) -> dict:
    """The evaluator's samples of the mesh faces of `classes` (`evaluation.samples.surface_samples` at
    samples_per_m2 = [report] samples_per_m2, classes by `sample_classes` of face_labels): what the report's
    coverage of those classes is measured on. vertices (V, 3) LOCAL m, faces (F, 3), face_labels (F,)
    planner codes. Returns dict points (M, 3), normals (M, 3) unit, cls (M,) object, area_m2 (M,)
    (1 / samples_per_m2 each)."""
    pts, nrm, face = surface_samples(vertices, faces, samples_per_m2)
    cls = sample_classes(face_labels, face)
    keep = np.isin(cls, list(classes))
    return {"points": pts[keep], "normals": nrm[keep], "cls": cls[keep],
            "area_m2": np.full(int(keep.sum()), 1.0 / samples_per_m2)}


def hole_patches(points: np.ndarray, normals: np.ndarray, group: np.ndarray, link_m: float,
                 cell_m: np.ndarray) -> np.ndarray:
    """Cluster hole samples into patches -> (H,) int64 patch id (0..P-1).

    points (H, 3), normals (H, 3) unit, group (H,) int (samples of different groups never share a
    patch); holes within link_m of each other with normals within 30 deg are linked (connected
    components), and each component is cut into cubes of side cell_m (H,) m so a patch stays within
    about one image footprint."""
    n = len(points)
    if n == 0:
        return np.zeros(0, np.int64)
    pairs = cKDTree(points).query_pairs(link_m, output_type="ndarray")
    if len(pairs):
        ok = (group[pairs[:, 0]] == group[pairs[:, 1]]) & \
             (np.einsum("ij,ij->i", normals[pairs[:, 0]], normals[pairs[:, 1]]) >= math.cos(math.radians(_PATCH_NORMAL_DEG)))
        pairs = pairs[ok]
    graph = sp.coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])) if len(pairs) else
                          (np.zeros(0), (np.zeros(0, int), np.zeros(0, int))), shape=(n, n))
    _, comp = connected_components(graph, directed=False)
    cell = np.floor(points / cell_m[:, None]).astype(np.int64)
    _, patch = np.unique(np.column_stack([comp, cell]), axis=0, return_inverse=True)
    return patch.ravel().astype(np.int64)


def _candidate_directions(normal: np.ndarray, params: ClosureParams) -> np.ndarray:
    """Unit directions (C, 3) from a patch centre towards its candidate views: the normal (3,) turned in
    azimuth by turn_steps_deg and tilted in elevation by tilt_steps_deg (elevation kept in [-30, 90] deg)."""
    elev0 = math.asin(max(-1.0, min(1.0, normal[2])))
    az0 = math.atan2(normal[1], normal[0]) if math.hypot(normal[0], normal[1]) > 1e-6 else 0.0
    tilt = np.radians(np.asarray(params.tilt_steps_deg, dtype=np.float64))
    turn = np.radians(np.asarray(params.turn_steps_deg, dtype=np.float64))
    if elev0 > math.radians(80.0):
        # a roof-like patch: tilts go down from the vertical towards every turn direction and the four sides
        turn = np.concatenate([turn, np.radians([90.0, 180.0, 270.0])])
        tilt = -np.abs(tilt)
    el, az = np.meshgrid(elev0 + tilt, az0 + turn, indexing="ij")
    el = np.clip(el.ravel(), -math.radians(_MAX_DOWN_DEG), math.pi / 2)
    az = az.ravel()
    d = np.column_stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    return np.unique(np.round(d, 6), axis=0)


def safe_poses(collider: ShellCollider, positions: np.ndarray, d_safe: float) -> np.ndarray:
    """(N,) bool: may a view stand at positions (N, 3) m? Its view box (side 2 d_safe) is clear of the
    shell (`ShellCollider.boxes_collide`, the safety step's test) and a route can reach it: the point is
    clear of the shell grown by d_safe that the route's legs are tested against (`segments_blocked`)."""
    ok = ~collider.boxes_collide(positions, d_safe)
    ok[ok] = ~collider.segments_blocked(positions[ok], positions[ok], d_safe)
    return ok


def candidate_views(centre: np.ndarray, normal: np.ndarray, distance: np.ndarray, collider: ShellCollider,
                    params: ClosureParams = ClosureParams(), camera: CameraParams = CameraParams(),
                    safety: SafetyParams = SafetyParams()) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Safe candidate view positions around hole patches.

    centre (P, 3) m, unit normal (P, 3) and class distance d (P,) m per patch. Along each direction of
    `_candidate_directions` (in the gimbal range when aimed at the centre) two kinds of pose: at f x d
    for f in params.distance_factors, and the nearest safe one (`safe_poses`) between d_safe and
    params.reach_factor x d (steps of one DSM cell) -- in a canyon or a narrow yard that is the first
    pose over the eaves, looking down into it. Only safe poses are returned.

    Returns positions (C, 3), patch index (C,), distance / d (C,), and per patch the furthest test any of
    its candidates passed (P,): 0 none in the gimbal range, 1 in range but none safe, 2 safe.
    """
    n_patch = len(centre)
    reach = np.zeros(n_patch, dtype=np.int64)
    dirs, owner = [], []
    for p in range(n_patch):
        d = _candidate_directions(normal[p], params)
        dirs.append(d)
        owner.append(np.full(len(d), p, dtype=np.int64))
    if not n_patch:
        return np.zeros((0, 3)), np.zeros(0, np.int64), np.zeros(0), reach
    dirs, owner = np.vstack(dirs), np.concatenate(owner)
    # aimed at the centre the camera looks along -dir: its pitch is minus the direction's elevation
    pitch = -np.degrees(np.arcsin(np.clip(dirs[:, 2], -1.0, 1.0)))
    in_range = (pitch >= camera.gimbal_pitch_min_deg) & (pitch <= camera.gimbal_pitch_max_deg)
    dirs, owner = dirs[in_range], owner[in_range]
    reach[np.unique(owner)] = 1
    d = distance[owner]
    # one row per (direction, distance): the fixed factors, then the search steps
    step = collider.shell.cell_size
    n_search = int(np.ceil(max(params.reach_factor * distance.max() - safety.d_safe, 0.0) / step)) + 1
    t_search = safety.d_safe + step * (0.5 + np.arange(n_search))
    fixed = np.asarray(params.distance_factors, dtype=np.float64)
    t = np.hstack([fixed[None, :] * d[:, None], np.broadcast_to(t_search, (len(d), n_search))])
    valid = (t > safety.d_safe) & (t <= max(params.reach_factor, fixed.max(initial=0.0)) * d[:, None])
    ray, col = np.nonzero(valid)
    ok = np.zeros(t.shape, dtype=bool)
    ok[ray, col] = safe_poses(collider, centre[owner[ray]] + t[ray, col, None] * dirs[ray], safety.d_safe)
    # of the search steps only the nearest safe one is kept, unless a safe fixed factor stands within a step of it
    k = len(fixed)
    first = np.argmax(ok[:, k:], axis=1)
    nearest = np.flatnonzero(ok[:, k:].any(axis=1))
    near_fixed = (ok[nearest, :k] & (np.abs(t[nearest, :k] - t[nearest, k + first[nearest], None]) <= step)).any(axis=1)
    nearest = nearest[~near_fixed]
    keep = np.zeros_like(ok)
    keep[:, :k] = ok[:, :k]
    keep[nearest, k + first[nearest]] = True
    ray, col = np.nonzero(keep)
    reach[np.unique(owner[ray])] = 2
    pos = centre[owner[ray]] + t[ray, col, None] * dirs[ray]
    return pos, owner[ray], t[ray, col] / d[ray], reach


def _empty_patches() -> pd.DataFrame:
    return pd.DataFrame({c: pd.Series(dtype="object" if c in ("class", "status", "reason") else
                                      ("int64" if c in ("patch_id", "building_id", "views_added") else "float64"))
                         for c in PATCH_COLUMNS})


def _coverage(ok: np.ndarray, keys: list, group: np.ndarray) -> dict:
    return {k: float(np.mean(ok[group == g])) if np.any(group == g) else None for g, k in enumerate(keys)}


def close_coverage(views: pd.DataFrame, targets: pd.DataFrame, raycaster: MeshRaycaster, collider: ShellCollider,
                   building_heights: dict, params: ClosureParams = ClosureParams(),
                   viewpoints: ViewpointParams = ViewpointParams(), camera: CameraParams = CameraParams(),
                   safety: SafetyParams = SafetyParams(), skyview: SkyViewParams = SkyViewParams(),
                   mesh_samples: dict | None = None) -> tuple[pd.DataFrame, pd.DataFrame, dict]:
    """Add views that close the coverage holes of the final views (see the module docstring).

    views: final safe views (sky_view_ratios table; dropped rows are ignored); targets: photo_targets
    (classes with a target of 0 are neither scored nor closed);
    raycaster: `MeshRaycaster` of the proxy; collider: `ShellCollider` of the DSM shell;
    building_heights: building_id -> (base_z, top_z) m (for the sky-view test of low building views);
    mesh_samples: `mesh_class_samples` (the evaluator's samples of some classes' faces), one more group per
    class with the target params.mesh_target(class) (None or a target of 0: not scored); a building sample
    takes the building_id of the nearest building target sample, the others -1.

    Returns (final views, patches, summary). final views: the kept input rows (all columns) plus the added
    rows (capture "stop", strip_id -1, kind "surface", safety_status "unchanged", aimed at their patch
    centre) with view_ids after the largest planned one, and a column closure_patch (-1 for planned views).
    patches: PATCH_COLUMNS, one row per hole patch: status "closed" (no hole area of >= min_patch_area_m2
    left) or "open", reason (OPEN_REASONS, "target met" when its group reached its target first, or "").
    Target samples under the shell (2 cells out along their normal) are left out (n_buried_samples); the
    others move along their normal onto the first proxy surface within 2 cells in front of or behind them.
    summary: n_samples, n_buried_samples, views_added {class: n}, coverage_before / coverage_after {class: fraction},
    mesh_coverage_before / mesh_coverage_after {class: fraction}, mesh_targets {class: target} (the mesh
    groups),
    building_coverage_before / building_coverage_after {building_id: fraction}, targets {class: target},
    groups_under_target [names], open_patches n, seconds.
    """
    t0 = time.perf_counter()
    required = ["view_id", "x", "y", "z", "pitch_deg", "yaw_deg", "class", "building_id"]
    missing = [c for c in required if c not in views.columns]
    if missing:
        raise InputError(f"views: missing columns {missing}; expected the final viewpoint table")
    kept = views[views["safety_status"] != "dropped"] if "safety_status" in views.columns else views
    kept = kept.reset_index(drop=True)
    s = target_samples(targets, viewpoints, camera, params.samples_per_m2,
                       [c for c in PHOTO_CLASSES if params.target(c) > 0])
    # target samples under the shell (a model's wall below the terrain on a slope, a roof under a canopy)
    # are no surface of the site: no view can see them, the evaluator's mesh has none
    buried = collider.point_inside(s["points"] + _BURIED_OFFSET_CELLS * collider.shell.cell_size * s["normals"]) \
        if len(s["points"]) else np.zeros(0, bool)
    s = {k: v[~buried] for k, v in s.items()}
    # a model face may lie a little inside the proxy (a pitched roof modelled flat, a wall set back):
    # its samples move onto the proxy surface in front of them, which is what the views see
    if len(s["points"]):
        snap_m = _SNAP_CELLS * collider.shell.cell_size
        hit = raycaster.first_hit_distance(s["points"] + snap_m * s["normals"], -s["normals"])
        snap = hit <= 2.0 * snap_m
        s["points"][snap] += (snap_m - hit[snap])[:, None] * s["normals"][snap]
    on_mesh = np.zeros(len(s["points"]), dtype=bool)
    if mesh_samples is not None:
        use = np.array([params.mesh_target(c) > 0 for c in mesh_samples["cls"]], dtype=bool)
        ms = {k: v[use] for k, v in mesh_samples.items()}
        m = len(ms["points"])
        # building samples take the building of the nearest building target sample, others no building
        mbid = np.full(m, -1, dtype=np.int64)
        is_b, mb = s["cls"] == "building", ms["cls"] == "building"
        if is_b.any() and mb.any():
            mbid[mb] = s["building_id"][is_b][cKDTree(s["points"][is_b]).query(ms["points"][mb])[1]]
        s = {"points": np.vstack([s["points"], ms["points"]]),
             "normals": np.vstack([s["normals"], ms["normals"]]),
             "cls": np.concatenate([s["cls"], ms["cls"].astype(object)]),
             "building_id": np.concatenate([s["building_id"], mbid]),
             "target_id": np.concatenate([s["target_id"], np.full(m, -1, dtype=np.int64)]),
             "area_m2": np.concatenate([s["area_m2"], ms["area_m2"]])}
        on_mesh = np.concatenate([on_mesh, np.ones(m, dtype=bool)])
    pts, nrm, cls, bid = s["points"], s["normals"], s["cls"], s["building_id"]
    h_t = viewpoints.h_threshold
    dist_of = {c: viewpoints.class_distance(c) for c in PHOTO_CLASSES}
    d_max = viewpoints.d_max_factor * np.array([dist_of[c] for c in cls], dtype=np.float64)
    pos0 = kept[["x", "y", "z"]].to_numpy(np.float64)
    vis0 = visibility(pts, nrm, pos0, kept["pitch_deg"].to_numpy(np.float64), kept["yaw_deg"].to_numpy(np.float64),
                      raycaster, camera, d_max if len(pts) else 1.0, viewpoints.ray_offset_m)
    h = reconstructability(pts, nrm, pos0, vis0, d_max, h_cap=h_t) if len(pts) else np.zeros(0)
    # groups: each building, each other class, and each class's mesh samples (key building_id -2)
    gkey = np.where(on_mesh, -2, bid)
    keys = sorted({(c, int(b)) for c, b in zip(cls, gkey)}, key=lambda k: (PHOTO_CLASSES.index(k[0]), k[1]))
    gid = {k: i for i, k in enumerate(keys)}
    group = np.array([gid[(c, int(b))] for c, b in zip(cls, gkey)], dtype=np.int64)
    target = np.array([params.mesh_target(c) if b == -2 else params.target(c) for c, b in keys])
    n_in = np.bincount(group, minlength=len(keys)) if len(keys) else np.zeros(0, np.int64)
    ok_before = h >= h_t
    n_ok = np.bincount(group[ok_before], minlength=len(keys)) if len(keys) else np.zeros(0, np.int64)
    need = n_ok < target * n_in - 1e-9
    hole = np.flatnonzero(~ok_before & need[group])
    patch = hole_patches(pts[hole], nrm[hole], group[hole], params.patch_link_m,
                         params.patch_size_factor * np.array([dist_of[c] for c in cls[hole]]))
    n_patch = int(patch.max()) + 1 if len(patch) else 0

    # candidates per patch, through the gimbal, shell, sight-line and sky-view tests
    centre = np.zeros((n_patch, 3))
    pnorm = np.zeros((n_patch, 3))
    for p in range(n_patch):
        rows = hole[patch == p]
        c = pts[rows].mean(axis=0)
        # the hole sample nearest the mean: the aim stays on the surface of a curved / split patch
        centre[p] = pts[rows[np.argmin(np.linalg.norm(pts[rows] - c, axis=1))]]
        n = nrm[rows].mean(axis=0)
        pnorm[p] = n / np.linalg.norm(n)
    pdist = np.array([dist_of[cls[hole[patch == p][0]]] for p in range(n_patch)], dtype=np.float64)
    cpos, cpatch, cfac, reach = candidate_views(centre, pnorm, pdist, collider, params, camera, safety)
    # and at the gaps of the sweeps, which the drone flies through (no detour: their cost is one image)
    gaps = strip_gaps(kept, viewpoints.sweep_classes)["positions"]
    gc = gap_candidates(centre, pnorm, pdist, viewpoints.d_max_factor * pdist, gaps, viewpoints.gap_candidates,
                        camera)
    safe = safe_poses(collider, gc["positions"], safety.d_safe) if len(gc["positions"]) else np.zeros(0, bool)
    np.maximum.at(reach, gc["target"], 1)
    np.maximum.at(reach, gc["target"][safe], 2)
    on_sweep = np.r_[np.zeros(len(cpos), bool), np.ones(int(safe.sum()), bool)]
    cpos = np.vstack([cpos, gc["positions"][safe]])
    cpatch = np.r_[cpatch, gc["target"][safe]]
    cfac = np.r_[cfac, gc["distance_m"][safe] / pdist[gc["target"][safe]]]
    caim = centre[cpatch]
    pitch, yaw = pitch_yaw_from_direction(caim - cpos) if len(cpos) else (np.zeros(0), np.zeros(0))
    alive = ~sight_lines_blocked(collider, cpos, caim) if len(cpos) else np.zeros(0, bool)
    np.maximum.at(reach, cpatch[alive], 3)
    pcls = np.array([cls[hole[patch == p][0]] for p in range(n_patch)], dtype=object)
    pbid = np.array([bid[hole[patch == p][0]] for p in range(n_patch)], dtype=np.int64)
    # low building views (as skyview.raise_low_views checks them): below height_fraction of their building;
    # their sky-view ratio is computed when the greedy choice picks them (a fisheye per view is costly)
    base = np.array([building_heights.get(int(b), (np.nan, np.nan))[0] for b in pbid])
    top = np.array([building_heights.get(int(b), (np.nan, np.nan))[1] for b in pbid])
    cb, ct = base[cpatch], top[cpatch]
    with np.errstate(invalid="ignore"):
        low = (pcls[cpatch] == "building") & (cpos[:, 2] - cb < skyview.height_fraction * (ct - cb)) if n_patch \
            else np.zeros(len(cpos), dtype=bool)
    live = np.flatnonzero(alive)
    cpos, pitch, yaw, cpatch, cfac, caim, low, on_sweep = (cpos[live], pitch[live], yaw[live], cpatch[live],
                                                           cfac[live], caim[live], low[live], on_sweep[live])
    sky = np.full(len(cpos), np.nan)

    def sky_ok(i: int) -> bool:
        if not low[i]:
            return True
        if np.isnan(sky[i]):
            sky[i] = sky_view_ratio(raycaster, cpos[i:i + 1], skyview.resolution_px)[0]
        return bool(sky[i] >= skyview.min_ratio)

    # greedy choice over the hole samples
    chosen = np.zeros(0, dtype=np.int64)
    hs = hole
    if len(cpos) and len(hs):
        allpos = np.vstack([pos0, cpos])
        vis = visibility(pts[hs], nrm[hs], allpos, np.concatenate([kept["pitch_deg"].to_numpy(np.float64), pitch]),
                         np.concatenate([kept["yaw_deg"].to_numpy(np.float64), yaw]), raycaster, camera,
                         d_max[hs], viewpoints.ray_offset_m)
        nearest = cKDTree(pos0).query(cpos)[0] if len(pos0) else np.zeros(len(cpos))
        nearest[on_sweep] = 0.0
        chosen, h[hs] = _greedy(vis, len(pos0), allpos, pts[hs], nrm[hs], d_max[hs], h[hs].copy(), s["area_m2"][hs],
                                group[hs], n_ok, target * n_in, params.image_cost_m + nearest, h_t, params.min_gain_m2,
                                sky_ok)
        need = n_ok < target * n_in - 1e-9
    # a patch passed the sky-view test when one of its candidates is not low or was checked and passed
    np.maximum.at(reach, cpatch[~low | (sky >= skyview.min_ratio)], 4)

    # the final table
    final = kept.copy()
    final["closure_patch"] = np.int64(-1)
    if len(chosen):
        p_of = cpatch[chosen]
        dist = cfac[chosen] * np.array([dist_of[c] for c in pcls[p_of]])
        rows = {c: _default(final[c], len(chosen)) for c in final.columns}
        rows.update(x=cpos[chosen, 0], y=cpos[chosen, 1], z=cpos[chosen, 2], pitch_deg=pitch[chosen],
                    yaw_deg=yaw[chosen], target_x=caim[chosen, 0], target_y=caim[chosen, 1], target_z=caim[chosen, 2],
                    target_nx=pnorm[p_of, 0], target_ny=pnorm[p_of, 1], target_nz=pnorm[p_of, 2],
                    gsd_m=gsd_from_distance(dist, camera), distance_m=dist, strip_id=np.full(len(chosen), -1),
                    strip_order=np.full(len(chosen), -1), building_id=pbid[p_of], closure_patch=p_of,
                    **{"class": pcls[p_of], "kind": np.full(len(chosen), "surface", dtype=object)})
        extra = {"capture": np.full(len(chosen), "stop", dtype=object),
                 "safety_status": np.full(len(chosen), "unchanged", dtype=object),
                 "safety_reason": np.full(len(chosen), "", dtype=object), "rotation_deg": np.zeros(len(chosen)),
                 "distance_factor": cfac[chosen], "clearance_m": collider.clearance(cpos[chosen]),
                 "sky_ratio_before": sky[chosen], "sky_ratio_after": sky[chosen], "raise_m": np.zeros(len(chosen)),
                 "sky_status": np.where(np.isfinite(sky[chosen]), "ok", "not checked").astype(object),
                 "target_id": _patch_target(s["target_id"][hole], patch, n_patch)[p_of]}
        rows.update({k: v for k, v in extra.items() if k in final.columns})
        first = int(kept["view_id"].max()) + 1 if len(kept) else 0
        rows["view_id"] = np.arange(first, first + len(chosen), dtype=np.int64)
        final = pd.concat([final, pd.DataFrame(rows)[list(final.columns)]], ignore_index=True)
        final = final.astype({c: kept[c].dtype for c in kept.columns if kept[c].dtype.kind in "iuf"})

    # patches and summary
    ok_after = h >= h_t
    patches = _empty_patches()
    if n_patch:
        spacing_area = s["area_m2"][hole]
        hole_area = np.bincount(patch, weights=spacing_area, minlength=n_patch)
        open_area = np.bincount(patch, weights=spacing_area * ~ok_after[hole], minlength=n_patch)
        added = np.bincount(cpatch[chosen], minlength=n_patch) if len(chosen) else np.zeros(n_patch, np.int64)
        still = open_area >= max(params.min_patch_area_m2, 1e-9)
        met = ~need[np.array([group[hole[patch == p][0]] for p in range(n_patch)])]
        reason = np.array([OPEN_REASONS[min(r, 4)] for r in reach], dtype=object)
        reason = np.where(still & met, "target met", np.where(still, reason, ""))
        patches = pd.DataFrame({"patch_id": np.arange(n_patch), "class": pcls, "building_id": pbid,
                                "x": centre[:, 0], "y": centre[:, 1], "z": centre[:, 2],
                                "nx": pnorm[:, 0], "ny": pnorm[:, 1], "nz": pnorm[:, 2],
                                "hole_area_m2": hole_area, "open_area_m2": open_area,
                                "views_added": added.astype(np.int64),
                                "status": np.where(still, "open", "closed").astype(object), "reason": reason})
    names = [c if b == -1 else f"{c} (mesh)" if b == -2 else f"building {b}" for c, b in keys]
    before, after = _coverage(ok_before, names, group), _coverage(ok_after, names, group)
    per_class = {c: (float(np.mean(ok_before[(cls == c) & ~on_mesh])), float(np.mean(ok_after[(cls == c) & ~on_mesh])))
                 for c in PHOTO_CLASSES if np.any((cls == c) & ~on_mesh)}
    summary = {"n_samples": int((~on_mesh).sum()), "n_mesh_samples": int(on_mesh.sum()),
               "n_buried_samples": int(buried.sum()), "n_views_in": int(len(kept)),
               "views_added": {c: int(np.sum(pcls[cpatch[chosen]] == c)) if len(chosen) else 0
                               for c in PHOTO_CLASSES if c in per_class or (c, -2) in gid},
               "coverage_before": {c: v[0] for c, v in per_class.items()},
               "coverage_after": {c: v[1] for c, v in per_class.items()},
               "mesh_coverage_before": {c: before[n] for (c, b), n in zip(keys, names) if b == -2},
               "mesh_coverage_after": {c: after[n] for (c, b), n in zip(keys, names) if b == -2},
               "building_coverage_before": {int(b): before[n] for (c, b), n in zip(keys, names)
                                            if c == "building" and b != -2},
               "building_coverage_after": {int(b): after[n] for (c, b), n in zip(keys, names)
                                           if c == "building" and b != -2},
               "targets": {c: params.target(c) for c in per_class},
               "mesh_targets": {c: params.mesh_target(c) for (c, b) in keys if b == -2},
               "groups_under_target": [n for n, g in zip(names, range(len(keys))) if need[g] and target[g] > 0],
               "open_patches": int((patches["status"] == "open").sum()),
               "seconds": time.perf_counter() - t0}
    return final, patches, summary


def _greedy(vis, n0: int, positions, samples, normals, d_max, hh, area, grp, n_ok, need_ok, cost, h_t: float,
            min_gain: float, accept) -> tuple[np.ndarray, np.ndarray]:
    """Greedy choice of candidate views (columns n0.. of vis (S, n0 + C) CSR, sorted indices) by deficit
    decrease per cost (C,), until every group g has n_ok[g] >= need_ok[g] samples with H >= h_t (n_ok is
    updated in place) or no candidate decreases the deficit by min_gain. Each candidate's gain is kept
    exact as views are chosen: a chosen view adds its pair contribution to the other candidates at the
    samples they share (H is a sum over view pairs, so gains grow as well as shrink), and the samples that
    reach h_t or whose group meets its target stop counting. When no candidate gains, the one seeing the
    most open deficit that another candidate also sees is taken as a seed. A candidate about to be chosen
    is dropped for good when accept(index in [0, C)) is False. Returns (chosen candidate indices (k,) in
    [0, C), final H of the samples (S,))."""
    csc = vis.tocsc()
    col_ptr, col_idx = csc.indptr.astype(np.int64), csc.indices.astype(np.int64)
    row_ptr, row_idx = vis.indptr.astype(np.int64), vis.indices.astype(np.int64)
    to_csc = csr_to_csc(row_ptr, row_idx, col_ptr, col_idx)
    n_all = vis.shape[1]
    selected = np.zeros(n_all, dtype=np.bool_)
    selected[:n0] = True
    refused = np.zeros(n_all - n0, dtype=bool)
    cand_vis = csc[:, n0:]
    n_cand = np.asarray(cand_vis.sum(axis=1)).ravel()
    need = n_ok < need_ok - 1e-9
    open_row = (hh < h_t) & need[grp]
    ps, term, gain = initial_gains(n0, col_ptr, col_idx, row_ptr, row_idx, selected, hh, open_row, area, samples,
                                   normals, positions, d_max, h_t)
    chosen = []
    while need.any():
        score = np.where(selected[n0:] | refused | (gain < min_gain), -np.inf, gain / cost)
        c = int(np.argmax(score)) if len(score) else -1
        if c < 0 or not np.isfinite(score[c]):
            # H is a sum over view pairs: a sample no selected view sees gains nothing from one view
            weight = np.where(open_row & (n_cand >= 2), area * h_deficit(hh, h_t), 0.0)
            raw = cand_vis.T @ weight
            seed = np.where((raw >= min_gain) & ~selected[n0:] & ~refused, raw / cost, -np.inf)
            if not len(seed) or not np.isfinite(seed.max()):
                break
            c = int(np.argmax(seed))
        if not accept(c):
            refused[c] = True
            continue
        v = n0 + c
        rows = take_view(v, n0, col_ptr, col_idx, row_ptr, row_idx, to_csc, selected, hh, open_row, ps, samples,
                         normals, positions, d_max)
        chosen.append(c)
        n_cand[col_idx[col_ptr[v]:col_ptr[v + 1]]] -= 1
        reached = rows[hh[rows] >= h_t]
        np.add.at(n_ok, grp[reached], 1)
        was_needed = need
        need = n_ok < need_ok - 1e-9
        open_row[reached] = False
        # a group that met its target closes all its samples: their terms leave every candidate's gain
        met = np.flatnonzero(was_needed & ~need)
        closed = np.flatnonzero(open_row & np.isin(grp, met)) if len(met) else np.zeros(0, np.int64)
        open_row[closed] = False
        refresh_terms(np.concatenate([rows, closed]).astype(np.int64), n0, row_ptr, row_idx, to_csc, selected, hh,
                      open_row, area, ps, term, gain, h_t)
    return np.asarray(chosen, dtype=np.int64), hh


def _patch_target(target_id: np.ndarray, patch: np.ndarray, n_patch: int) -> np.ndarray:
    """Most frequent target id (n_patch,) among each patch's hole samples."""
    out = np.full(n_patch, -1, dtype=np.int64)
    for p in range(n_patch):
        vals, counts = np.unique(target_id[patch == p], return_counts=True)
        out[p] = vals[np.argmax(counts)]
    return out


def _default(column: pd.Series, n: int) -> np.ndarray:
    """Fill values for a column of added views: NaN for floats, -1 for integers, "" otherwise."""
    kind = column.dtype.kind
    if kind == "f":
        return np.full(n, np.nan)
    if kind in "iu":
        return np.full(n, -1, dtype=np.int64)
    if kind == "b":
        return np.zeros(n, dtype=bool)
    return np.full(n, "", dtype=object)


def prune_after_closure(views: pd.DataFrame, vertices, faces, raycaster: MeshRaycaster | None,
                        params: ViewpointParams = ViewpointParams(), camera: CameraParams = CameraParams(),
                        samples_per_m2: float = 1.0) -> pd.DataFrame:
    """Drop the building strips (and strip ends) the closure's added views make redundant (issue 16):
    `strips.prune_redundant_strips` on the final views, protecting the evaluator's own area samples of
    the mesh (`evaluation.samples.surface_samples` at samples_per_m2 = [report] samples_per_m2, the
    samples `mesh_class_samples` closes on), so every sample the closure left at H >= H_T keeps it and
    the report's coverage holds sample for sample. vertices (V, 3) LOCAL m, faces (F, 3). Returns the
    kept rows (index reset); attrs pruned_strips, pruned_views."""
    points, normals, _ = surface_samples(vertices, faces, samples_per_m2)
    return prune_redundant_strips(views, points, normals, raycaster, params, camera)
