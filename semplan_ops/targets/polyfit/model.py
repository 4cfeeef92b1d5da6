"""Polyfit model of one building and of all buildings of a labelled proxy mesh (Nan & Wonka 2017,
§3.4.1): samples -> planes (+ footprint walls) -> candidate faces -> binary program -> a closed,
outward-oriented polygonal surface.

All coordinates are LOCAL metres (x east, y north, z up).
"""

from __future__ import annotations

import time
import warnings

import numpy as np
import pandas as pd

from semplan_ops.core.errors import BuildingWarning
from semplan_ops.core.labels import BUILDING
from semplan_ops.core.params import TargetParams
from semplan_ops.targets.polyfit.arrangement import candidate_faces
from semplan_ops.targets.polyfit.fallback import model_distance, prism_model, segment_model
from semplan_ops.targets.polyfit.assembly import (_drop_degree2_vertices, _merge_coplanar, _newell,
                                                  _orient_outward, model_edges_closed)
from semplan_ops.targets.polyfit.planes import Planes, detect_planes, footprint_walls, merge_planes
from semplan_ops.targets.polyfit.regions import _check_mesh, building_regions, region_base_heights, sample_region
from semplan_ops.targets.polyfit.selection import face_terms, select_faces

#: Box margin factor of the last try when nothing closes in the samples' box (see `reconstruct_building`).
_WIDE_BOX_FACTOR = 4.0
#: Columns of the building polygon table (model = fallback.MODEL_KINDS, model_reason = why not Polyfit).
COLUMNS = ["building_id", "face_id", "vertices", "nx", "ny", "nz", "area", "model", "model_reason"]



def _select_model(all_pts, normal, offset, support, base_support, base_z, lo, hi, box_area, alpha_radius,
                  params: TargetParams, report: dict):
    """Arrangement, face terms and binary program for one plane set (the ground plane z = base_z with
    support base_support is appended). Planes are dropped smallest-support first until the arrangement
    has at most `max_candidate_faces` faces. Updates report; returns (candidates, planes, selected (N,)
    bool, info) or a failure reason (str)."""
    up = np.array([0.0, 0.0, 1.0])
    order = np.argsort([-len(sp) for sp in support], kind="stable")
    n_use = len(order)
    report["simplified"] = False
    while True:
        use = order[:n_use]
        allp = Planes(np.vstack([normal[use], up]), np.append(offset[use], -base_z),
                      [support[k] for k in use] + [base_support])
        cand = candidate_faces(allp.normal, allp.offset, lo, hi, params.max_candidate_faces)
        if cand is not None:
            break
        if n_use <= 3:
            return (f"more than max_candidate_faces = {params.max_candidate_faces} candidates even with the "
                    f"3 largest planes")
        # the face count grows about cubically with the plane count: shrink by at least one plane, more
        # when far over the limit
        n_use = max(3, min(n_use - 1, int(0.8 * n_use)))
        report["simplified"] = True
    report.update(n_planes=len(allp), n_candidates=len(cand.face_plane))
    count, area, covered = face_terms(cand, all_pts, allp, alpha_radius)
    selected, info = select_faces(cand, count, area, covered, len(all_pts), box_area, params)
    report.update(milp_vars=info["milp_vars"], milp_constraints=info["milp_constraints"],
                  milp_status=info["milp_status"], milp_nodes=info.get("milp_nodes", 0))
    return cand, allp, selected, info


def _empty_report() -> dict:
    """Report of one building region before reconstruction (every key always present)."""
    return {"n_points": 0, "n_planes": 0, "n_footprint_walls": 0, "n_candidates": 0, "milp_vars": 0,
            "milp_constraints": 0, "seconds": 0.0, "simplified": False, "status": "ok", "reason": "",
            "base_z": float("nan"), "milp_status": "", "milp_nodes": 0, "closed": False, "box_margin_m": 0.0}


