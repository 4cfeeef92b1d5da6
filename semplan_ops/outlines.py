"""Outlines of non-building plane segments (§3.4.1, "Non-Building Area Photography Target Extraction").

For each non-building plane segment the faces are projected onto the fitted plane, the projected point
set is triangulated (Delaunay) and its metric alpha shape (triangles with circumradius <= alpha, holes
kept) is taken as the segment's polygon; Douglas–Peucker then removes the jagged contour and the
polygon is lifted back to 3D on the plane. All coordinates are in the LOCAL metric frame (metres).

Plane frame convention (shared with `targets`): for a unit normal n, `plane_frame` gives in-plane unit
axes u, v with (u, v, n) right-handed; a 2D point (x, y) of a plane n.p + d = 0 lifts to
p = o + x u + y v with o a point of the plane. A ring that is counter-clockwise in (x, y) is therefore
counter-clockwise seen from the side n points to.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import shapely
from scipy.spatial import Delaunay, QhullError

from semplan_ops.labels import CLASS_NAMES, GROUND, UNCLASSIFIED, VEGETATION, WATER
from semplan_ops.params import TargetParams

#: Classes that get an outline here (buildings go through Polyfit, unclassified gets no target).
OUTLINE_CLASSES = (GROUND, VEGETATION, WATER)

#: Columns of the `terrain_polygons` table, in order.
TERRAIN_POLYGON_COLUMNS = ("polygon_id", "segment_id", "class", "nx", "ny", "nz", "d", "geometry", "area_m2")

#: Planes whose normal is within 10 degrees of horizontal (|n_z| < sin 10 deg) are "near-vertical":
#: their side is taken from the mean face normal instead of n_z >= 0.
_NEAR_VERTICAL_NZ = float(np.sin(np.radians(10.0)))

#: Segments with at most this many faces skip the Delaunay/alpha-shape path (convex hull instead).
_HULL_MAX_FACES = 2

#: Triangles with less area than this (m^2) are numerically flat and ignored.
_FLAT_TRIANGLE_M2 = 1e-12

_SEGMENT_COLUMNS = ("segment_id", "nx", "ny", "nz", "d", "area", "cx", "cy", "cz")


_CLASS_NAME_ARRAY = np.array([CLASS_NAMES.get(c, "unclassified") for c in range(max(CLASS_NAMES) + 1)], dtype=object)


class OutlineError(ValueError):
    """Inputs of the outline stage are inconsistent; the message says which array and what to pass."""


def plane_frame(normals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """In-plane unit axes (u, v), each (K, 3), for unit normals (K, 3), with (u, v, n) right-handed.

    u is horizontal (ez x n) unless the plane is within ~25 degrees of horizontal, where u is the
    projection of ex (east) onto the plane, so ground outlines keep x ~ east, y ~ north.
    """
    n = np.atleast_2d(np.asarray(normals, dtype=np.float64))
    flat = np.abs(n[:, 2]) > 0.9
    ex = np.array([1.0, 0.0, 0.0])
    u_flat = ex - n[:, [0]] * n
    u_steep = np.cross(np.array([0.0, 0.0, 1.0]), n)
    u = np.where(flat[:, None], u_flat, u_steep)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    v = np.cross(n, u)
    return u, v


def circumradii(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Circumradius (T,) m and area (T,) m^2 of 2D triangles given corners a, b, c, each (T, 2).

    R = |ab| |bc| |ca| / (4 area); flat triangles get R = inf.
    """
    la = np.linalg.norm(b - c, axis=1)
    lb = np.linalg.norm(c - a, axis=1)
    lc = np.linalg.norm(a - b, axis=1)
    ab, ac = b - a, c - a
    area = 0.5 * np.abs(ab[:, 0] * ac[:, 1] - ab[:, 1] * ac[:, 0])
    with np.errstate(divide="ignore", invalid="ignore"):
        r = np.where(area > _FLAT_TRIANGLE_M2, la * lb * lc / (4.0 * area), np.inf)
    return r, area


