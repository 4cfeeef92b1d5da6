"""Plan evaluation (§4, measured): images, energy, coverage by reconstructability, achieved GSD and
clearance, the same for the plan and both baselines.

Coverage of a class = fraction of its surface area (on the proxy mesh with the given face labels) whose
reconstructability H (Smith et al., `semplan_ops.viewpoints.reconstructability`) is >= h_threshold, from the final
photo poses. The area is sampled by stratified area-proportional sampling: face f gets
floor(A_f rho + u_f) samples (u_f uniform in [0, 1), fixed seed), uniformly inside the triangle, so each
sample stands for 1 / rho m^2 and the expected sample area of every face is its area. Visibility is
computed here from the poses and the mesh (never the planner's tables). Every plan is scored with the
same rule: d_max of a sample = d_max_factor x the photography distance of its own class.
"""

from __future__ import annotations

import math

import numba
import numpy as np
import pandas as pd

from semplan_ops.viewpoints.camera import gsd_from_distance
from semplan_ops.core.geometry import face_areas
from semplan_ops.core.labels import CLASS_NAMES, PHOTO_CLASSES
from semplan_ops.core.params import CameraParams, ReportParams, ViewpointParams
from semplan_ops.evaluation.samples import sample_classes, surface_samples
from semplan_ops.route.rows import home_legs, leg_starts
from semplan_ops.viewpoints.coverage import report_h_cap
from semplan_ops.viewpoints.reconstructability import MeshRaycaster, reconstructability, visibility
from semplan_ops.core.errors import InputError

#: Spacing (m) of the clearance samples along route legs.
LEG_SAMPLE_STEP_M = 0.5
#: open3d distance queries per call.
_DIST_CHUNK = 1_000_000


def class_distance_any(params: ViewpointParams, cls: str) -> float:
    """Photography distance (m) of a class; unclassified surfaces use the building distance."""
    return params.class_distance(cls) if cls in PHOTO_CLASSES else params.distance_m


def _photo_views(views: pd.DataFrame, route: pd.DataFrame) -> pd.DataFrame:
    need = ["view_id", "x", "y", "z", "pitch_deg", "yaw_deg", "class"]
    missing = [c for c in need if c not in views.columns]
    if missing:
        raise InputError(f"views: missing columns {missing}; expected the internal viewpoint table")
    ids = route.loc[route["view_id"] >= 0, "view_id"].to_numpy(np.int64)
    known = views["view_id"].to_numpy(np.int64)
    unknown = np.setdiff1d(ids, known)
    if len(unknown):
        raise InputError(f"route: photo rows with view_id {unknown[:5].tolist()} are not in the views table; "
                              "pass the final views the route was built from")
    return views.loc[np.isin(known, ids)].reset_index(drop=True)


@numba.njit(cache=True)
def _nearest_rows(indptr, indices, pts, pos):
    """Per CSR row s: the smallest distance from pts[s] to pos[v] over the row's views v; inf if empty."""
    out = np.full(len(indptr) - 1, np.inf)
    for s in range(len(indptr) - 1):
        for k in range(indptr[s], indptr[s + 1]):
            v = indices[k]
            dx, dy, dz = pts[s, 0] - pos[v, 0], pts[s, 1] - pos[v, 1], pts[s, 2] - pos[v, 2]
            out[s] = min(out[s], math.sqrt(dx * dx + dy * dy + dz * dz))
    return out


def _nearest_view(vis, pts: np.ndarray, pos: np.ndarray) -> np.ndarray:
    """Distance (m) from each sample (S, 3) to its nearest visible view (vis (S, V) CSR) -> (S,), inf if none."""
    return _nearest_rows(vis.indptr.astype(np.int64), vis.indices.astype(np.int64),
                         np.ascontiguousarray(pts, dtype=np.float64), np.ascontiguousarray(pos, dtype=np.float64))


