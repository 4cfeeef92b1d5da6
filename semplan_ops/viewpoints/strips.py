"""Multi-resolution viewpoints (paper §3.4.2): flight strips on surface and line targets, greedy
reconstructability-driven views for point targets, and the merged viewpoint table.

Strip geometry (landscape camera, roll 0): the image WIDTH runs across the strips and the image HEIGHT
along them, so structural lines are (1 - side_overlap) * GSD * width_px apart and samples along a line
(1 - forward_overlap) * GSD * height_px apart. With roll fixed at 0 the camera's right vector is
horizontal; on tilted surfaces it therefore fixes the strip direction (lines run along the image's up
vector projected on the surface). Surfaces within `nadir_tolerance_deg` of horizontal are flown nadir
(pitch -90) where the heading is free: there the strip direction is chosen among the polygon's edge
directions and its minimum rotated rectangle's axes to minimise the number of strips, and the yaw is the
strip heading.

Placement rule (what the analytic counts in the tests use), in the plane frame (a across, t along):
- across extent W of the polygon: n_lines = ceil(W / strip_spacing) + 1 lines, centred on the extent,
  so the outer lines lie at most strip_spacing / 2 OUTSIDE the outline and the polygon's edges are
  imaged by two strips like its interior (with ceil(W / spacing) lines inside the outline, a narrow
  wall gets a single strip and its H stays below 1.3); a small patch (narrower than strip_spacing / 2
  and not longer than sample_spacing) gets one centred line, i.e. one view at its centre (two lines
  would both lie outside it, doubling the images of every small terrain patch);
- each line flies wherever the polygon comes within strip_spacing / 2 of it across: the line is
  clipped to the polygon swept by +-strip_spacing / 2 across (exact Minkowski sum with that segment);
  every piece of the clip (holes and concavities cut a line into pieces) is its own flight strip;
- a piece of length L gets m = max(1, ceil(L / sample_spacing)) samples, centred on the piece (the
  first and last lie at most sample_spacing / 2 inside its ends). Samples thus never leave the
  polygon, so no view is placed below the foot of a wall; with the footprint larger than the spacing
  every point of the polygon is still inside some image.
Line targets get one strip of samples along the straight segment between their end points, spaced and
placed like a strip piece. A view is s + d n looking along -n (Eq. 6).
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import scipy.sparse as sp
import shapely

from semplan_ops.viewpoints.columns import (CAPTURE_DISTANCE, CAPTURE_STOP, VIEW_COLUMNS, VIEWPOINT_OUTPUT_COLUMNS,
                                            strip_capture)
from semplan_ops.viewpoints.camera import footprint_m, gsd_from_distance, pitch_yaw_from_direction, plane_view_pose
from semplan_ops.core.geometry import plane_axes, polygon_in_plane, unit_normals
from semplan_ops.targets.decomposition import TARGET_COLUMNS as PHOTO_TARGET_COLUMNS
from semplan_ops.core.labels import PHOTO_CLASSES
from semplan_ops.core.params import CameraParams, SafetyParams, ViewpointParams
from semplan_ops.viewpoints.coverage import (class_d_max, csr_to_csc, h_deficit, initial_gains, refresh_terms,
                                             surface_reconstructability, take_view)
from semplan_ops.viewpoints.reconstructability import MeshRaycaster, ViewGains, reconstructability, visibility
from semplan_ops.viewpoints.strip_gaps import gap_candidates, strip_gaps
from semplan_ops.core.errors import InputError, ParameterError

#: Photo-target columns the viewpoint stage reads (targets.decomposition.TARGET_COLUMNS but `source_id`).
TARGET_COLUMNS: tuple[str, ...] = tuple(c for c in PHOTO_TARGET_COLUMNS if c != "source_id")
#: Tolerance when dividing an extent by a spacing, so an exact multiple does not round up.
_CEIL_EPS = 1e-9
#: H values closer than this are equal (the pruning test compares H before and after a removal).
_H_EPS = 1e-9
#: The pruning tests a removal on this many samples with the least H margin first, then on the rest.
_PRUNE_FIRST_ROWS = 64
#: The pruning sums each sample's H up to this x its cap, and exactly only where a removal test needs it.
_PRUNE_BOUND_FACTOR = 2.0

__all__ = ["VIEW_COLUMNS", "VIEWPOINT_OUTPUT_COLUMNS", "CAPTURE_STOP", "CAPTURE_DISTANCE", "strip_capture",
           "InputError", "strip_spacings", "surface_strips", "line_strip",
           "point_candidates", "select_point_views", "class_viewpoints", "prune_redundant_strips", "merge_viewpoints"]


def strip_spacings(distance_m: float, camera: CameraParams, forward_overlap: float,
                   side_overlap: float) -> tuple[float, float]:
    """(strip_spacing_m, sample_spacing_m) at a photography distance (m): (1 - w_overlap) GSD pixels_w
    between structural lines and (1 - h_overlap) GSD pixels_h between samples along a line."""
    width_m, height_m = footprint_m(float(distance_m), camera)
    return float((1.0 - side_overlap) * width_m), float((1.0 - forward_overlap) * height_m)


def _centred(start: np.ndarray, length: np.ndarray, spacing: float):
    """Samples on pieces [start, start + length]: max(1, ceil(L / spacing)), centred -> (piece, pos, order)."""
    count = np.maximum(1, np.ceil(length / spacing - _CEIL_EPS).astype(np.int64))
    piece = np.repeat(np.arange(len(start)), count)
    first = np.cumsum(count) - count
    order = np.arange(count.sum()) - np.repeat(first, count)
    pos = start[piece] + (length[piece] - (count[piece] - 1) * spacing) / 2 + order * spacing
    return piece, pos, order


def _empty_strips() -> dict:
    z3 = np.zeros((0, 3))
    zi = np.zeros(0, dtype=np.int64)
    return {"samples": z3, "positions": z3, "pitch_deg": np.zeros(0), "yaw_deg": np.zeros(0), "strip": zi,
            "order": zi, "n_strips": 0, "strip_direction": np.full(3, np.nan)}


def _swept_across(poly, half: float):
    """Minkowski sum of a (Multi)Polygon in (a, t) coordinates with the segment [-half, half] x {0}:
    both end translates plus the parallelogram swept by every ring edge."""
    rings = shapely.get_rings(shapely.get_parts(poly))
    shift = np.array([half, 0.0])
    pieces = [shapely.transform(poly, lambda c: c - shift), shapely.transform(poly, lambda c: c + shift)]
    for ring in rings:
        c = np.asarray(ring.coords)
        p, q = c[:-1], c[1:]
        quads = np.stack([p - shift, q - shift, q + shift, p + shift, p - shift], axis=1)
        sweep = shapely.polygons(quads)
        pieces.extend(sweep[shapely.area(sweep) > 0])
    return shapely.union_all(pieces)


def line_pieces(rot, a_lines: np.ndarray, spacing: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The pieces of the flight lines a = a_lines (k,) (along t) over a 2D polygon `rot` given in (a, t)
    coordinates, m: each line is clipped to the polygon swept by +-spacing/2 across (`_swept_across`).
    Returns (line (P,) index into a_lines, t0 (P,), t1 (P,)) of the pieces, sorted by line then t0."""
    _, tmin, _, tmax = rot.bounds
    k = len(a_lines)
    lines = shapely.linestrings(np.stack([np.stack([a_lines, np.full(k, tmin - 1)], 1),
                                          np.stack([a_lines, np.full(k, tmax + 1)], 1)], axis=1))
    parts, line_idx = shapely.get_parts(shapely.intersection(lines, _swept_across(rot, spacing / 2)),
                                        return_index=True)
    keep = (shapely.get_type_id(parts) == 1) & (shapely.length(parts) > 0)
    parts, line_idx = parts[keep], line_idx[keep]
    if len(parts) == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0), np.zeros(0)
    b = shapely.bounds(parts)
    srt = np.lexsort((b[:, 1], line_idx))
    return line_idx[srt], b[srt, 1], b[srt, 3]