def reconstruct_building(points: np.ndarray, normals: np.ndarray, base_z: float,
                         params: TargetParams = TargetParams(), seed: int = 0) -> tuple[list, list, dict]:
    """Polyfit model of one building from its samples points (N, 3), normals (N, 3) (LOCAL m) and base
    height base_z (m; a horizontal plane closing the 2.5D region from below).

    Returns (polygons: list of (k, 3) float64 vertex arrays CCW seen from outside, normals: list of (3,)
    outward unit normals, report dict). Detected planes are completed by `footprint_walls` where the
    proxy lacks a facade; when no closed surface is selected that way, the program is solved once more
    with a wall on every long footprint edge. status "skipped" for a degenerate region (all points on
    one plane, or fewer than three planes besides the ground), "failed" when even three planes give
    more than `max_candidate_faces` candidates or the program selects no closed surface.
    """
    t0 = time.perf_counter()
    report = {**_empty_report(), "n_points": int(len(points)), "base_z": float(base_z)}

    def done(status, reason, polys=(), norms=()):
        report.update(status=status, reason=reason, seconds=time.perf_counter() - t0)
        return list(polys), list(norms), report

    if len(points) < params.ransac_min_points:
        return done("skipped", f"degenerate region: {len(points)} samples < ransac_min_points = "
                               f"{params.ransac_min_points}")
    planes = merge_planes(points, detect_planes(points, normals, params, seed), params)
    # the ground plane replaces any detected plane that duplicates it (a strip of wall feet or ground):
    # near-horizontal, with its support at the base height (the plane's height is read at its support,
    # not at the frame origin: a mono-pitch roof tilted 10 deg passes z = base_z far from the building)
    up = np.array([0.0, 0.0, 1.0])
    support_z = np.array([np.median(points[sp, 2]) for sp in planes.support]) if len(planes) else np.zeros(0)
    dup = (np.abs(planes.normal @ up) > np.cos(np.radians(params.merge_angle_deg))) & \
          (np.abs(support_z - base_z) <= params.ransac_distance_m)
    keep = np.flatnonzero(~dup)
    if len(keep) < 2:
        return done("skipped", f"degenerate region: all points on one plane ({len(keep)} plane(s) found "
                               f"besides the ground); no volume to enclose")
    alpha_radius = max(params.alpha_m, 2.0 * params.sample_spacing_m)
    detected = (planes.normal[keep], planes.offset[keep], [planes.support[k] for k in keep])
    # footprint samples on the base plane: the 2.5D region's xy projection is the building's footprint
    base_pts = np.column_stack([points[:, :2], np.full(len(points), base_z)])
    all_pts = np.vstack([points, base_pts])
    lo = np.minimum(points.min(axis=0), [np.inf, np.inf, base_z])
    hi = points.max(axis=0)
    margin = max(1.0, 0.05 * float(np.linalg.norm(hi - lo)))
    box_area = 2.0 * float(np.prod(hi - lo + 2 * margin) * np.sum(1.0 / (hi - lo + 2 * margin)))
    # first with footprint walls only where the region is cut off high; when nothing closes that way
    # (e.g. a dome reaching the ground), once more with a wall on every long footprint edge; then in a wider
    # box (the objective keeps the first box's area): where a crown hides a corner of the building, its walls
    # meet beyond the samples' box, and the cell they enclose has no candidate faces there
    result, tried = None, set()
    for every_edge, scale in ((False, 1.0), (True, 1.0), (False, _WIDE_BOX_FACTOR)):
        walls_n, walls_d = footprint_walls(points, detected[0], detected[1], base_z, alpha_radius, params,
                                           every_edge)
        if (len(walls_d), scale) in tried:
            continue
        tried.add((len(walls_d), scale))
        if len(detected[1]) + len(walls_d) < 3:
            continue
        report["n_footprint_walls"] = int(len(walls_d))
        report["box_margin_m"] = float(scale * margin)
        result = _select_model(all_pts, np.vstack([detected[0], walls_n]), np.concatenate([detected[1], walls_d]),
                               detected[2] + [np.zeros(0, dtype=np.int64)] * len(walls_d),
                               np.arange(len(points), len(all_pts)), base_z, lo - scale * margin,
                               hi + scale * margin, box_area, alpha_radius, params, report)
        if isinstance(result, str) or result[2].any():
            break
    if result is None:
        return done("skipped", f"degenerate region: {len(detected[1])} plane(s) besides the ground and no "
                               f"footprint walls; need >= 3 to enclose a volume")
    if isinstance(result, str):
        return done("failed", result)
    cand, allp, selected, info = result
    if info["milp_status"] == "time limit":
        return done("failed", f"optimisation stopped at milp_time_limit_s = {params.milp_time_limit_s:g} s (HiGHS: "
                              "time limit); its solution depends on the machine's speed and is not used")
    if not selected.any():
        return done("failed", f"optimisation selected no faces (HiGHS: {info['milp_status']})")
    sel = np.flatnonzero(selected)
    polys, pl = _merge_coplanar([cand.face_vertices[f] for f in sel], cand.face_plane[sel])
    polys = _drop_degree2_vertices(polys)
    flip = _orient_outward(polys, cand.vertices)
    out_p, out_n = [], []
    for ids, i, f in zip(polys, pl, flip):
        p = cand.vertices[ids[::-1] if f else ids]
        out_p.append(p)
        out_n.append(-allp.normal[i] if f else allp.normal[i].copy())
    report["closed"] = model_edges_closed(out_p)
    if not report["closed"]:
        return done("failed", "selected faces do not form a closed surface", out_p, out_n)
    return done("ok", "", out_p, out_n)


