"""Baseline plans for the comparison of §4: geometry-only planning and oblique photogrammetry.

Both return viewpoint tables in the internal schema (`semplan_ops.viewpoints.strips.VIEW_COLUMNS`), so the
same safety adjustment, energy graph and route solver fly them.

- `geometric_viewpoints`, what a photogrammetrist flies for a reconstruction (like Metashape's Plan
  Mission, §4.2.3): no semantics, every surface at the building distance (15 m) with reconstruction
  overlaps (80 % forward / 70 % side, `[report] geometric_*_overlap`). Faces are grouped by normal
  direction into orientation bins (a nadir cap, then rings of 8 headings whose sectors are turned to
  centre on the site's main wall directions); each bin is cut by one site-wide grid of cells (strip
  spacing across x sample spacing along x strip spacing in depth, in the camera frame of the bin's mean
  normal), so the number of views scales with the surface area. A cell holding a quarter of a cell's
  area gets one view at s + d n, s the area-weighted centroid of its faces and n their area-weighted
  (smoothed) normal. Rows of cells form the flight strips.
- `oblique_viewpoints` (§4.2.2): a station grid at a fixed altitude above the site's ground, spaced by
  the nadir footprint with the configured overlaps, five photos per station (nadir and four obliques
  tilted by `oblique_tilt_deg` towards headings 0/90/180/270, as a sweeping gimbal or a five-lens
  camera takes them), rows flown as a lawnmower.

The `class` column of both comes from the mesh labels (the class of the surface a view aims at), for
per-class statistics only; it does not steer the planning.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import open3d as o3d
import pandas as pd

from semplan_ops.viewpoints.camera import camera_basis, gsd_from_distance, pitch_yaw_from_direction
from semplan_ops.core.geometry import (check_mesh_arrays, check_per_face, face_areas, face_areas_normals,
                                       face_centroids, face_cross)
from semplan_ops.core.labels import CLASS_NAMES, GROUND, UNCLASSIFIED
from semplan_ops.core.params import CameraParams, ReportParams, ViewpointParams
from semplan_ops.viewpoints.reconstructability import MeshRaycaster
from semplan_ops.safety.shell import adjust_viewpoints
from semplan_ops.viewpoints.columns import VIEW_COLUMNS, strip_capture
from semplan_ops.viewpoints.strips import strip_spacings
from semplan_ops.core.errors import InputError
from semplan_ops.evaluation.baseline_kinds import BASELINE_KINDS

#: Polar-angle limits (deg) of the normal-orientation rings: nadir cap, sloped roofs, facades, overhangs.
_RING_EDGES_DEG = (0.0, 20.0, 60.0, 120.0, 180.0)
#: Headings per ring (the nadir cap has none).
_RING_HEADINGS = (1, 8, 8, 8)
#: Width (deg) of a heading sector of the rings.
_SECTOR_DEG = 45.0
#: A grid cell gets a view when it holds at least this fraction of a cell's area of surface.
_MIN_CELL_FILL = 0.25
_INT_COLUMNS = ("view_id", "strip_id", "strip_order", "target_id", "building_id")


def _check_mesh(vertices, faces, face_labels):
    vertices, faces = check_mesh_arrays(vertices, faces, "baseline", allow_empty=False)
    if face_labels is None:
        labels = np.full(len(faces), UNCLASSIFIED, dtype=np.int64)
    else:
        labels = check_per_face(face_labels, len(faces), "baseline", "face_labels", dtype=np.int64)
    return vertices, faces, labels


def _class_names(codes: np.ndarray) -> np.ndarray:
    table = np.array([CLASS_NAMES.get(c, "unclassified") for c in range(max(CLASS_NAMES) + 1)], dtype=object)
    return table[np.clip(codes, 0, len(table) - 1)]


def orientation_bins(normals, heading_offset_deg: float = 0.0) -> np.ndarray:
    """Orientation bin (F,) int64 of unit normals (F, 3): 0 = nadir cap (< 20 deg from up), then 8
    headings in each ring of polar angle 20-60, 60-120 and 120-180 deg; sector k of a ring is centred
    on heading heading_offset_deg + 45 k (deg clockwise from north)."""
    n = np.asarray(normals, dtype=np.float64)
    polar = np.degrees(np.arccos(np.clip(n[:, 2], -1.0, 1.0)))
    ring = np.clip(np.searchsorted(_RING_EDGES_DEG, polar, side="right") - 1, 0, len(_RING_HEADINGS) - 1)
    heading = np.mod(np.degrees(np.arctan2(n[:, 0], n[:, 1])) - heading_offset_deg, 360.0)
    per = np.asarray(_RING_HEADINGS)[ring]
    sector = np.floor(np.mod(heading + 180.0 / per, 360.0) / (360.0 / per)).astype(np.int64) % per
    first = np.r_[0, np.cumsum(_RING_HEADINGS)[:-1]]
    return first[ring] + sector


def sector_offset(normals, areas) -> float:
    """Heading offset (deg, in [0, 45)) of the 8 heading sectors that keeps the most surface area away
    from the sector boundaries: walls of one orientation then fall into one bin instead of being split
    by normal noise between two. normals (F, 3) unit, areas (F,) m^2; only faces off the nadir cap
    count."""
    n = np.asarray(normals, dtype=np.float64)
    side = n[:, 2] < math.cos(math.radians(_RING_EDGES_DEG[1]))
    heading = np.mod(np.degrees(np.arctan2(n[side, 0], n[side, 1])), _SECTOR_DEG)
    hist = np.bincount(np.floor(heading).astype(np.int64) % int(_SECTOR_DEG), np.asarray(areas)[side],
                       int(_SECTOR_DEG))
    # Cost of a boundary at heading b: area weighted by closeness to b (triangular, zero half a sector
    # away), so the boundary lands as far from the walls as possible.
    centres = np.arange(int(_SECTOR_DEG)) + 0.5
    b = np.arange(int(_SECTOR_DEG), dtype=np.float64)
    gap = np.abs(centres[None, :] - b[:, None])
    gap = np.minimum(gap, _SECTOR_DEG - gap)
    cost = (np.maximum(0.0, 1.0 - gap / (_SECTOR_DEG / 2)) * hist[None, :]).sum(axis=1)
    # Sector centres lie half a sector from the boundaries.
    return float(np.mod(b[int(np.argmin(cost))] - _SECTOR_DEG / 2, _SECTOR_DEG))


def _group_ids(keys: np.ndarray) -> np.ndarray:
    """Dense ids of equal rows of an integer key array (N, k)."""
    return np.unique(keys, axis=0, return_inverse=True)[1].ravel()


def _empty_table() -> pd.DataFrame:
    df = pd.DataFrame({c: pd.Series(dtype="float64") for c in VIEW_COLUMNS})
    return df.astype({**{c: "int64" for c in _INT_COLUMNS}, "class": "object", "kind": "object",
                      "capture": "object"})


def geometric_viewpoints(vertices, faces, params: ViewpointParams = ViewpointParams(),
                         camera: CameraParams = CameraParams(), face_labels=None,
                         report: ReportParams = ReportParams()) -> pd.DataFrame:
    """Geometry-only viewpoints over the whole proxy surface (what a photogrammetrist flies: every
    surface at the building distance, reconstruction overlaps).

    vertices (V, 3) float64 LOCAL m, faces (F, 3) int; every view at params.distance_m (the building
    distance) from its surface with report.geometric_forward_overlap / geometric_side_overlap (80 % /
    70 %), aimed along -n of the cell's smoothed normal. Faces are binned by orientation
    (`orientation_bins`); within a bin, one site-wide grid in the camera frame of the bin's mean normal
    -- strip spacing across x sample spacing along x strip spacing in depth -- cuts the surface into
    cells, so the views scale with the surface area (noisy canopy patches share cells instead of
    getting a strip each). A cell holding at least a quarter of a cell's area of surface gets one view
    at s + d n (s the area-weighted centroid of its faces, n their area-weighted normal); the surface of
    thinner cells is inside the neighbours' footprints. face_labels (F,) planner codes (optional) only
    fill the `class` column (majority class by area). Cells whose view pitch is outside the gimbal range
    get no view. Returns the internal viewpoint table (kind "surface", target_id = cell id,
    building_id -1, strip_id/strip_order along the grid rows of a bin and depth layer, capture by
    `columns.strip_capture`).
    """
    vertices, faces, labels = _check_mesh(vertices, faces, face_labels)
    d = params.distance_m
    strip_sp, sample_sp = strip_spacings(d, camera, report.geometric_forward_overlap, report.geometric_side_overlap)
    area, normal = face_areas_normals(vertices, faces)
    ok = area > 1e-12
    normal[~ok] = 0.0
    centroid = face_centroids(vertices, faces)
    bins = np.where(ok, orientation_bins(normal, sector_offset(normal[ok], area[ok])), -1)
    n_bins = int(np.sum(_RING_HEADINGS))

    # Camera frame of each bin's mean normal: right (across, horizontal) and up (along the strips).
    mean_n = np.zeros((n_bins, 3))
    np.add.at(mean_n, bins[ok], normal[ok] * area[ok, None])
    has = np.linalg.norm(mean_n, axis=1) > 1e-12
    mean_n[has] /= np.linalg.norm(mean_n[has], axis=1, keepdims=True)
    mean_n[~has] = (0.0, 0.0, 1.0)
    # The nadir cap flies north-south strips (yaw 0), not the heading of its mean normal's small tilt.
    mean_n[0] = (0.0, 0.0, 1.0)
    pitch_b, yaw_b = pitch_yaw_from_direction(-mean_n, fallback_yaw_deg=0.0)
    _, right_b, up_b = camera_basis(pitch_b, yaw_b)

    f = np.flatnonzero(ok)
    b = bins[f]
    ia = np.floor(np.einsum("ij,ij->i", centroid[f], right_b[b]) / strip_sp).astype(np.int64)
    it = np.floor(np.einsum("ij,ij->i", centroid[f], up_b[b]) / sample_sp).astype(np.int64)
    idp = np.floor(np.einsum("ij,ij->i", centroid[f], mean_n[b]) / strip_sp).astype(np.int64)
    cell = _group_ids(np.stack([b, ia, it, idp], axis=1)) if len(f) else np.zeros(0, dtype=np.int64)
    n_cells = int(cell.max()) + 1 if len(cell) else 0
    if n_cells == 0:
        return _empty_table()

    w = area[f]
    cell_area = np.bincount(cell, w, n_cells)
    s = np.stack([np.bincount(cell, w * centroid[f, k], n_cells) for k in range(3)], axis=1) / cell_area[:, None]
    n = np.stack([np.bincount(cell, w * normal[f, k], n_cells) for k in range(3)], axis=1)
    n_len = np.linalg.norm(n, axis=1)
    key = np.zeros((n_cells, 4), dtype=np.int64)
    key[cell] = np.stack([b, ia, it, idp], axis=1)
    cell_bin = key[:, 0]
    codes = np.unique(labels)
    by_class = np.stack([np.bincount(cell, w * (labels[f] == c), n_cells) for c in codes], axis=1)
    cell_code = codes[np.argmax(by_class, axis=1)]

    keep = (cell_area >= _MIN_CELL_FILL * strip_sp * sample_sp) & (n_len > 1e-9)
    n[keep] /= n_len[keep, None]
    pitch, yaw = pitch_yaw_from_direction(-n[keep], fallback_yaw_deg=yaw_b[cell_bin[keep]]) if keep.any() \
        else (np.zeros(0), np.zeros(0))
    nadir = np.degrees(np.arccos(np.clip(n[keep, 2], -1.0, 1.0))) <= params.nadir_tolerance_deg
    pitch = np.where(nadir, -90.0, pitch)
    yaw = np.where(nadir, yaw_b[cell_bin[keep]], yaw)
    in_gimbal = (pitch >= camera.gimbal_pitch_min_deg) & (pitch <= camera.gimbal_pitch_max_deg)
    idx = np.flatnonzero(keep)[in_gimbal]
    pitch, yaw = pitch[in_gimbal], yaw[in_gimbal]
    if len(idx) == 0:
        return _empty_table()
    n_sel = n[idx]
    n_sel = np.where(nadir[in_gimbal][:, None], np.array([0.0, 0.0, 1.0]), n_sel)
    samples = s[idx]
    positions = samples + d * n_sel

    # Strips: the cells of one bin, across index and depth layer, consecutive along the strip.
    row_key = key[idx][:, [0, 1, 3]]
    it_sel = key[idx, 2]
    order = np.lexsort((it_sel, row_key[:, 2], row_key[:, 1], row_key[:, 0]))
    rk, it_o = row_key[order], it_sel[order]
    same_row = np.r_[False, np.all(rk[1:] == rk[:-1], axis=1)]
    contiguous = same_row & (np.r_[0, np.diff(it_o)] <= 1)
    strip = np.cumsum(~contiguous) - 1
    first = np.flatnonzero(~contiguous)
    strip_order = np.arange(len(order)) - first[strip]
    m = len(order)
    o = order
    return pd.DataFrame({
        "view_id": np.arange(m, dtype=np.int64), "x": positions[o, 0], "y": positions[o, 1], "z": positions[o, 2],
        "pitch_deg": pitch[o], "yaw_deg": yaw[o], "target_x": samples[o, 0], "target_y": samples[o, 1],
        "target_z": samples[o, 2], "target_nx": n_sel[o, 0], "target_ny": n_sel[o, 1], "target_nz": n_sel[o, 2],
        "class": _class_names(cell_code[idx][o]), "kind": np.full(m, "surface", dtype=object),
        "gsd_m": np.full(m, float(gsd_from_distance(d, camera))), "strip_id": strip.astype(np.int64),
        "strip_order": strip_order.astype(np.int64), "target_id": idx[o].astype(np.int64),
        "building_id": np.full(m, -1, dtype=np.int64), "distance_m": np.full(m, d),
        "capture": strip_capture(strip, pitch[o], yaw[o]),
    })[list(VIEW_COLUMNS)]


def oblique_scoring_params(params: ViewpointParams, report: ReportParams) -> ViewpointParams:
    """The viewpoint parameters the oblique baseline is scored with: every class at its own flying
    distance (report.oblique_altitude_m), so d_max = d_max_factor x that altitude. Scored at the building
    distance its views would all lie beyond d_max (coverage 0 by construction); this way its coverage
    says how completely it reconstructs the site at its coarser GSD (compare the GSD rows)."""
    alt = report.oblique_altitude_m
    return dataclasses.replace(params, distance_m=alt, building_multiplier=1.0, ground_multiplier=1.0,
                               vegetation_multiplier=1.0, water_multiplier=1.0)


def site_ground_z(vertices, faces, face_labels=None) -> float:
    """Ground level of the site (m, LOCAL z): area-weighted median z of the ground-labelled faces, or the
    5th percentile of the vertex heights when no face is labelled ground."""
    vertices, faces, labels = _check_mesh(vertices, faces, face_labels)
    ground = labels == GROUND
    if not ground.any():
        return float(np.percentile(vertices[:, 2], 5.0))
    area = face_areas(vertices, faces[ground])
    z = face_centroids(vertices, faces[ground])[:, 2]
    srt = np.argsort(z)
    cum = np.cumsum(area[srt])
    return float(z[srt][np.searchsorted(cum, 0.5 * cum[-1])])


def oblique_viewpoints(vertices, faces, report: ReportParams = ReportParams(),
                       params: ViewpointParams = ViewpointParams(), camera: CameraParams = CameraParams(),
                       face_labels=None, raycaster: MeshRaycaster | None = None) -> pd.DataFrame:
    """Oblique-photogrammetry baseline: station grid at report.oblique_altitude_m above the site's
    ground (`site_ground_z`), five photos per station.

    Stations are spaced by the nadir footprint at that altitude with params.side_overlap across
    (x, east) and params.forward_overlap along the rows (y, north), centred on the mesh's x/y extent
    (ceil(extent / spacing) + 1 per axis). Each station takes the nadir photo (yaw = row heading) and
    four obliques tilted report.oblique_tilt_deg from nadir towards yaw 0/90/180/270. Rows alternate
    direction (lawnmower); each row is one flight strip (strip_order runs over stations x 5 photos).
    The optical axis is cast on the mesh (`raycaster`, built when None) for target_x/y/z, the target
    normal and the class (face_labels); distance_m is the altitude above ground.
    """
    vertices, faces, labels = _check_mesh(vertices, faces, face_labels)
    alt = report.oblique_altitude_m
    z = site_ground_z(vertices, faces, face_labels) + alt
    strip_sp, sample_sp = strip_spacings(alt, camera, params.forward_overlap, params.side_overlap)
    lo, hi = vertices[:, :2].min(axis=0), vertices[:, :2].max(axis=0)
    ext = hi - lo
    nx = int(math.ceil(ext[0] / strip_sp - 1e-9)) + 1
    ny = int(math.ceil(ext[1] / sample_sp - 1e-9)) + 1
    xs = lo[0] + (ext[0] - (nx - 1) * strip_sp) / 2 + np.arange(nx) * strip_sp
    ys = lo[1] + (ext[1] - (ny - 1) * sample_sp) / 2 + np.arange(ny) * sample_sp
    col, row = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    # Lawnmower: odd columns fly south.
    row = np.where(col % 2 == 1, ny - 1 - row, row)
    col, row = col.ravel(), row.ravel()
    heading = np.where(col % 2 == 1, 180.0, 0.0)
    tilt = report.oblique_tilt_deg
    pitch = np.stack([np.full(len(col), -90.0)] + [np.full(len(col), tilt - 90.0)] * 4, axis=1)
    yaw = np.stack([heading, np.zeros(len(col)), np.full(len(col), 90.0), np.full(len(col), 180.0),
                    np.full(len(col), 270.0)], axis=1)
    m = pitch.size
    station = np.repeat(np.arange(len(col)), 5)
    pos = np.stack([xs[col], ys[row], np.full(len(col), z)], axis=1)[station]
    pitch, yaw = pitch.ravel(), np.mod(yaw.ravel(), 360.0)
    strip = col[station].astype(np.int64)
    order_in_col = np.repeat(np.arange(len(col)) - np.repeat(np.arange(nx) * ny, ny), 5)
    strip_order = order_in_col * 5 + np.tile(np.arange(5), len(col))

    rc = raycaster if raycaster is not None else MeshRaycaster(vertices, faces)
    axis, _, _ = camera_basis(pitch, yaw)
    # The raycaster's scene directly: the hit primitive gives the class and normal of the target.
    hit = rc.scene.cast_rays(o3d.core.Tensor(np.hstack([pos, axis]).astype(np.float32)))
    t = hit["t_hit"].numpy().astype(np.float64)
    prim = hit["primitive_ids"].numpy().astype(np.int64)
    seen = np.isfinite(t)
    target = np.where(seen[:, None], pos + np.where(seen, t, 0.0)[:, None] * axis, pos)
    nrm = face_cross(vertices, faces[np.where(seen, prim, 0)])
    nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-12)
    nrm = np.where(seen[:, None], nrm, -axis)
    code = np.where(seen, labels[np.where(seen, prim, 0)], UNCLASSIFIED)
    return pd.DataFrame({
        "view_id": np.arange(m, dtype=np.int64), "x": pos[:, 0], "y": pos[:, 1], "z": pos[:, 2],
        "pitch_deg": pitch, "yaw_deg": yaw, "target_x": target[:, 0], "target_y": target[:, 1],
        "target_z": target[:, 2], "target_nx": nrm[:, 0], "target_ny": nrm[:, 1], "target_nz": nrm[:, 2],
        "class": _class_names(code), "kind": np.full(m, "surface", dtype=object),
        "gsd_m": np.full(m, float(gsd_from_distance(alt, camera))), "strip_id": strip,
        "strip_order": strip_order.astype(np.int64), "target_id": np.full(m, -1, dtype=np.int64),
        "building_id": np.full(m, -1, dtype=np.int64), "distance_m": np.full(m, alt),
        "capture": strip_capture(strip, pitch, yaw),
    })[list(VIEW_COLUMNS)]


def baseline_views(kind: str, vertices, faces, face_labels, params, collider,
                   raycaster: MeshRaycaster | None = None) -> tuple[pd.DataFrame, int]:
    """The final views of a comparison baseline: its viewpoints (`geometric_viewpoints` or
    `oblique_viewpoints`) checked against the safety shell like the plan's (§3.5.1), dropped ones removed.

    kind: one of BASELINE_KINDS; vertices (V, 3) LOCAL m, faces (F, 3), face_labels (F,) evaluation
    labels; params: `PlanParams` (viewpoints, camera, report, safety are used — never the route, so
    a route change leaves a baseline's views and their evaluation as they are); collider: the
    `ShellCollider` of the site. Returns (views kept, number of views generated).
    """
    if kind == "geometric":
        views = geometric_viewpoints(vertices, faces, params.viewpoints, params.camera, face_labels=face_labels,
                                     report=params.report)
    elif kind == "oblique":
        views = oblique_viewpoints(vertices, faces, params.report, params.viewpoints, params.camera,
                                   face_labels=face_labels,
                                   raycaster=raycaster if raycaster is not None else MeshRaycaster(vertices, faces))
    else:
        raise InputError(f"baseline {kind!r}: expected one of {list(BASELINE_KINDS)}")
    safe = adjust_viewpoints(views, collider, params.safety)
    return safe[safe["safety_status"] != "dropped"].reset_index(drop=True), len(views)


def baseline_scoring_params(kind: str, params: ViewpointParams, report: ReportParams) -> ViewpointParams:
    """The viewpoint parameters a baseline's views are evaluated with: the plan's, except the oblique
    flight, scored at its own distance (`oblique_scoring_params`)."""
    return oblique_scoring_params(params, report) if kind == "oblique" else params