def surface_strips(polygon, normal, distance_m: float, camera: CameraParams = CameraParams(),
                   forward_overlap: float = 0.65, side_overlap: float = 0.5,
                   nadir_tolerance_deg: float = 5.0) -> dict:
    """Flight strips and viewpoints on one planar surface target.

    polygon: shapely Polygon Z (LOCAL m, holes allowed; vertices are projected on the plane through
    their mean with unit `normal` (3,)); distance_m: photography distance d. Returns a dict with
    samples (M, 3), positions (M, 3) = samples + d n, pitch_deg (M,), yaw_deg (M,), strip (M,) int
    (0-based, local to this target), order (M,) int (sample order along its strip), n_strips,
    strip_direction (3,) unit, strip_spacing_m, sample_spacing_m, in_gimbal (False: the required pitch
    is outside the gimbal range and no views are made, e.g. the underside of a building model).
    """
    n = unit_normals(normal, "surface target")
    strip_sp, sample_sp = strip_spacings(distance_m, camera, forward_overlap, side_overlap)
    nadir, pitch, yaw, axis, ok = plane_view_pose(n, camera, nadir_tolerance_deg)
    out = _empty_strips()
    out.update(strip_spacing_m=strip_sp, sample_spacing_m=sample_sp, in_gimbal=ok)
    if not ok or polygon is None or polygon.is_empty:
        return out
    poly2, ext2, centre, e1, e2 = polygon_in_plane(polygon, n)
    if poly2.area <= 0:
        return out
    if nadir:
        # Candidate strip directions: every outline edge and the minimum rotated rectangle's axes.
        rect = np.asarray(shapely.minimum_rotated_rectangle(poly2).exterior.coords)
        edges = np.vstack([np.diff(ext2, axis=0), np.diff(rect, axis=0)])
        edges = edges[np.linalg.norm(edges, axis=1) > 1e-6]
        ang = np.unique(np.round(np.mod(np.arctan2(edges[:, 1], edges[:, 0]), np.pi), 9))
        t2s = np.stack([np.cos(ang), np.sin(ang)], axis=1)
        a2s = np.stack([-t2s[:, 1], t2s[:, 0]], axis=1)
        width = np.ptp(ext2 @ a2s.T, axis=0)
        n_lines = np.maximum(1, np.ceil(width / strip_sp - _CEIL_EPS))
        best = np.lexsort((ang, width, n_lines))[0]
        t2 = t2s[best]
    else:
        t2 = np.array([axis @ e1, axis @ e2])
        t2 /= np.linalg.norm(t2)
    a2 = np.array([-t2[1], t2[0]])
    rot = shapely.transform(poly2, lambda c: np.stack([c @ a2, c @ t2], axis=1))
    amin, tmin, amax, tmax = rot.bounds
    width = amax - amin
    small = width <= strip_sp / 2 and tmax - tmin <= sample_sp
    k = 1 if small else int(np.ceil(width / strip_sp - _CEIL_EPS)) + 1
    a_lines = amin + (width - (k - 1) * strip_sp) / 2 + np.arange(k) * strip_sp
    li, t0, t1 = line_pieces(rot, a_lines, strip_sp)
    if len(li) == 0:
        return out
    a_piece = a_lines[li]
    piece, t_pos, order = _centred(t0, t1 - t0, sample_sp)
    t3 = t2[0] * e1 + t2[1] * e2
    a3 = a2[0] * e1 + a2[1] * e2
    samples = centre + a_piece[piece, None] * a3 + t_pos[:, None] * t3
    if nadir:
        heading = math.degrees(math.atan2(t3[0], t3[1]))
        p, y = pitch_yaw_from_direction(np.array([[0.0, 0.0, -1.0]]), fallback_yaw_deg=heading)
        pitch, yaw = float(p[0]), float(y[0])
    m = len(samples)
    out.update(samples=samples, positions=samples + distance_m * n, pitch_deg=np.full(m, pitch),
               yaw_deg=np.full(m, yaw), strip=piece.astype(np.int64), order=order.astype(np.int64),
               n_strips=len(a_piece), strip_direction=t3)
    return out