def leg_points(route: pd.DataFrame, home=None, step_m: float = LEG_SAMPLE_STEP_M,
               include_home_legs: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Points along the route legs every <= step_m m, end points included.

    route: route table (order, x, y, z, sortie ...). A leg arrives at each row from the previous row of
    its sortie. The home legs (`route.sorties.home_legs`: vertical take-off / landing at the home point)
    are included only with include_home_legs (needs home (3,)). Returns (points (P, 3), leg (P,) int64 = route row index of the leg's arrival row).
    """
    xyz = route[["x", "y", "z"]].to_numpy(np.float64)
    sortie = route["sortie"].to_numpy()
    if include_home_legs:
        if home is None:
            raise InputError("leg_points: include_home_legs needs the home point")
        a = leg_starts(xyz, sortie, home)
        use = np.ones(len(xyz), bool)
    else:
        a = np.vstack([xyz[:1], xyz[:-1]])
        use = ~home_legs(sortie)
    b = xyz.copy()
    rows = np.flatnonzero(use)
    a, b = a[rows], b[rows]
    length = np.linalg.norm(b - a, axis=1)
    n = np.maximum(1, np.ceil(length / step_m).astype(np.int64)) + 1
    leg = np.repeat(np.arange(len(rows)), n)
    start = np.cumsum(n) - n
    frac = (np.arange(n.sum()) - np.repeat(start, n)) / np.repeat(n - 1, n)
    pts = a[leg] + frac[:, None] * (b[leg] - a[leg])
    return pts, rows[leg].astype(np.int64)


def mesh_distance(raycaster: MeshRaycaster, points) -> np.ndarray:
    """Exact unsigned distance (m) from points (N, 3) to the raycaster's mesh -> (N,)."""
    import open3d as o3d  # the raycaster has imported it: this is a lookup, not a load

    points = np.asarray(points, dtype=np.float32).reshape(-1, 3)
    out = np.empty(len(points))
    for lo in range(0, len(points), _DIST_CHUNK):
        q = o3d.core.Tensor(points[lo:lo + _DIST_CHUNK])
        out[lo:lo + len(q)] = raycaster.scene.compute_distance(q).numpy()
    return out


def evaluate_views(vertices, faces, face_labels, photos: pd.DataFrame,
                   params: ViewpointParams = ViewpointParams(), camera: CameraParams = CameraParams(),
                   report: ReportParams = ReportParams(), collider=None,
                   raycaster: MeshRaycaster | None = None, samples=None) -> dict:
    """The figures of a plan that depend on its photo poses only, not on the flight order: images,
    coverage, GSD and view clearances (cache them: a route change does not change them).

    vertices (V, 3) LOCAL m, faces (F, 3), face_labels (F,) planner codes; photos: the photo views
    (internal viewpoint table: view_id, x, y, z, pitch_deg, yaw_deg, class), one row per image;
    collider, raycaster, samples as in `evaluate_plan`. Returns n_images, images_by_class,
    coverage_by_class, area_by_class_m2, samples_by_class, median_h_capped_by_class (median of min(H, 5)), gsd_by_class,
    min_clearance_views_m, worst_view_id, (with a collider) min_shell_clearance_views_m and
    worst_shell_view_id, and view_ids (sorted list of the photos' view_id).
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    labels = np.asarray(face_labels, dtype=np.int64)
    if labels.shape != (len(faces),):
        raise InputError(f"face_labels: expected ({len(faces)},) planner codes, got shape {labels.shape}")
    missing = [c for c in ("view_id", "x", "y", "z", "pitch_deg", "yaw_deg", "class") if c not in photos.columns]
    if missing:
        raise InputError(f"views: missing columns {missing}; expected the internal viewpoint table")
    rc = raycaster if raycaster is not None else MeshRaycaster(vertices, faces)
    pts, nrm, face = samples if samples is not None else surface_samples(vertices, faces, report.samples_per_m2)
    sample_cls = sample_classes(labels, face)
    classes = [c for c in (*PHOTO_CLASSES, "unclassified") if np.any(sample_cls == c)]
    dist_of = {c: class_distance_any(params, c) for c in classes}
    d_max = params.d_max_factor * np.array([dist_of[c] for c in sample_cls]) if len(pts) else np.zeros(0)

    pos = photos[["x", "y", "z"]].to_numpy(np.float64)
    vis = visibility(pts, nrm, pos, photos["pitch_deg"].to_numpy(np.float64),
                     photos["yaw_deg"].to_numpy(np.float64), rc, camera, d_max, params.ray_offset_m)
    # H is summed up to the top of the satisfactory range: coverage (H >= H_T) stays exact, and a dense
    # plan's samples cost O(k) instead of O(k^2) for k views (the reference baselines' most of all)
    h_cap = report_h_cap(params.h_threshold)
    h = reconstructability(pts, nrm, pos, vis, d_max, h_cap=h_cap) if len(pts) else np.zeros(0)
    nearest = _nearest_view(vis, pts, pos)
    # GSD counts views at any range: samples no view sees within d_max get a second, unbounded pass
    # (H is unaffected, pairs beyond d_max contribute 0).
    far = np.flatnonzero(~np.isfinite(nearest))
    if len(far) and len(pos):
        vis_far = visibility(pts[far], nrm[far], pos, photos["pitch_deg"].to_numpy(np.float64),
                             photos["yaw_deg"].to_numpy(np.float64), rc, camera, np.inf, params.ray_offset_m)
        nearest[far] = _nearest_view(vis_far, pts[far], pos)

    face_area = face_areas(vertices, faces)
    coverage, area, n_samples, median_h, gsd = {}, {}, {}, {}, {}
    for c in classes:
        sel = sample_cls == c
        code = [k for k, v in CLASS_NAMES.items() if v == c][0]
        area[c] = float(face_area[labels == code].sum())
        n_samples[c] = int(sel.sum())
        coverage[c] = float(np.mean(h[sel] >= params.h_threshold))
        median_h[c] = float(np.median(np.minimum(h[sel], h_cap)))
        seen = sel & np.isfinite(nearest)
        g = gsd_from_distance(nearest[seen], camera)
        gsd[c] = {"target_m": float(gsd_from_distance(dist_of[c], camera)),
                  "median_m": float(np.median(g)) if len(g) else None,
                  "p95_m": float(np.percentile(g, 95)) if len(g) else None,
                  "seen_fraction": float(seen.sum() / max(sel.sum(), 1))}

    view_clear = mesh_distance(rc, pos) if len(pos) else np.zeros(0)
    out = {
        "n_images": int(len(photos)),
        "images_by_class": {str(k): int(v) for k, v in photos["class"].value_counts().sort_index().items()},
        "coverage_by_class": coverage,
        "area_by_class_m2": area,
        "samples_by_class": n_samples,
        "median_h_capped_by_class": median_h,
        "gsd_by_class": gsd,
        "min_clearance_views_m": float(view_clear.min()) if len(view_clear) else None,
        "worst_view_id": int(photos["view_id"].iloc[int(np.argmin(view_clear))]) if len(view_clear) else None,
        "view_ids": sorted(int(v) for v in photos["view_id"]),
    }
    if collider is not None:
        nearest, k = collider.min_clearance(pos) if len(pos) else (None, None)
        out["min_shell_clearance_views_m"] = nearest
        out["worst_shell_view_id"] = int(photos["view_id"].iloc[k]) if len(pos) else None
    return out


def route_photo_ids(route: pd.DataFrame) -> list[int]:
    """Sorted view_id of the route's photo rows (view_id >= 0)."""
    return sorted(int(v) for v in route.loc[route["view_id"] >= 0, "view_id"])


def evaluate_route(route: pd.DataFrame, summary: dict, raycaster: MeshRaycaster, collider=None) -> dict:
    """The figures of a plan that depend on its flight: energy, sorties, path and leg clearances.

    route: route table (order, view_id, x, y, z, sortie); summary: `route.route_summary` of it;
    raycaster: `MeshRaycaster` of the proxy mesh; collider: `ShellCollider` for the shell clearance of
    the legs (optional). Returns energy_wh, battery_pct, n_sorties, path_length_m, sortie_energy_wh,
    min_clearance_legs_m, worst_leg_order, (with a collider) min_shell_clearance_legs_m and
    worst_shell_leg_order.
    """
    missing = [c for c in ("order", "view_id", "x", "y", "z", "sortie") if c not in route.columns]
    if missing:
        raise InputError(f"route: missing columns {missing}; expected the route table")
    lp, leg = leg_points(route)
    leg_clear = mesh_distance(raycaster, lp) if len(lp) else np.zeros(0)
    out = {
        "energy_wh": float(summary["energy_wh"]),
        "battery_pct": float(summary["battery_pct"]),
        "n_sorties": int(summary["n_sorties"]),
        "path_length_m": float(summary["path_length_m"]),
        "sortie_energy_wh": [float(x) for x in summary.get("sortie_energy_wh", [])],
        "min_clearance_legs_m": float(leg_clear.min()) if len(leg_clear) else None,
        "worst_leg_order": int(route["order"].iloc[leg[int(np.argmin(leg_clear))]]) if len(leg_clear) else None,
    }
    if collider is not None:
        nearest, k = collider.min_clearance(lp) if len(lp) else (None, None)
        out["min_shell_clearance_legs_m"] = nearest
        out["worst_shell_leg_order"] = int(route["order"].iloc[leg[k]]) if len(lp) else None
    return out


def combine_figures(view_figures: dict, route_figures: dict) -> dict:
    """One plan's figures from `evaluate_views` and `evaluate_route` of the same plan, with
    min_clearance_m = the smaller of the view and leg clearances to the mesh."""
    out = {k: v for k, v in view_figures.items() if k != "view_ids"}
    out.update(route_figures)
    both = [v for v in (out["min_clearance_views_m"], out["min_clearance_legs_m"]) if v is not None]
    out["min_clearance_m"] = float(min(both)) if both else None
    return out


def evaluate_plan(vertices, faces, face_labels, views: pd.DataFrame, route: pd.DataFrame, summary: dict,
                  params: ViewpointParams = ViewpointParams(), camera: CameraParams = CameraParams(),
                  report: ReportParams = ReportParams(), collider=None,
                  raycaster: MeshRaycaster | None = None, samples=None) -> dict:
    """Figures of one plan on the proxy mesh (vertices (V, 3) LOCAL m, faces (F, 3), face_labels (F,)
    planner codes): `evaluate_views` of the route's photos combined with `evaluate_route`.

    views: final viewpoint table (internal schema; the rows whose view_id is a photo of `route` are
    the images); route: route table (route.parquet columns); summary: `route.route_summary` of it
    (energy_wh, battery_pct, n_sorties, n_images, path_length_m, sortie_energy_wh). collider: the
    `ShellCollider` (optional) for the shell clearances; raycaster: `MeshRaycaster` of the mesh (built
    when None); samples: `surface_samples` output to reuse across plans (drawn at
    report.samples_per_m2 when None).

    Returns a dict: n_images, images_by_class {class: n}, energy_wh, battery_pct, n_sorties,
    path_length_m, sortie_energy_wh, coverage_by_class {class: fraction of area with H >= h_threshold},
    area_by_class_m2, samples_by_class, median_h_capped_by_class (median of min(H, 5)), gsd_by_class {class: {target_m, median_m,
    p95_m, seen_fraction}} (best = nearest view that sees the sample at any range, GSD = distance x
    pixel / focal; seen_fraction = share of the class's samples some view sees),
    min_clearance_m (views and en-route legs to the mesh surface; vertical take-off/landing legs at home
    excluded), min_clearance_views_m, min_clearance_legs_m, worst_view_id, worst_leg_order (route
    `order` of the row the closest leg arrives at), and with a collider the same to the safety shell:
    min_shell_clearance_views_m, min_shell_clearance_legs_m, worst_shell_view_id, worst_shell_leg_order.
    """
    missing = [c for c in ("order", "view_id", "x", "y", "z", "sortie") if c not in route.columns]
    if missing:
        raise InputError(f"route: missing columns {missing}; expected the route table")
    rc = raycaster if raycaster is not None else MeshRaycaster(np.asarray(vertices, np.float64),
                                                               np.asarray(faces, np.int64))
    photos = _photo_views(views, route)
    seen = evaluate_views(vertices, faces, face_labels, photos, params, camera, report, collider, rc, samples)
    return combine_figures(seen, evaluate_route(route, summary, rc, collider))


#: Figures of a baseline repeated in the comparison (so a report needs only plan + comparison).
_FIGURE_KEYS = ("n_images", "energy_wh", "battery_pct", "n_sorties", "path_length_m", "images_by_class",
                "coverage_by_class", "min_clearance_m")


#: Acceptance targets of the comparison against the geometry-only baseline (issue 16): images and the
#: energy of the paper's distance-proportional model (§3.6; the same model for both plans, so its ratio
#: is the ratio of the distances flown).
MAX_IMAGES_RATIO = 0.45
MAX_ENERGY_RATIO = 0.50
#: Non-building classes may lose at most this much coverage against the geometric baseline.
COVERAGE_TOLERANCE = 0.03
#: Building GSD must be at least this many times finer than oblique photogrammetry's.
MIN_OBLIQUE_GSD_RATIO = 3.0


def acceptance(comparison: dict, geometric: str = "geometric", oblique: str = "oblique") -> dict:
    """The comparison's acceptance targets -> {target: {"value", "limit", "ok"}} for the baselines present:
    images ratio and paper-model energy ratio vs `geometric` (<= 0.45, <= 0.50), building coverage >= the
    geometric baseline's, other classes' coverage no more than 0.03 below it, building GSD median >= 3x finer
    than `oblique`. A missing figure gives ok = False with value None."""
    base = comparison["baselines"]
    out = {}

    def put(name, value, limit, ok):
        out[name] = {"value": value, "limit": limit, "ok": bool(value is not None and ok(value))}

    if geometric in base:
        g = base[geometric]
        put("images_ratio", g["images_ratio"], MAX_IMAGES_RATIO, lambda x: x <= MAX_IMAGES_RATIO)
        put("energy_ratio_paper_model", g["paper_energy_ratio"], MAX_ENERGY_RATIO, lambda x: x <= MAX_ENERGY_RATIO)
        for c, d in g["coverage_delta"].items():
            limit = 0.0 if c == "building" else -COVERAGE_TOLERANCE
            put(f"coverage_delta_{c}", d, limit, lambda x, lim=limit: x >= lim)
    if oblique in base:
        put("building_gsd_vs_oblique", base[oblique]["gsd_median_ratio"].get("building"), MIN_OBLIQUE_GSD_RATIO,
            lambda x: x >= MIN_OBLIQUE_GSD_RATIO)
    return out


def compare(plan: dict, baselines: dict[str, dict]) -> dict:
    """Plan vs baselines (`evaluate_plan` dicts).

    Returns {"baselines": {name: {images_ratio, energy_ratio (our calibrated model, hover at stops),
    paper_energy_ratio (the paper's distance-proportional model, no hover: = path_ratio), path_ratio (plan / baseline),
    coverage_delta {class: plan - baseline}, gsd_median_ratio {class: baseline median / plan median,
    > 1 = plan finer}, figures {the baseline's n_images, energy_wh, battery_pct, n_sorties,
    path_length_m, images_by_class, coverage_by_class, min_clearance_m}, gsd_median_m {class: m}}},
    "comparison_lines": [printable str], "acceptance": `acceptance` of it (baselines named "geometric"
    and "oblique")}.
    """
    def ratio(a, b):
        return float(a / b) if b else None

    out = {}
    lines = []
    for name, base in baselines.items():
        cov = {c: float(plan["coverage_by_class"][c] - base["coverage_by_class"][c])
               for c in plan["coverage_by_class"] if c in base["coverage_by_class"]}
        gsd = {}
        for c, g in plan["gsd_by_class"].items():
            b = base["gsd_by_class"].get(c, {})
            gsd[c] = ratio(b.get("median_m"), g["median_m"]) if g["median_m"] and b.get("median_m") else None
        entry = {"images_ratio": ratio(plan["n_images"], base["n_images"]),
                 "energy_ratio": ratio(plan["energy_wh"], base["energy_wh"]),
                 "paper_energy_ratio": ratio(plan["path_length_m"], base["path_length_m"]),
                 "path_ratio": ratio(plan["path_length_m"], base["path_length_m"]),
                 "coverage_delta": cov, "gsd_median_ratio": gsd,
                 "figures": {k: base[k] for k in _FIGURE_KEYS},
                 "gsd_median_m": {c: g["median_m"] for c, g in base["gsd_by_class"].items()}}
        out[name] = entry
        lines.append(
            f"vs {name}: images {plan['n_images']} / {base['n_images']} = {_fmt(entry['images_ratio'])}x, "
            f"energy (paper model = path {plan['path_length_m']:.0f} / {base['path_length_m']:.0f} m) "
            f"{_fmt(entry['paper_energy_ratio'])}x, energy (calibrated, hover at stops) "
            f"{plan['energy_wh']:.1f} / {base['energy_wh']:.1f} Wh = {_fmt(entry['energy_ratio'])}x")
        lines.append(f"  coverage (plan - {name}): " + ", ".join(
            f"{c} {plan['coverage_by_class'][c]:.3f} - {base['coverage_by_class'][c]:.3f} = {d:+.3f}"
            for c, d in cov.items()))
        lines.append(f"  GSD median {name} / plan: " + ", ".join(
            f"{c} {_fmt(r)}x" for c, r in gsd.items()))
    acc = acceptance({"baselines": out})
    lines += [f"target {k}: {_fmt(a['value'])} (limit {a['limit']:g}) {'met' if a['ok'] else 'MISSED'}"
              for k, a in acc.items()]
    result = {"baselines": out, "comparison_lines": lines, "acceptance": acc}
    if "geometric" in out:
        g = out["geometric"]
        # The headline (issue 16): the three ratios against what a user would otherwise fly.
        result["headline"] = {"baseline": "geometric", "energy_ratio_paper_model": g["paper_energy_ratio"],
                              "images_ratio": g["images_ratio"], "coverage_delta_by_class": g["coverage_delta"]}
    return result


def _fmt(x) -> str:
    return "n/a" if x is None else f"{x:.3f}"