def _kept_triangles(pts: np.ndarray, owner: np.ndarray, alpha_m: float, cover=None, cover_owner=None):
    """Delaunay triangles (T, 3, 2) of points pts (N, 2) that belong to the alpha shape, and their
    owner (T,). A triangle is kept when its three points share one owner and either its
    circumradius is <= alpha_m or its centroid lies inside a `cover` triangle (M, 3, 2) of that owner."""
    try:
        simplices = Delaunay(pts).simplices
    except QhullError:
        # All points collinear: no 2D area to outline.
        return np.empty((0, 3, 2)), np.empty(0, np.int64)
    tri_owner = owner[simplices[:, 0]]
    same = (owner[simplices[:, 1]] == tri_owner) & (owner[simplices[:, 2]] == tri_owner)
    tri = pts[simplices]
    r, area = circumradii(tri[:, 0], tri[:, 1], tri[:, 2])
    candidate = same & (area > _FLAT_TRIANGLE_M2)
    keep = candidate & (r <= alpha_m)
    if cover is not None and len(cover):
        rest = np.flatnonzero(candidate & ~keep)
        if len(rest):
            tree = shapely.STRtree(shapely.polygons(cover))
            hit, face = tree.query(shapely.points(tri[rest].mean(axis=1)), predicate="within")
            hit = hit[cover_owner[face] == tri_owner[rest[hit]]]
            keep[rest[hit]] = True
    return tri[keep], tri_owner[keep]


def _union(tris: np.ndarray):
    """Union of non-overlapping triangles (T, 3, 2): Delaunay triangles form a valid coverage, so
    the fast coverage union applies."""
    if not len(tris):
        return shapely.Polygon()
    region = shapely.coverage_union_all(shapely.polygons(tris))
    if not region.is_valid:
        region = shapely.make_valid(region, method="structure", keep_collapsed=False)
    return region


def alpha_shape(points: np.ndarray, alpha_m: float, cover: np.ndarray | None = None):
    """Metric alpha shape of 2D points (N, 2), metres: union of the Delaunay triangles whose
    circumradius is <= alpha_m (holes kept). Returns a shapely Polygon or MultiPolygon (empty
    Polygon when no triangle survives).

    cover: optional (M, 3, 2) triangles known to belong to the region (the projected faces); a
    Delaunay triangle whose centroid lies inside one of them is kept whatever its circumradius, so
    mesh triangles coarser than alpha do not open false holes.
    """
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise OutlineError(f"alpha_shape: points must be (N, 2), got shape {pts.shape}")
    if not np.isfinite(alpha_m) or alpha_m <= 0:
        raise OutlineError(f"alpha_shape: alpha_m = {alpha_m} must be a positive number of metres")
    pts = np.unique(pts, axis=0)
    if len(pts) < 3:
        return shapely.Polygon()
    cover = None if cover is None else np.asarray(cover, dtype=np.float64).reshape(-1, 3, 2)
    tris, _ = _kept_triangles(pts, np.zeros(len(pts), np.int64), alpha_m, cover,
                              None if cover is None else np.zeros(len(cover), np.int64))
    return _union(tris)