def line_strip(line, normal, distance_m: float, camera: CameraParams = CameraParams(),
               forward_overlap: float = 0.65, nadir_tolerance_deg: float = 5.0) -> dict:
    """One flight strip along a line target (shapely LineString Z, LOCAL m; a polyline or a closed
    boundary ring is followed by its 3D arc length) with unit `normal` (3,). Samples are placed along the
    arc length like a strip piece (ceil(L / sample_spacing), centred); nadir views head along the local
    segment. Same dict as `surface_strips` (strip all 0; strip_direction = first segment's direction)."""
    n = unit_normals(normal, "line target")
    _, sample_sp = strip_spacings(distance_m, camera, forward_overlap, 0.0)
    nadir, pitch, yaw, _, ok = plane_view_pose(n, camera, nadir_tolerance_deg)
    out = _empty_strips()
    out.update(strip_spacing_m=np.nan, sample_spacing_m=sample_sp, in_gimbal=ok)
    coords = np.asarray(line.coords, dtype=np.float64)
    if not ok or len(coords) < 2 or coords.shape[1] != 3:
        return out
    seg = np.diff(coords, axis=0)
    seg_len = np.linalg.norm(seg, axis=1)
    coords, seg, seg_len = np.vstack([coords[:1], coords[1:][seg_len > 0]]), seg[seg_len > 0], seg_len[seg_len > 0]
    if len(seg) == 0:
        return out
    arc = np.concatenate([[0.0], np.cumsum(seg_len)])
    _, pos, order = _centred(np.zeros(1), arc[-1:], sample_sp)
    k = np.clip(np.searchsorted(arc, pos, side="right") - 1, 0, len(seg) - 1)
    direction = seg[k] / seg_len[k, None]
    samples = coords[k] + (pos - arc[k])[:, None] * direction
    m = len(samples)
    if nadir:
        heading = np.degrees(np.arctan2(direction[:, 0], direction[:, 1]))
        p, y = pitch_yaw_from_direction(np.tile([0.0, 0.0, -1.0], (m, 1)), fallback_yaw_deg=heading)
    else:
        p, y = np.full(m, pitch), np.full(m, yaw)
    out.update(samples=samples, positions=samples + distance_m * n, pitch_deg=p, yaw_deg=y,
               strip=np.zeros(m, dtype=np.int64), order=order.astype(np.int64), n_strips=1,
               strip_direction=direction[0])
    return out


def point_candidates(samples, normals, distance_m, tilt_deg: float = 20.0,
                     camera: CameraParams = CameraParams()) -> dict:
    """Candidate views for point targets: Eq. (6) s + d n along -n, plus (tilt_deg > 0) four views on
    normals tilted by tilt_deg towards +-e1, +-e2 of the target plane, which give parallax where no
    other view sees the point.

    samples (P, 3), normals (P, 3) unit, distance_m scalar or (P,). Returns dict positions (C, 3),
    pitch_deg (C,), yaw_deg (C,), target (C,) index into the samples; candidates outside the gimbal
    pitch range are left out.
    """
    samples = np.asarray(samples, dtype=np.float64).reshape(-1, 3)
    normals = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    normals = normals / np.linalg.norm(normals, axis=1, keepdims=True)
    dist = np.broadcast_to(np.asarray(distance_m, dtype=np.float64), (len(samples),))
    dirs, owner = [normals], [np.arange(len(samples))]
    if tilt_deg > 0 and len(samples):
        e1, e2 = plane_axes(normals)
        c, s = math.cos(math.radians(tilt_deg)), math.sin(math.radians(tilt_deg))
        for side in (e1, -e1, e2, -e2):
            dirs.append(c * normals + s * side)
            owner.append(np.arange(len(samples)))
    dirs, owner = np.vstack(dirs), np.concatenate(owner)
    pitch, yaw = pitch_yaw_from_direction(-dirs) if len(dirs) else (np.zeros(0), np.zeros(0))
    ok = (pitch >= camera.gimbal_pitch_min_deg) & (pitch <= camera.gimbal_pitch_max_deg)
    return {"positions": samples[owner[ok]] + dist[owner[ok], None] * dirs[ok], "pitch_deg": pitch[ok],
            "yaw_deg": yaw[ok], "target": owner[ok]}


