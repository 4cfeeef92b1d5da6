"""Coverage scoring of a viewpoint set (paper §3.4.2, Eq. 7): reconstructability H of evaluation samples
on the surface targets, per class.

`polygon_samples` lays the samples on a target polygon (a square grid in the plane frame of
core.geometry.plane_axes), `target_samples` on every surface target; `surface_reconstructability` scores
them against all views with the Smith et al. H of viewpoints.reconstructability. `initial_gains`,
`take_view` and `refresh_terms` keep the deficit gains of a greedy view choice exact as views are chosen
(the point views of viewpoints.strips and the coverage closure). Coordinates are LOCAL metres.
"""

from __future__ import annotations

import math

import numba
import numpy as np
import pandas as pd
import shapely

from semplan_ops.core.geometry import polygon_in_plane, unit_normals
from semplan_ops.core.params import CameraParams, ViewpointParams
from semplan_ops.viewpoints.camera import plane_view_pose
from semplan_ops.viewpoints.reconstructability import (ALPHA1, ALPHA3, K1, K3, MeshRaycaster, _pair_c, pair_sum,
                                                       reconstructability, visibility)

#: Summary H is accumulated up to this value (top of the satisfactory range (1.3, 5.0), Zhou et al.).
H_REPORT_CAP = 5.0


@numba.vectorize(["float64(float64, float64)"], cache=True)
def h_deficit(h, h_t):
    """The paper's per-sample deficit (Eq. 7) exp(H_T - H) - 1 clipped at 0: what a sample still lacks (0
    once H >= H_T). A numpy ufunc (h (S,), h_t scalar -> (S,)), also callable on scalars from numba code."""
    return max(0.0, math.expm1(h_t - h))


# Deficit gains of a greedy view choice (Eq. 7; the point views of viewpoints.strips, the coverage closure).
# Candidates are columns >= n0 of a (samples x views) visibility with sorted indices; each candidate's gain,
# the deficit decrease sum_s A_s (d(H_s) - d(H_s + dH_s)) over the open samples it sees, is kept exact as
# views are chosen: per (sample, candidate) entry of the CSC arrays its pair-sum dH and its term are stored,
# a chosen view adds its pair contribution to the other candidates at the samples they share (H is a sum over
# view pairs, so gains grow as well as shrink) and only those terms are refreshed.

@numba.njit(cache=True)
def csr_to_csc(row_ptr, row_idx, col_ptr, col_idx):
    """Position in the CSC arrays of each CSR entry of one sparse matrix (both with sorted indices)."""
    out = np.empty(len(row_idx), dtype=np.int64)
    cursor = row_ptr[:-1].copy()
    for u in range(len(col_ptr) - 1):
        for e in range(col_ptr[u], col_ptr[u + 1]):
            r = col_idx[e]
            out[cursor[r]] = e
            cursor[r] += 1
    return out


@numba.njit(cache=True)
def _deficit_drop(area, h, dh, h_t):
    """A_s (d(H) - d(H + dH)), d = `coverage.h_deficit`: a sample's deficit decrease when H grows by dH."""
    return area * (h_deficit(h, h_t) - h_deficit(h + dh, h_t)) if dh > 0.0 else 0.0


@numba.njit(cache=True)
def initial_gains(n0, col_ptr, col_idx, row_ptr, row_idx, selected, hh, open_row, area, samples, normals,
                  positions, dmax, h_t):
    """Per CSC entry (sample r, candidate u >= n0) of the open samples: ps = `reconstructability.pair_sum`
    (H added to r by u with the selected views) and term = its deficit decrease; per candidate its gain
    (the sum of its terms). -> ps (nnz,), term (nnz,), gain (n_all - n0,)."""
    ps = np.zeros(len(col_idx))
    term = np.zeros(len(col_idx))
    gain = np.zeros(len(col_ptr) - 1 - n0)
    for u in range(n0, len(col_ptr) - 1):
        g = 0.0
        for e in range(col_ptr[u], col_ptr[u + 1]):
            r = col_idx[e]
            if not open_row[r]:
                continue
            ps[e] = pair_sum(r, u, row_ptr, row_idx, selected, samples, normals, positions, dmax, K1, ALPHA1, K3,
                             ALPHA3)
            term[e] = _deficit_drop(area[r], hh[r], ps[e], h_t)
            g += term[e]
        gain[u - n0] = g
    return ps, term, gain