def _densify_edges(p2: np.ndarray, edges: np.ndarray, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """Points (M, 2) inserted along edges (E, 2) of 2D vertices p2 at <= spacing m, excluding
    endpoints, and the edge (M,) each comes from."""
    a, b = p2[edges[:, 0]], p2[edges[:, 1]]
    length = np.linalg.norm(b - a, axis=1)
    n_extra = np.maximum(np.ceil(length / spacing).astype(np.int64) - 1, 0)
    edge = np.repeat(np.arange(len(edges)), n_extra)
    k = np.arange(len(edge)) - np.repeat(np.cumsum(n_extra) - n_extra, n_extra) + 1
    t = k / (n_extra[edge] + 1.0)
    return a[edge] + t[:, None] * (b[edge] - a[edge]), edge


def _shelf_offsets(lo: np.ndarray, hi: np.ndarray, gap: float) -> np.ndarray:
    """Offsets (K, 2) that move K boxes [lo, hi] (each (K, 2)) into rows of a roughly square
    layout, at least `gap` apart."""
    size = hi - lo + gap
    width = max(np.sqrt((size[:, 0] * size[:, 1]).sum()), size[:, 0].max())
    end = np.cumsum(size[:, 0])
    row = np.floor((end - size[:, 0]) / width).astype(np.int64)
    row = np.unique(row, return_inverse=True)[1].ravel()
    row_start = np.flatnonzero(np.r_[True, row[1:] != row[:-1]])
    x = end - size[:, 0] - (end - size[:, 0])[row_start][row]
    row_height = np.maximum.reduceat(size[:, 1], row_start)
    y = (np.cumsum(row_height) - row_height)[row]
    return np.stack([x, y], axis=1) - lo


def face_outlines(points2d: np.ndarray, faces: np.ndarray, face_owner: np.ndarray, alpha_m: float):
    """Alpha-shape outlines of groups of triangles, each group projected to its own plane (§3.4.1).

    points2d (P, 2) projected vertices, m, each used by one group only; faces (F, 3) indices into
    points2d; face_owner (F,) int group id per face. The point set of a group is its vertices plus
    points along its boundary edges (edges of one face) at <= alpha spacing, so long boundary edges
    keep the alpha shape closed; its projected faces are the `cover` of `alpha_shape`, so coarse
    interior triangles (circumradius > alpha/2) stay filled. All groups are triangulated together:
    each group is shifted into its own tile of one layout, tiles more than 2 alpha apart (so no
    triangle of a group's own alpha shape is disturbed), and triangles mixing groups are dropped.

    Returns (parts (Q,) shapely Polygons in plane coordinates, owner (Q,) int64 group of each part).
    """
    faces = np.asarray(faces, dtype=np.int64)
    face_owner = np.asarray(face_owner, dtype=np.int64)
    if not len(faces):
        return np.empty(0, dtype=object), np.empty(0, np.int64)
    point_owner = np.zeros(len(points2d), np.int64)
    point_owner[faces.ravel()] = np.repeat(face_owner, 3)
    half_edges = np.sort(faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    # Integer keys a * P + b: a 1D unique is much faster than np.unique(axis=0).
    keys, uses = np.unique(half_edges[:, 0] * len(points2d) + half_edges[:, 1], return_counts=True)
    edges = np.stack([keys // len(points2d), keys % len(points2d)], axis=1)
    # Only boundary edges (one face) need extra points: the cover keeps coarse interiors filled.
    edges = edges[uses == 1]
    extra, extra_edge = _densify_edges(points2d, edges, alpha_m)
    used = np.unique(faces)
    pts = np.vstack([points2d[used], extra])
    owner = np.r_[point_owner[used], point_owner[edges[extra_edge, 0]]]

    groups, owner = np.unique(owner, return_inverse=True)
    owner = owner.ravel()
    lo = np.full((len(groups), 2), np.inf)
    hi = np.full((len(groups), 2), -np.inf)
    np.minimum.at(lo, owner, pts)
    np.maximum.at(hi, owner, pts)
    tri = points2d[faces]
    r_face, a_face = circumradii(tri[:, 0], tri[:, 1], tri[:, 2])
    shift = _shelf_offsets(lo, hi, gap=2.5 * alpha_m)
    group_of_face = np.searchsorted(groups, face_owner)
    # Only faces coarser than the alpha scale can hold Delaunay triangles with circumradius > alpha.
    coarse = (a_face > _FLAT_TRIANGLE_M2) & (r_face > 0.5 * alpha_m)
    tris, _ = _kept_triangles(pts + shift[owner], owner, alpha_m,
                              (tri + shift[group_of_face][:, None, :])[coarse], group_of_face[coarse])
    if not len(tris):
        return np.empty(0, dtype=object), np.empty(0, np.int64)
    parts = shapely.get_parts(_union(tris))
    # Each part lies in one tile: find its group from any of its vertices' tile, then shift it back.
    tiles = shapely.STRtree(shapely.box(lo[:, 0] + shift[:, 0] - 1e-6, lo[:, 1] + shift[:, 1] - 1e-6,
                                        hi[:, 0] + shift[:, 0] + 1e-6, hi[:, 1] + shift[:, 1] + 1e-6))
    part_idx, tile = tiles.query(shapely.point_on_surface(parts), predicate="within")
    part_group = np.full(len(parts), -1, np.int64)
    part_group[part_idx] = tile
    parts, part_group = parts[part_group >= 0], part_group[part_group >= 0]
    xy, idx = shapely.get_coordinates(parts, return_index=True)
    parts = shapely.set_coordinates(parts, xy - shift[part_group[idx]])
    return parts, groups[part_group]


def _check_inputs(vertices, faces, face_segment, segments, face_labels):
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    if vertices.ndim != 2 or vertices.shape[1] != 3:
        raise OutlineError(f"terrain_polygons: vertices must be (V, 3), got {vertices.shape}")
    if faces.ndim != 2 or faces.shape[1] != 3:
        raise OutlineError(f"terrain_polygons: faces must be (F, 3), got {faces.shape}")
    if len(faces) and (faces.min() < 0 or faces.max() >= len(vertices)):
        raise OutlineError(f"terrain_polygons: face indices must be in [0, {len(vertices)}), "
                           f"got [{faces.min()}, {faces.max()}]")
    face_segment = np.asarray(face_segment, dtype=np.int64)
    face_labels = np.asarray(face_labels, dtype=np.int64)
    for name, arr in (("face_segment", face_segment), ("face_labels", face_labels)):
        if arr.shape != (len(faces),):
            raise OutlineError(f"terrain_polygons: {name} must be ({len(faces)},) like faces, got {arr.shape}")
    missing = [c for c in _SEGMENT_COLUMNS if c not in segments.columns]
    if missing:
        raise OutlineError(f"terrain_polygons: segments table lacks columns {missing}; "
                           "pass PlaneSegments.table()")
    seg_ids = segments["segment_id"].to_numpy(np.int64)
    if len(faces) and (face_segment.min() < 0 or not np.isin(np.unique(face_segment), seg_ids).all()):
        raise OutlineError("terrain_polygons: face_segment holds ids missing from segments['segment_id']")
    if face_labels.size and (face_labels.min() < 0 or face_labels.max() > max(CLASS_NAMES)):
        raise OutlineError(f"terrain_polygons: face_labels must be planner codes 0..{max(CLASS_NAMES)}")
    return vertices, faces, face_segment, face_labels


def _empty_table() -> pd.DataFrame:
    return pd.DataFrame({
        "polygon_id": np.empty(0, np.int64), "segment_id": np.empty(0, np.int64),
        "class": pd.Series([], dtype=object), "nx": np.empty(0), "ny": np.empty(0), "nz": np.empty(0),
        "d": np.empty(0), "geometry": pd.Series([], dtype=object), "area_m2": np.empty(0),
    })


def simplify_outlines(geoms, tolerance_m: float, min_area_m2: float):
    """Douglas–Peucker simplification of 2D (multi)polygons (N,) and removal of small pieces.

    Each outline is simplified with tolerance_m (m, topology preserved, so holes stay inside their
    shell), split into its polygon parts, and holes and parts smaller than min_area_m2 (m^2) are
    dropped. Returns (parts (P,) shapely Polygons, owner (P,) int64 index into geoms).
    """
    geoms = np.asarray(geoms, dtype=object)
    if tolerance_m > 0:
        geoms = shapely.simplify(geoms, tolerance_m, preserve_topology=True)
    parts, idx = shapely.get_parts(geoms, return_index=True)
    is_poly = shapely.get_type_id(parts) == shapely.GeometryType.POLYGON
    parts, idx = parts[is_poly], idx[is_poly].astype(np.int64)
    if not len(parts):
        return parts, idx
    rings, ring_part = shapely.get_rings(parts, return_index=True)
    first = np.r_[True, ring_part[1:] != ring_part[:-1]]
    xy, ring_of = shapely.get_coordinates(rings, return_index=True)
    same = ring_of[1:] == ring_of[:-1]
    shoelace = xy[:-1, 0] * xy[1:, 1] - xy[1:, 0] * xy[:-1, 1]
    ring_area = 0.5 * np.abs(np.bincount(ring_of[1:][same], weights=shoelace[same], minlength=len(rings)))
    keep_ring = first | (ring_area >= min_area_m2)
    # Every part keeps its shell, so the rebuilt array lines up with `parts`.
    parts = shapely.polygons(rings[keep_ring], indices=ring_part[keep_ring])
    ok = shapely.area(parts) >= max(min_area_m2, _FLAT_TRIANGLE_M2)
    return parts[ok], idx[ok]


def terrain_polygons(vertices, faces, face_segment, segments: pd.DataFrame, face_labels,
                     params: TargetParams = TargetParams()) -> pd.DataFrame:
    """Polygon outline of every non-building plane segment (§3.4.1).

    vertices (V, 3) float64 LOCAL m; faces (F, 3) int; face_segment (F,) segment ids; segments the
    `PlaneSegments.table()` DataFrame (segment_id, nx, ny, nz, d, area, r, g, b, face_count, cx, cy,
    cz); face_labels (F,) planner class codes (labels.py).

    A segment's class is the area majority of its faces' labels; only ground, vegetation and water
    segments are outlined. The plane normal is oriented n_z >= 0, except for near-vertical planes
    (within 10 degrees of vertical) which take the side of their area-weighted mean face normal.
    Segments with area < params.point_target_max_area_m2 or at most two faces get the convex hull of
    their projected vertices (they become point targets; no triangulation needed); the others get
    the alpha shape (alpha = params.alpha_m) of their projected, edge-densified vertices, simplified
    by Douglas–Peucker (params.simplify_tolerance_m) with holes and pieces smaller than
    tolerance^2 dropped. A segment whose outline has several pieces gives several rows.

    Returns a DataFrame with columns polygon_id (int64), segment_id (int64), class (str), nx, ny, nz
    (unit plane normal), d (plane n.p + d = 0, m), geometry (WKB Polygon Z with holes, LOCAL m, on
    the plane, exterior counter-clockwise seen from the normal side), area_m2 (planar area, m^2).
    """
    vertices, faces, face_segment, face_labels = _check_inputs(vertices, faces, face_segment, segments,
                                                               face_labels)
    seg = segments.sort_values("segment_id").reset_index(drop=True)
    seg_ids = seg["segment_id"].to_numpy(np.int64)
    k = len(seg)
    if k == 0 or len(faces) == 0:
        return _empty_table()
    row = np.searchsorted(seg_ids, face_segment)

    tri = vertices[faces]
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    face_area = 0.5 * np.linalg.norm(cross, axis=1)
    n_codes = max(CLASS_NAMES) + 1
    votes = np.bincount(row * n_codes + face_labels, weights=face_area, minlength=k * n_codes)
    seg_class = votes.reshape(k, n_codes).argmax(axis=1)
    seg_class[votes.reshape(k, n_codes).sum(axis=1) <= 0] = UNCLASSIFIED

    # Orient the plane normal: up for ground-like planes, outward (mean face normal) for steep ones.
    n = seg[["nx", "ny", "nz"]].to_numpy(np.float64)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    d = seg["d"].to_numpy(np.float64).copy()
    mean_normal = np.stack([np.bincount(row, weights=0.5 * cross[:, i], minlength=k) for i in range(3)], 1)
    side = np.where(np.abs(n[:, 2]) >= _NEAR_VERTICAL_NZ, n[:, 2], np.einsum("ij,ij->i", n, mean_normal))
    flip = side < 0
    n[flip] *= -1.0
    d[flip] *= -1.0
    centroid = seg[["cx", "cy", "cz"]].to_numpy(np.float64)
    origin = centroid - (np.einsum("ij,ij->i", n, centroid) + d)[:, None] * n
    u, v = plane_frame(n)

    wanted = np.isin(seg_class, OUTLINE_CLASSES)
    face_sel = np.flatnonzero(wanted[row])
    if not len(face_sel):
        return _empty_table()
    fr = row[face_sel]
    area = seg["area"].to_numpy(np.float64)
    face_count = np.bincount(row, minlength=k)
    hull_seg = wanted & ((area < params.point_target_max_area_m2) | (face_count <= _HULL_MAX_FACES))
    alpha_seg = wanted & ~hull_seg

    geoms, owners = [], []
    hull_faces = face_sel[hull_seg[fr]]
    if len(hull_faces):
        hull_faces = hull_faces[np.argsort(row[hull_faces], kind="stable")]
        hr = row[hull_faces]
        rel = tri[hull_faces] - origin[hr][:, None, :]
        corners2d = np.stack([np.einsum("fcj,fj->fc", rel, u[hr]), np.einsum("fcj,fj->fc", rel, v[hr])], axis=-1)
        hull_owner, hull_index = np.unique(np.repeat(hr, 3), return_inverse=True)
        hulls = shapely.convex_hull(shapely.multipoints(corners2d.reshape(-1, 2), indices=hull_index))
        is_poly = (shapely.get_type_id(hulls) == shapely.GeometryType.POLYGON) & (shapely.area(hulls) > 0)
        geoms.append(hulls[is_poly])
        owners.append(hull_owner[is_poly])

    alpha_faces = face_sel[alpha_seg[fr]]
    if len(alpha_faces):
        # One plane per (segment, vertex): a vertex shared by two segments is projected onto each.
        ar = row[alpha_faces]
        keys, corner = np.unique(np.repeat(ar, 3) * len(vertices) + faces[alpha_faces].ravel(), return_inverse=True)
        pr, pv = keys // len(vertices), keys % len(vertices)
        rel = vertices[pv] - origin[pr]
        pts2d = np.stack([np.einsum("ij,ij->i", rel, u[pr]), np.einsum("ij,ij->i", rel, v[pr])], axis=1)
        outlines, outline_owner = face_outlines(pts2d, corner.reshape(-1, 3), ar, params.alpha_m)
        parts, part_idx = simplify_outlines(outlines, params.simplify_tolerance_m, params.simplify_tolerance_m ** 2)
        geoms.append(parts)
        owners.append(outline_owner[part_idx])

    geoms = np.concatenate(geoms) if geoms else np.empty(0, dtype=object)
    owners = np.concatenate(owners).astype(np.int64) if owners else np.empty(0, np.int64)
    if not len(geoms):
        return _empty_table()
    order = np.argsort(owners, kind="stable")
    geoms, owners = shapely.orient_polygons(geoms[order], exterior_cw=False), owners[order]
    area_m2 = shapely.area(geoms)

    # Lift to 3D: p = o + x u + y v on the (oriented) plane.
    xy, idx = shapely.get_coordinates(geoms, return_index=True)
    o = owners[idx]
    xyz = origin[o] + xy[:, :1] * u[o] + xy[:, 1:] * v[o]
    geoms3 = shapely.set_coordinates(shapely.force_3d(geoms), xyz)

    return pd.DataFrame({
        "polygon_id": np.arange(len(geoms3), dtype=np.int64),
        "segment_id": seg_ids[owners],
        "class": pd.Series(_CLASS_NAME_ARRAY[seg_class[owners]], dtype=object),
        "nx": n[owners, 0], "ny": n[owners, 1], "nz": n[owners, 2],
        "d": d[owners],
        "geometry": pd.Series(list(shapely.to_wkb(geoms3, output_dimension=3)), dtype=object),
        "area_m2": area_m2.astype(np.float64),
    })