def select_point_views(samples, normals, areas, d_max, visible, positions, n_existing: int,
                       h_threshold: float = 1.3) -> tuple[np.ndarray, np.ndarray]:
    """Greedy choice of point-target views (Eq. 7) among candidate views.

    samples (S, 3) point-target samples, normals (S, 3), areas (S,) A_s m^2, d_max scalar or (S,) m;
    positions (E + C, 3): the E views already in the plan (surface/line) followed by C candidates;
    visible (S, E + C) CSR bool. Objective: the deficit E_H = sum_s A_s max(0, exp(H_T - H(s, V)) - 1);
    each step adds the candidate with the largest decrease of E_H (exact gains, kept up to date at the
    samples a chosen view sees: `coverage.take_view`, `coverage.refresh_terms`). H is a sum over view
    PAIRS, so a sample that no chosen view sees cannot gain from a single view: when the best decrease
    is 0, the candidate seeing the largest deficit of such samples (each seen by >= 2 remaining
    candidates) is taken as a seed, as the paper's E_H ranks it. Stops when neither gains (E_H cannot
    fall further). Returns (chosen candidate indices in [0, C) in order of choice, final H (S,)).
    """
    samples = np.asarray(samples, dtype=np.float64)
    normals = np.asarray(normals, dtype=np.float64)
    positions = np.asarray(positions, dtype=np.float64)
    areas = np.asarray(areas, dtype=np.float64)
    n_s, n_all = len(samples), len(positions)
    dmax = np.broadcast_to(np.asarray(d_max, dtype=np.float64), (n_s,)).copy()
    vis = sp.csr_matrix(visible, dtype=bool)
    vis.sort_indices()
    if vis.shape != (n_s, n_all):
        raise InputError(f"visible: expected shape ({n_s}, {n_all}), got {vis.shape}")
    selected = np.zeros(n_all, dtype=np.bool_)
    selected[:n_existing] = True
    # The deficit depends on min(H, H_T) only, so H is accumulated up to H_T (exact for the greedy).
    h = reconstructability(samples, normals, positions[:n_existing], vis[:, :n_existing], dmax,
                           h_cap=h_threshold) if n_existing else np.zeros(n_s)
    csc = vis.tocsc()
    col_ptr, col_idx = csc.indptr.astype(np.int64), csc.indices.astype(np.int64)
    row_ptr, row_idx = vis.indptr.astype(np.int64), vis.indices.astype(np.int64)
    to_csc = csr_to_csc(row_ptr, row_idx, col_ptr, col_idx)
    open_row = h < h_threshold  # satisfied samples gain nothing
    ps, term, gain = initial_gains(n_existing, col_ptr, col_idx, row_ptr, row_idx, selected, h, open_row, areas,
                                   samples, normals, positions, dmax, h_threshold)
    n_seen = np.asarray(vis[:, :n_existing].sum(axis=1)).ravel()
    n_cand = np.asarray(vis[:, n_existing:].sum(axis=1)).ravel()
    cand_vis = vis[:, n_existing:].tocsr().astype(np.float64)

    def seed_weight(rows):
        eligible = (n_seen[rows] == 0) & (n_cand[rows] >= 2)
        return np.where(eligible, areas[rows] * h_deficit(h[rows], h_threshold), 0.0)

    seed_w = seed_weight(np.arange(n_s))
    seed_score = cand_vis.T @ seed_w
    chosen = []
    while True:
        open_ = ~selected[n_existing:]
        if not open_.any():
            break
        score = np.where(open_, gain, -np.inf)
        c = int(np.argmax(score))
        if score[c] <= 1e-12:
            score = np.where(open_, seed_score, -np.inf)
            c = int(np.argmax(score))
            if score[c] <= 1e-12:
                break
        v = n_existing + c
        rows = take_view(v, n_existing, col_ptr, col_idx, row_ptr, row_idx, to_csc, selected, h, open_row, ps,
                         samples, normals, positions, dmax)
        chosen.append(c)
        old_w = seed_w[rows].copy()
        n_seen[rows] += 1
        n_cand[rows] -= 1
        seed_w[rows] = seed_weight(rows)
        seed_score += cand_vis[rows].T @ (seed_w[rows] - old_w)
        open_row[rows[h[rows] >= h_threshold]] = False
        refresh_terms(rows, n_existing, row_ptr, row_idx, to_csc, selected, h, open_row, areas, ps, term, gain,
                      h_threshold)
    return np.asarray(chosen, dtype=np.int64), h


def _check_targets(targets: pd.DataFrame) -> None:
    missing = [c for c in TARGET_COLUMNS if c not in targets.columns]
    if missing:
        raise InputError(f"photo targets: missing columns {missing}; expected {list(TARGET_COLUMNS)}")
    bad = ~targets["kind"].isin(("point", "line", "surface"))
    if bad.any():
        raise InputError(f"photo targets: kind must be point|line|surface, got {sorted(set(targets['kind'][bad]))}")


def _empty_views() -> pd.DataFrame:
    dtypes = {c: "float64" for c in VIEW_COLUMNS}
    dtypes.update({c: "int64" for c in ("view_id", "strip_id", "strip_order", "target_id", "building_id")})
    dtypes.update({"class": "object", "kind": "object", "capture": "object"})
    return pd.DataFrame({c: pd.Series(dtype=dtypes[c]) for c in VIEW_COLUMNS})