def reconstruct_buildings(vertices: np.ndarray, faces: np.ndarray, face_labels: np.ndarray,
                          params: TargetParams = TargetParams()) -> tuple[pd.DataFrame, list[dict]]:
    """Polyfit models of all building regions of a labelled proxy mesh.

    vertices (V, 3) float64 LOCAL m, faces (F, 3) int64, face_labels (F,) planner codes (3 = building).
    Returns (table, reports). table columns: building_id int64, face_id int64, vertices (list of [x, y, z]
    LOCAL m, CCW seen from outside), nx, ny, nz (outward unit normal), area (m^2), model ("polyfit" |
    "2.5d" | "segments", see `choose_model`: every region gets a model), model_reason. reports: one dict per
    connected building region: building_id, n_region_faces, n_points (samples), n_planes (incl. the
    ground plane and footprint walls), n_footprint_walls, n_candidates, milp_vars, milp_constraints,
    seconds, simplified (planes dropped to meet max_candidate_faces), status "ok" | "skipped" | "failed",
    reason, base_z (m), milp_status (`selection.milp_outcome`: "optimal" | "node limit" = best solution after
    milp_node_limit nodes | "time limit" = solution discarded), milp_nodes, box_margin_m (margin of the candidates' box around the samples, m), closed (the
    Polyfit run's), model, model_reason, model_distance_m, footprint_m2 (horizontal area of the model's
    upward faces), height_m (region top above base), x, y (mean of the samples, LOCAL m). Regions rejected by the area/height thresholds are reported as skipped with building_id -1. A mesh
    without building faces gives an empty table and a BuildingWarning.
    """
    vertices, faces, face_labels = _check_mesh(vertices, faces, face_labels)
    regions, rejections = building_regions(vertices, faces, face_labels, params)
    reports = [{"building_id": -1, "n_region_faces": r["faces"], **_empty_report(), "status": "skipped",
                "reason": r["reason"], "model": "none", "model_reason": f"not a building region: {r['reason']}",
                "model_distance_m": float("inf"), "footprint_m2": r["area_m2"], "height_m": r["height_m"],
                "x": float("nan"), "y": float("nan")} for r in rejections]
    if not (face_labels == BUILDING).any():
        warnings.warn("no building faces in the mesh: no building models", BuildingWarning, stacklevel=2)
    base = region_base_heights(vertices, faces, face_labels, regions) if regions else np.zeros(0)
    rows = []
    for b, (region, base_z) in enumerate(zip(regions, base)):
        pts, nrm = sample_region(vertices, faces, region, params.sample_spacing_m, seed=b)
        polys, norms, rep = reconstruct_building(pts, nrm, base_z, params, seed=b)
        polys, norms, fit = choose_model(pts, nrm, base_z, polys, norms, rep, params, seed=b)
        up = [max(float(n[2]), 0.0) * _newell(p)[1] for p, n in zip(polys, norms)]
        reports.append({"building_id": b, "n_region_faces": int(len(region)), **rep, **fit,
                        "footprint_m2": float(sum(up)), "height_m": float(pts[:, 2].max() - base_z) if len(pts) else 0.0,
                        "x": float(pts[:, 0].mean()) if len(pts) else float("nan"),
                        "y": float(pts[:, 1].mean()) if len(pts) else float("nan")})
        for k, (p, n) in enumerate(zip(polys, norms)):
            rows.append((b, k, p.tolist(), n[0], n[1], n[2], _newell(p)[1], fit["model"], fit["model_reason"]))
    table = pd.DataFrame(rows, columns=COLUMNS)
    return table.astype({"building_id": "int64", "face_id": "int64", "nx": "float64", "ny": "float64",
                         "nz": "float64", "area": "float64", "model": "object", "model_reason": "object"}), reports