@numba.njit(cache=True)
def take_view(v, n0, col_ptr, col_idx, row_ptr, row_idx, to_csc, selected, hh, open_row, ps, samples, normals,
              positions, dmax):
    """Candidate v joins the selected views: H of each open sample it sees grows by its ps, and each other
    unselected candidate u seeing that sample adds c(s, u, v) to its ps there. -> the samples (k,) whose H
    changed (their terms are stale until `refresh_terms`)."""
    selected[v] = True
    rows = np.empty(col_ptr[v + 1] - col_ptr[v], dtype=np.int64)
    k = 0
    for e in range(col_ptr[v], col_ptr[v + 1]):
        r = col_idx[e]
        if not open_row[r]:
            continue
        hh[r] += ps[e]
        rows[k] = r
        k += 1
        for i in range(row_ptr[r], row_ptr[r + 1]):
            u = row_idx[i]
            if u >= n0 and not selected[u]:
                ps[to_csc[i]] += _pair_c(samples[r, 0], samples[r, 1], samples[r, 2], normals[r, 0], normals[r, 1],
                                         normals[r, 2], positions[u], positions[v], dmax[r], K1, ALPHA1, K3, ALPHA3)
    return rows[:k]


@numba.njit(cache=True)
def refresh_terms(rows, n0, row_ptr, row_idx, to_csc, selected, hh, open_row, area, ps, term, gain, h_t):
    """Recompute the terms (and the candidates' gains) of the unselected candidates at samples `rows` from
    their current H, ps and open state (a closed sample's terms are 0)."""
    for r in rows:
        for i in range(row_ptr[r], row_ptr[r + 1]):
            u = row_idx[i]
            if u < n0 or selected[u]:
                continue
            e = to_csc[i]
            new = _deficit_drop(area[r], hh[r], ps[e], h_t) if open_row[r] else 0.0
            gain[u - n0] += new - term[e]
            term[e] = new


def report_h_cap(h_threshold: float) -> float:
    """The H that scores sum up to (H_REPORT_CAP, at least the threshold): H >= h_threshold stays exact."""
    return max(H_REPORT_CAP, float(h_threshold))


def class_d_max(classes, params: ViewpointParams) -> np.ndarray:
    """Reconstructability range d_max (m) per sample class (N,): d_max_factor x the class distance."""
    return np.array([params.d_max_factor * params.class_distance(c) for c in classes], dtype=np.float64)


def polygon_samples(polygon, normal, spacing_m: float = 1.0) -> np.ndarray:
    """Evaluation samples on a planar polygon (shapely Polygon Z, LOCAL m): a square grid of
    spacing_m in the plane, points inside the polygon -> (k, 3); polygons too small to hold a grid
    point get their representative point."""
    n = unit_normals(normal, "surface target")
    poly2, _, centre, e1, e2 = polygon_in_plane(polygon, n)
    if poly2.is_empty:
        return np.zeros((0, 3))
    x0, y0, x1, y1 = poly2.bounds
    gx, gy = np.meshgrid(np.arange(x0 + spacing_m / 2, x1, spacing_m), np.arange(y0 + spacing_m / 2, y1, spacing_m))
    gx, gy = gx.ravel(), gy.ravel()
    inside = shapely.contains_xy(poly2, gx, gy)
    if not inside.any():
        rp = shapely.get_coordinates(poly2.representative_point())
        gx, gy, inside = rp[:, 0], rp[:, 1], np.ones(1, dtype=bool)
    return centre + gx[inside, None] * e1 + gy[inside, None] * e2