def _table(parts: list[dict]) -> pd.DataFrame:
    if not parts:
        return _empty_views()
    cat = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    df = pd.DataFrame({
        "view_id": np.arange(len(cat["x"]), dtype=np.int64), **{k: cat[k] for k in VIEW_COLUMNS[1:]}})
    return df.astype({c: "int64" for c in ("strip_id", "strip_order", "target_id", "building_id")})


def _rows(res: dict, n: np.ndarray, cls: str, kind: str, gsd: float, d: float, strip_offset: int,
          target_id: int, building_id: int) -> dict:
    m = len(res["samples"])
    return {"x": res["positions"][:, 0], "y": res["positions"][:, 1], "z": res["positions"][:, 2],
            "pitch_deg": res["pitch_deg"], "yaw_deg": res["yaw_deg"], "target_x": res["samples"][:, 0],
            "target_y": res["samples"][:, 1], "target_z": res["samples"][:, 2],
            "target_nx": np.full(m, n[0]), "target_ny": np.full(m, n[1]), "target_nz": np.full(m, n[2]),
            "class": np.full(m, cls, dtype=object), "kind": np.full(m, kind, dtype=object),
            "gsd_m": np.full(m, gsd), "strip_id": res["strip"] + strip_offset, "strip_order": res["order"],
            "target_id": np.full(m, target_id, dtype=np.int64),
            "building_id": np.full(m, building_id, dtype=np.int64), "distance_m": np.full(m, d),
            "capture": strip_capture(res["strip"], res["pitch_deg"], res["yaw_deg"])}


def class_viewpoints(targets: pd.DataFrame, cls: str, params: ViewpointParams = ViewpointParams(),
                     camera: CameraParams = CameraParams(), safety: SafetyParams | None = None) -> pd.DataFrame:
    """Strip viewpoints of one class's surface and line targets -> viewpoint table (VIEW_COLUMNS).

    targets: the photo_targets table (geometry = WKB, LOCAL m). The class flies at
    params.class_distance(cls) with GSD = gsd_from_distance of it. view_id and strip_id are local to this
    table (0-based, in target order). Targets whose view pitch is outside the gimbal range get no views;
    their count is in `df.attrs["skipped_out_of_gimbal"]`. With `safety`, building views are made where
    the safety shell can hold them (`hold_low_views`; count in `df.attrs["raised_low_views"]`). Raises
    ParameterError for an unknown class.
    """
    d = params.class_distance(cls)
    _check_targets(targets)
    df = _empty_views()
    df.attrs["skipped_out_of_gimbal"] = 0
    if cls not in params.classes:
        return df
    sel = targets[(targets["class"] == cls) & targets["kind"].isin(("surface", "line"))]
    gsd = float(gsd_from_distance(d, camera))
    geoms = shapely.from_wkb(sel["geometry"].to_numpy())
    normals = sel[["nx", "ny", "nz"]].to_numpy(dtype=np.float64)
    parts, offset, skipped = [], 0, 0
    for geom, n, kind, tid, bid in zip(geoms, normals, sel["kind"], sel["target_id"], sel["building_id"]):
        if kind == "surface":
            res = surface_strips(geom, n, d, camera, params.forward_overlap, params.side_overlap,
                                 params.nadir_tolerance_deg)
        else:
            res = line_strip(geom, n, d, camera, params.forward_overlap, params.nadir_tolerance_deg)
        skipped += not res["in_gimbal"]
        if len(res["samples"]) == 0:
            continue
        parts.append(_rows(res, unit_normals(n, f"target {tid}"), cls, kind, gsd, d, offset, int(tid), int(bid)))
        offset += int(res["strip"].max()) + 1
    df = _table(parts)
    df.attrs["skipped_out_of_gimbal"] = skipped
    if safety is not None and cls == "building":
        df = hold_low_views(df, targets, safety, camera)
    return df


def hold_low_views(views: pd.DataFrame, targets: pd.DataFrame, safety: SafetyParams,
                   camera: CameraParams = CameraParams()) -> pd.DataFrame:
    """Building views that the safety shell could not hold, made safe when they are made (issue 14).

    A facade view of Eq. (6) is as low as its sample; near the foot of a wall its 2 d_safe box reaches
    into the ground, and the safety step (§3.5.1) would have to rotate or drop it. Every building view
    lower than base + d_safe + cell_size_m (base = its building's lowest target vertex z, m; the DSM cell
    of the ground beside a wall can hold that much more) is rotated upwards about its sample in its
    vertical plane, keeping its distance, to that height (tilted down at its sample), unless that needs
    more than max_rotation_deg or a pitch outside the gimbal range (then the safety step decides).
    views: class_viewpoints table (LOCAL m). Returns a copy; attrs["raised_low_views"] = views raised.
    """
    out = views.copy()
    out.attrs["raised_low_views"] = 0
    bld = targets[targets["class"] == "building"]
    if not len(out) or not len(bld):
        return out
    geoms = shapely.from_wkb(bld["geometry"].to_numpy())
    zmin = np.array([shapely.get_coordinates(g, include_z=True)[:, 2].min() for g in geoms])
    base = pd.Series(zmin).groupby(bld["building_id"].to_numpy()).min()
    floor = out["building_id"].map(base).to_numpy(np.float64) + safety.d_safe + safety.cell_size_m
    pos = out[["x", "y", "z"]].to_numpy(np.float64)
    sample = out[["target_x", "target_y", "target_z"]].to_numpy(np.float64)
    offset = pos - sample
    dist = np.linalg.norm(offset, axis=1)
    horizontal = np.hypot(offset[:, 0], offset[:, 1])
    low = np.isfinite(floor) & (pos[:, 2] < floor) & (horizontal > 1e-9) & (dist > 0)
    need = np.where(low, (floor - sample[:, 2]) / np.where(dist > 0, dist, 1.0), 0.0)
    elev = np.arctan2(offset[:, 2], horizontal)
    new_elev = np.arcsin(np.clip(need, -1.0, 1.0))
    low &= (need < 1.0) & (np.degrees(new_elev - elev) <= safety.max_rotation_deg)
    if not low.any():
        return out
    u = offset[low, :2] / horizontal[low, None]
    new = sample[low] + np.column_stack([u * (dist[low] * np.cos(new_elev[low]))[:, None], dist[low] * np.sin(new_elev[low])])
    pitch, yaw = pitch_yaw_from_direction(sample[low] - new, out["yaw_deg"].to_numpy(np.float64)[low])
    ok = (pitch >= camera.gimbal_pitch_min_deg) & (pitch <= camera.gimbal_pitch_max_deg)
    idx = np.flatnonzero(low)[ok]
    out.loc[out.index[idx], ["x", "y", "z"]] = new[ok]
    out.loc[out.index[idx], "pitch_deg"] = pitch[ok]
    out.loc[out.index[idx], "yaw_deg"] = yaw[ok]
    out.attrs["raised_low_views"] = int(len(idx))
    return out