def choose_model(points: np.ndarray, normals: np.ndarray, base_z: float, polys: list, norms: list, report: dict,
                 params: TargetParams = TargetParams(), seed: int = 0) -> tuple[list, list, dict]:
    """The building model of one region: Polyfit's (polys, norms with its `report`) when it succeeded and
    lies within `fallback_max_distance_m` (p90) of the region's samples points (N, 3). Otherwise the 2.5D
    prism (`fallback.prism_model`) when it lies within that distance; otherwise the closest (p90) of the
    models there are: the prism, the region's plane segments (`fallback.segment_model`) and, last, the poor
    Polyfit model itself. A poor Polyfit model is thus kept only when no fallback is closer, and its
    reason says so. Returns (polygons, normals, fit) with fit = {model: "polyfit" | "2.5d" | "segments" |
    "none", model_reason: "" or why Polyfit's model was not used (or kept although poor), model_distance_m:
    p90 distance of the samples to the chosen model (inf without one)}."""
    limit = params.fallback_max_distance_m
    dist = float("inf")
    if report["status"] == "ok":
        dist = model_distance(points, polys)
        if dist <= limit:
            return polys, norms, {"model": "polyfit", "model_reason": "", "model_distance_m": dist}
        poor = f"poor Polyfit model: p90 distance {dist:.2f} m > fallback_max_distance_m = {limit:g} m"
    else:
        poor = f"Polyfit {report['status']}: {report['reason']}"
    pp, pn, why = prism_model(points, normals, base_z, params)
    prism_dist = model_distance(points, pp) if pp else float("inf")
    if pp and prism_dist <= limit:
        return pp, pn, {"model": "2.5d", "model_reason": poor, "model_distance_m": prism_dist}
    prism_note = f"2.5D: p90 distance {prism_dist:.2f} m > {limit:g} m" if pp else f"2.5D: {why}"
    sp, sn = segment_model(points, normals, params, seed)
    seg_dist = model_distance(points, sp) if sp else float("inf")
    seg_note = f"plane segments: p90 distance {seg_dist:.2f} m" if sp else "no plane segments"
    options = [(kind, p, n, d) for kind, p, n, d in (("2.5d", pp, pn, prism_dist), ("segments", sp, sn, seg_dist),
                                                      ("polyfit", polys, norms, dist)) if p]
    if not options:
        return [], [], {"model": "none", "model_reason": f"{poor}; {prism_note}; {seg_note}",
                        "model_distance_m": float("inf")}
    # stable min: on a tie the earlier kind (a closed model) wins
    kind, p, n, d = min(options, key=lambda o: o[3])
    reason = {"2.5d": f"{poor}; 2.5D closest at p90 distance {prism_dist:.2f} m ({seg_note})",
              "segments": f"{poor}; {prism_note}",
              "polyfit": f"{poor}; kept: no fallback is closer ({prism_note}; {seg_note})"}[kind]
    return p, n, {"model": kind, "model_reason": reason, "model_distance_m": d}