def target_samples(targets: pd.DataFrame, params: ViewpointParams, camera: CameraParams,
                   samples_per_m2: float, classes=None) -> dict:
    """Grid samples (`coverage.polygon_samples`) of the surface targets of `classes` (default
    params.classes) whose plane some view can face (gimbal range). A class's grid spacing is
    multiplier / sqrt(samples_per_m2) m: its images, GSD and footprint scale with its distance multiplier.
    Returns dict points (S, 3), normals (S, 3), cls (S,) object, building_id (S,) int64 (-1 for other
    classes), target_id (S,) int64, area_m2 (S,) (each sample's share of its target's area)."""
    classes = [c for c in (params.classes if classes is None else classes) if c in params.classes]
    surf = targets[(targets["kind"] == "surface") & targets["class"].isin(classes)]
    out = {k: [] for k in ("points", "normals", "cls", "building_id", "target_id", "area_m2")}
    for geom, n, c, b, t, a in zip(shapely.from_wkb(surf["geometry"].to_numpy()),
                                   surf[["nx", "ny", "nz"]].to_numpy(np.float64), surf["class"],
                                   surf["building_id"].to_numpy(np.int64), surf["target_id"].to_numpy(np.int64),
                                   surf["area_m2"].to_numpy(np.float64)):
        n = unit_normals(n, "surface target")
        if not plane_view_pose(n, camera, params.nadir_tolerance_deg)[4]:
            continue
        p = polygon_samples(geom, n, params.multiplier(c) / math.sqrt(samples_per_m2))
        k = len(p)
        out["points"].append(p)
        out["normals"].append(np.broadcast_to(n, p.shape))
        out["cls"].append(np.full(k, c, dtype=object))
        out["building_id"].append(np.full(k, b if c == "building" else -1, dtype=np.int64))
        out["target_id"].append(np.full(k, t, dtype=np.int64))
        out["area_m2"].append(np.full(k, a / max(k, 1)))
    if not out["points"]:
        return {"points": np.zeros((0, 3)), "normals": np.zeros((0, 3)), "cls": np.zeros(0, dtype=object),
                "building_id": np.zeros(0, np.int64), "target_id": np.zeros(0, np.int64), "area_m2": np.zeros(0)}
    return {k: np.concatenate(v) if k in ("cls", "building_id", "target_id", "area_m2") else np.vstack(v)
            for k, v in out.items()}


def surface_reconstructability(views: pd.DataFrame, targets: pd.DataFrame, raycaster: MeshRaycaster | None,
                               params: ViewpointParams = ViewpointParams(), camera: CameraParams = CameraParams(),
                               samples_per_m2: float = 1.0) -> dict:
    """Per class: H of surface-target samples (`target_samples` at samples_per_m2: a class's grid as much
    coarser as its distance multiplier, like its images) with all views of the table.

    Surfaces outside the gimbal range (no view can face them) are left out. Returns {class: {"n_samples",
    "fraction_h_ok" (H >= params.h_threshold), "median_h_capped" (median of min(H, 5))}}; H is
    accumulated only up to 5 (the top of the paper's satisfactory range (1.3, 5.0)), which keeps dense
    view sets cheap and the threshold test exact.
    """
    s = target_samples(targets, params, camera, samples_per_m2)
    pts, nrm, cls = s["points"], s["normals"], s["cls"]
    if not len(pts):
        return {}
    dmax = class_d_max(cls, params)
    pos = views[["x", "y", "z"]].to_numpy(dtype=np.float64)
    vis = visibility(pts, nrm, pos, views["pitch_deg"].to_numpy(), views["yaw_deg"].to_numpy(), raycaster,
                     camera, dmax, params.ray_offset_m)
    h_cap = report_h_cap(params.h_threshold)
    h = reconstructability(pts, nrm, pos, vis, dmax, h_cap=h_cap)
    return {c: {"n_samples": int((cls == c).sum()), "fraction_h_ok": float(np.mean(h[cls == c] >= params.h_threshold)),
                "median_h_capped": float(np.median(np.minimum(h[cls == c], h_cap)))}
            for c in np.unique(cls)}