def _pair_distances_sq(a, b, rows, cols, chunk: int = 1 << 20) -> np.ndarray:
    """|a[rows] - b[cols]|^2 per pair, (P,), a chunk of pairs at a time: the (P, 3) differences of a big
    site's millions of visible pairs would be the step's peak (issue 18)."""
    out = np.empty(len(rows))
    for start in range(0, len(rows), chunk):
        rel = a[rows[start:start + chunk]] - b[cols[start:start + chunk]]
        out[start:start + chunk] = np.einsum("ij,ij->i", rel, rel)
    return out


def prune_redundant_strips(views: pd.DataFrame, samples, normals, raycaster: MeshRaycaster | None,
                           params: ViewpointParams = ViewpointParams(), camera: CameraParams = CameraParams()
                           ) -> pd.DataFrame:
    """Drop redundant building strips from the final safe views (beyond the paper; issue 16).

    The strips of adjacent facets, their crease lines and the views the safety steps moved overlap: much
    of a building is seen far above H_T. samples (S, 3) / unit normals (S, 3): points of the site surface
    to protect, LOCAL m (e.g. `evaluation.evaluate.surface_samples` of the proxy mesh, so what the
    evaluator scores and the building model leaves out is protected too). H uses every view of the table
    but the dropped ones (safety_status "dropped", if the column exists); each sample is protected at
    every class's d_max (d_max_factor x the class distance: the evaluator scores it at its own class's);
    H counts up to cap = params.prune_h_factor x H_T. Only building views are removed.
    In order of size (fewest views first, then strip_id), a whole building strip (class "building",
    strip_id >= 0) is removed when no sample it sees with H >= H_T loses any of its capped H; then, strip
    by strip, views are taken off its ends (lowest, then highest strip_order) under the same test, so a
    strip stays one contiguous run and the distance trigger of a strip flown on the move still fits it.
    Samples below H_T are not protected (the coverage closure that follows works on them); those at or
    above keep min(H, cap): the samples with H >= H_T stay the same and keep their margin up to the cap.
    views: internal viewpoint table (LOCAL m) with strip_order. Returns the kept rows (index reset);
    attrs pruned_strips, pruned_views."""
    out = views.reset_index(drop=True)
    active = np.ones(len(out), dtype=bool) if "safety_status" not in out.columns else \
        (out["safety_status"] != "dropped").to_numpy()
    cand = active & (out["class"] == "building").to_numpy() & (out["strip_id"].to_numpy() >= 0)
    pts = np.asarray(samples, dtype=np.float64).reshape(-1, 3)
    nrm = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    keep = active.copy()
    out.attrs.update(pruned_strips=0, pruned_views=0)
    if not len(pts) or not cand.any():
        return out
    # each sample is protected at every class's range: the evaluator scores it at its own class's
    ranges = np.unique([params.d_max_factor * params.class_distance(c) for c in params.classes])
    h_t = params.h_threshold
    cap = params.prune_h_factor * h_t
    pos = out[["x", "y", "z"]].to_numpy(np.float64)
    cols_of = np.flatnonzero(active)  # H counts the active views only; column k of vis is row cols_of[k]
    pos_a = pos[cols_of]
    # One visibility at the longest range: a pair within a shorter range is visible there too (the
    # frustum, front-side and sight-line tests do not depend on the range); row block g of vis is the
    # samples at ranges[g], keeping the pairs within it (the range test of `visibility`).
    far = visibility(pts, nrm, pos, out["pitch_deg"].to_numpy(), out["yaw_deg"].to_numpy(), raycaster, camera,
                     ranges[-1], params.ray_offset_m)[:, cols_of].tocoo()
    d2 = _pair_distances_sq(pts, pos_a, far.row, far.col)
    blocks = [sp.csr_matrix((np.ones(int(m.sum()), dtype=bool), (far.row[m], far.col[m])),
                            shape=(len(pts), len(cols_of))) for m in (d2 <= r * r for r in ranges)]
    vis = sp.vstack(blocks, format="csr")
    vis.sort_indices()
    dmax = np.repeat(ranges, len(pts))
    pts, nrm = np.tile(pts, (len(ranges), 1)), np.tile(nrm, (len(ranges), 1))
    # H is summed up to a bound above the cap (most samples of a dense plan reach it after a few of their
    # views): a sample that reaches it is followed by that lower bound, a removal test that passes on it
    # passes on the exact H, and one that fails sums the sample's H again, up to what the test needs.
    bound = _PRUNE_BOUND_FACTOR * cap
    h_all = reconstructability(pts, nrm, pos_a, vis, dmax, h_cap=bound)
    h0 = np.minimum(h_all, cap)
    # Only the protected samples are followed, by their H: a removal lowers it by the pairs of
    # the removed views (`ViewGains.loss`), so a test costs the removed views' pairs, not a new H.
    rows_p = np.flatnonzero(h0 >= h_t)
    gains = ViewGains(pts[rows_p], nrm[rows_p], pos_a, vis[rows_p], dmax[rows_p])
    h_now = h_all[rows_p]
    exact = h_now < bound
    h_floor = h0[rows_p] - _H_EPS
    by_col = gains.visible.tocsc()
    col_index = np.full(len(out), -1, dtype=np.int64)
    col_index[cols_of] = np.arange(len(cols_of))
    live = np.ones(len(cols_of), dtype=bool)
    removed = np.zeros(len(cols_of), dtype=bool)

    def resum(rows: np.ndarray, need: float) -> None:
        # H of the live views, summed up to need + bound: the test's need and a margin for later ones
        top = need + bound
        h_now[rows] = gains.h(rows, live, top)
        exact[rows] = h_now[rows] < top

    def removable(idx: np.ndarray) -> bool:
        c = col_index[idx]
        rows = by_col.indices[by_col.indptr[c[0]]:by_col.indptr[c[0] + 1]] if len(c) == 1 else \
            np.unique(np.concatenate([by_col.indices[by_col.indptr[k]:by_col.indptr[k + 1]] for k in c]))
        # min(H, cap) < h_floor <=> H < h_floor (h_floor < cap). The samples with the least margin come
        # first: most removals are refused, and a refusal shows on them.
        if len(rows) > _PRUNE_FIRST_ROWS:
            rows = rows[np.argpartition(h_now[rows] - h_floor[rows], _PRUNE_FIRST_ROWS)]
        h = np.empty(len(rows))
        removed[c] = True
        for lo, hi in ((0, min(_PRUNE_FIRST_ROWS, len(rows))), (min(_PRUNE_FIRST_ROWS, len(rows)), len(rows))):
            part = rows[lo:hi]
            loss = gains.loss(removed, part, live)
            h[lo:hi] = h_now[part] - loss
            redo = (h[lo:hi] < h_floor[part]) & ~exact[part]
            if redo.any():
                resum(part[redo], float(np.max(h_floor[part[redo]] + loss[redo])))
                h[lo:hi][redo] = h_now[part[redo]] - loss[redo]
            if (h[lo:hi] < h_floor[part]).any():
                removed[c] = False
                return False
        removed[c] = False
        h_now[rows] = h
        live[c] = False
        keep[idx] = False
        return True

    sid = out["strip_id"].to_numpy()
    order = out["strip_order"].to_numpy()
    idx = np.flatnonzero(cand)
    idx = idx[np.argsort(sid[idx], kind="stable")]
    keys, first = np.unique(sid[idx], return_index=True)
    members = dict(zip(keys.tolist(), np.split(idx, first[1:])))
    by_size = sorted(members, key=lambda k: (len(members[k]), k))
    pruned_strips = sum(removable(members[k]) for k in by_size)
    for k in by_size:
        run = members[k][keep[members[k]]]
        run = run[np.argsort(order[run], kind="stable")]
        lo, hi = 0, len(run) - 1
        while lo < hi and removable(run[lo:lo + 1]):
            lo += 1
        while hi > lo and removable(run[hi:hi + 1]):
            hi -= 1
    result = out[keep | ~active].reset_index(drop=True)
    result.attrs.update(pruned_strips=int(pruned_strips), pruned_views=int((cand & ~keep).sum()))
    return result


def merge_viewpoints(class_tables: dict[str, pd.DataFrame], targets: pd.DataFrame, raycaster: MeshRaycaster,
                     params: ViewpointParams = ViewpointParams(), camera: CameraParams = CameraParams(),
                     samples_per_m2: float = 1.0) -> tuple[pd.DataFrame, dict]:
    """Merge the per-class strip tables and add the point-target views chosen by `select_point_views`.

    class_tables: {class name: class_viewpoints table}; they are concatenated in PHOTO_CLASSES order and
    view_id / strip_id renumbered globally (strip ids stay distinct per strip). Point targets of the
    classes in params.classes are the samples of Eq. (7) with A_s = area_m2 and d_max = d_max_factor x
    class distance; H counts all strip views. The greedy runs twice: first over the candidates at the gaps
    of the sweeps (`strip_gaps.gap_candidates`, params.gap_candidates per target: the drone flies through
    them), then over Eq. (6)'s (`point_candidates`) for the deficit those leave. Visibility uses
    `raycaster` (the proxy mesh).
    Returns (viewpoint table, summary) with summary = {"counts": {class: {kind: n}}, "n_views",
    "reconstructability": {class: {"n_samples", "fraction_h_ok", "median_h_capped"}} over surface-target
    samples at samples_per_m2 (targets outside the gimbal range excluded), "point_targets":
    {"n", "candidates", "chosen", "on_sweeps" (chosen at sweep gaps), "fraction_h_ok"},
    "skipped_out_of_gimbal": {class: n}}.
    """
    unknown = [c for c in class_tables if c not in PHOTO_CLASSES]
    if unknown:
        raise ParameterError(f"merge_viewpoints: unknown class table {unknown[0]!r}; known: {list(PHOTO_CLASSES)}")
    _check_targets(targets)
    tables, strip_offset, skipped = [], 0, {}
    for cls in PHOTO_CLASSES:
        if cls not in class_tables:
            continue
        t = class_tables[cls].copy()
        if "capture" not in t.columns:
            t["capture"] = CAPTURE_STOP
        skipped[cls] = int(class_tables[cls].attrs.get("skipped_out_of_gimbal", 0))
        if len(t):
            t["strip_id"] = t["strip_id"] + strip_offset
            strip_offset = int(t["strip_id"].max()) + 1
            tables.append(t)
    views = pd.concat(tables, ignore_index=True) if tables else _empty_views()
    views = views[list(VIEW_COLUMNS)]

    pts = targets[(targets["kind"] == "point") & targets["class"].isin(params.classes)]
    chosen = np.zeros(0, dtype=np.int64)
    cand = {"positions": np.zeros((0, 3))}
    n_gap = 0
    h_pts = np.zeros(0)
    if len(pts):
        geoms = shapely.from_wkb(pts["geometry"].to_numpy())
        s_pts = shapely.get_coordinates(geoms, include_z=True)
        n_pts = pts[["nx", "ny", "nz"]].to_numpy(dtype=np.float64)
        n_pts /= np.linalg.norm(n_pts, axis=1, keepdims=True)
        cls_pts = pts["class"].to_numpy()
        dist = np.array([params.class_distance(c) for c in cls_pts])
        dmax = class_d_max(cls_pts, params)
        # first the poses on the sweeps' lines (no detour), then Eq. (6)'s for what those leave
        gaps = strip_gaps(views, params.sweep_classes)["positions"]
        on_sweep = gap_candidates(s_pts, n_pts, dist, dmax, gaps, params.gap_candidates, camera)
        eq6 = point_candidates(s_pts, n_pts, dist, params.point_tilt_deg, camera)
        eq6["distance_m"] = dist[eq6["target"]]
        cand = {k: np.concatenate([on_sweep[k], eq6[k]]) for k in ("positions", "pitch_deg", "yaw_deg", "target",
                                                                  "distance_m")}
        n_gap = len(on_sweep["positions"])
        pos = np.vstack([views[["x", "y", "z"]].to_numpy(), cand["positions"]])
        pitch = np.concatenate([views["pitch_deg"].to_numpy(), cand["pitch_deg"]])
        yaw = np.concatenate([views["yaw_deg"].to_numpy(), cand["yaw_deg"]])
        vis = visibility(s_pts, n_pts, pos, pitch, yaw, raycaster, camera, dmax, params.ray_offset_m).tocsc()
        area = pts["area_m2"].to_numpy(dtype=np.float64)
        n_v = len(views)
        first, _ = select_point_views(s_pts, n_pts, area, dmax, vis[:, :n_v + n_gap].tocsr(), pos[:n_v + n_gap],
                                      n_v, params.h_threshold)
        cols = np.r_[np.arange(n_v), n_v + first, np.arange(n_v + n_gap, len(pos))]
        then, h_pts = select_point_views(s_pts, n_pts, area, dmax, vis[:, cols].tocsr(), pos[cols],
                                         n_v + len(first), params.h_threshold)
        chosen = np.r_[first, n_gap + then]
        owner = cand["target"][chosen]
        pv = {"samples": s_pts[owner], "positions": cand["positions"][chosen],
              "pitch_deg": cand["pitch_deg"][chosen], "yaw_deg": cand["yaw_deg"][chosen],
              "strip": np.full(len(chosen), -1, dtype=np.int64), "order": np.full(len(chosen), -1, dtype=np.int64)}
        rows = _rows(pv, np.zeros(3), "", "point", 0.0, 0.0, 0, 0, 0)
        rows.update(target_nx=n_pts[owner, 0], target_ny=n_pts[owner, 1], target_nz=n_pts[owner, 2],
                    **{"class": cls_pts[owner].astype(object)},
                    gsd_m=gsd_from_distance(cand["distance_m"][chosen], camera), distance_m=cand["distance_m"][chosen],
                    target_id=pts["target_id"].to_numpy(dtype=np.int64)[owner],
                    building_id=pts["building_id"].to_numpy(dtype=np.int64)[owner])
        views = pd.concat([views, pd.DataFrame(rows)], ignore_index=True) if len(views) else pd.DataFrame(rows)
    views = views[list(VIEW_COLUMNS)].astype(
        {c: "int64" for c in ("strip_id", "strip_order", "target_id", "building_id")})
    views["view_id"] = np.arange(len(views), dtype=np.int64)

    counts = {c: {k: int(n) for k, n in g["kind"].value_counts().items()} for c, g in views.groupby("class")}
    summary = {"n_views": int(len(views)), "counts": counts, "skipped_out_of_gimbal": skipped,
               "point_targets": {"n": int(len(pts)), "candidates": int(len(cand["positions"])),
                                 "chosen": int(len(chosen)),
                                 "on_sweeps": int(np.sum(chosen < n_gap)),
                                 "fraction_h_ok": float(np.mean(h_pts >= params.h_threshold)) if len(h_pts) else None},
               "reconstructability": surface_reconstructability(views, targets, raycaster, params, camera,
                                                                samples_per_m2)}
    return views, summary
