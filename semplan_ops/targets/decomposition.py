"""Photography target decomposition (§3.4.1, "Photography Target Decomposition and Processing").

Building models (Polyfit polygons) give surface targets (their faces) and line targets (edges shared
by two non-coplanar faces of the same model, normal = normalised sum of the two face normals).
Non-building polygons smaller than `point_target_max_area_m2` give point targets at their centroid;
larger ones give a surface target and line targets along their boundary (exterior and holes), all
with the polygon's plane normal. Geometry is WKB in the LOCAL metric frame (metres).

Rule for targets nothing can photograph: a target whose normal points more than 30 degrees below the
horizon (n_z < -0.5) is dropped — the camera would have to be below it. This removes a building
model's bottom face and the wall/bottom edges at ground level, whose summed normal
(wall + (0, 0, -1)) points into the ground at 45 degrees.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import shapely
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from semplan_ops.core.geometry import plane_axes, unit_normals
from semplan_ops.core.params import TargetParams
from semplan_ops.core.errors import InputError

#: Columns of the `photo_targets` table, in order.
TARGET_COLUMNS = ("target_id", "kind", "class", "geometry", "nx", "ny", "nz", "area_m2", "length_m",
                  "building_id", "source_id")

#: Targets with a normal more than 30 degrees below the horizon (n_z < -sin 30 deg) are dropped.
MIN_TARGET_NZ = -0.5

#: Two faces whose normals are within this angle share no real edge (a split of one plane).
COPLANAR_DEG = 1.0

#: Model vertices closer than this (m) are the same vertex (Polyfit faces are written one by one).
SNAP_M = 1e-3

_BUILDING_COLUMNS = ("building_id", "face_id", "vertices", "nx", "ny", "nz")
_TERRAIN_COLUMNS = ("polygon_id", "class", "nx", "ny", "nz", "d", "geometry", "area_m2")


def _require(df: pd.DataFrame, columns, name: str) -> None:
    missing = [c for c in columns if c not in df.columns]
    if missing:
        raise InputError(f"photo_targets: {name} lacks columns {missing}; it has {list(df.columns)}")


def lengths_3d(geoms) -> np.ndarray:
    """3D length (N,) m of LineString Z geometries (shapely's length ignores z)."""
    geoms = np.asarray(geoms, dtype=object)
    xyz, idx = shapely.get_coordinates(geoms, include_z=True, return_index=True)
    same = idx[1:] == idx[:-1]
    seg = np.linalg.norm(np.diff(xyz, axis=0), axis=1)
    return np.bincount(idx[1:][same], weights=seg[same], minlength=len(geoms))


def planar_areas_centroids(polys, normals: np.ndarray, d: np.ndarray | None = None):
    """Area (N,) m^2 and 3D centroid (N, 3) of planar Polygon Z (N,) with unit normals (N, 3).

    Each polygon is projected into its plane frame (core.geometry.plane_axes); the centroid is lifted
    back onto the plane n.p + d = 0 (d (N,) m; when None, the plane through the polygon's mean vertex).
    """
    polys = np.asarray(polys, dtype=object)
    u, v = plane_axes(normals)
    xyz, idx = shapely.get_coordinates(polys, include_z=True, return_index=True)
    xy = np.stack([np.einsum("ij,ij->i", xyz, u[idx]), np.einsum("ij,ij->i", xyz, v[idx])], axis=1)
    flat = shapely.set_coordinates(shapely.force_2d(polys), xy)
    c2 = shapely.get_coordinates(shapely.centroid(flat))
    if d is None:
        counts = np.bincount(idx, minlength=len(polys))
        mean = np.stack([np.bincount(idx, weights=xyz[:, i], minlength=len(polys)) for i in range(3)], 1)
        d = -np.einsum("ij,ij->i", normals, mean / np.maximum(counts, 1)[:, None])
    centroid = c2[:, :1] * u + c2[:, 1:] * v - np.asarray(d, dtype=np.float64)[:, None] * normals
    return shapely.area(flat), centroid


def _ragged_xyz(series: pd.Series) -> tuple[np.ndarray, np.ndarray]:
    """Flatten a column of vertex lists into coords (N, 3) and per-row counts (F,)."""
    rings = [np.asarray(np.stack(list(v)) if len(v) else np.empty((0, 3)), dtype=np.float64).reshape(-1, 3)
             for v in series]
    counts = np.array([len(r) for r in rings], dtype=np.int64)
    coords = np.concatenate(rings) if rings else np.empty((0, 3))
    return coords, counts


def _snap(coords: np.ndarray, tol: float) -> np.ndarray:
    """Vertex id (N,) per coordinate: points within tol (m, transitively) share an id."""
    pairs = cKDTree(coords).query_pairs(tol, output_type="ndarray")
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(len(coords),) * 2)
    return connected_components(graph, directed=False)[1]


def _table(kind, cls, geoms, normals, area, length, building_id, source_id) -> pd.DataFrame:
    n = len(geoms)
    return pd.DataFrame({
        "kind": pd.Series(np.full(n, kind, dtype=object), dtype=object),
        "class": pd.Series(np.asarray(cls, dtype=object), dtype=object),
        "geometry": pd.Series(list(shapely.to_wkb(np.asarray(geoms, dtype=object), output_dimension=3)),
                              dtype=object),
        "nx": normals[:, 0].astype(np.float64), "ny": normals[:, 1].astype(np.float64),
        "nz": normals[:, 2].astype(np.float64),
        "area_m2": np.asarray(area, dtype=np.float64), "length_m": np.asarray(length, dtype=np.float64),
        "building_id": np.asarray(building_id, dtype=np.int64), "source_id": np.asarray(source_id, dtype=np.int64),
    })


def _empty() -> pd.DataFrame:
    return _table("surface", [], np.empty(0, object), np.empty((0, 3)), [], [], [], [])


def building_targets(building_polygons: pd.DataFrame) -> pd.DataFrame:
    """Surface and line targets of Polyfit building models (columns of `photo_targets` but target_id).

    building_polygons: building_id, face_id, vertices (list of [x, y, z], LOCAL m), nx, ny, nz
    (outward unit normal). Surfaces: every face with n_z >= MIN_TARGET_NZ. Lines: edges shared by
    exactly two faces of one model whose normals differ by more than COPLANAR_DEG, merged into one
    LineString Z per face pair (one per edge if the pair's edges are not contiguous), normal =
    normalised sum of the two face normals, kept when its n_z >= MIN_TARGET_NZ; source_id is the
    first face's face_id. Vertices closer than SNAP_M are one vertex.
    """
    if not len(building_polygons):
        return _empty()
    _require(building_polygons, _BUILDING_COLUMNS, "building_polygons")
    bp = building_polygons.reset_index(drop=True)
    normals = unit_normals(bp[["nx", "ny", "nz"]].to_numpy(np.float64).reshape(-1, 3), "photo_targets: building_polygons")
    coords, counts = _ragged_xyz(bp["vertices"])
    if (counts < 3).any():
        bad = bp.loc[counts < 3, "face_id"].tolist()[:5]
        raise InputError(f"photo_targets: building_polygons faces {bad} have fewer than 3 vertices")
    if not np.isfinite(coords).all():
        raise InputError("photo_targets: building_polygons vertices contain NaN or inf")
    building = bp["building_id"].to_numpy(np.int64)
    face_id = bp["face_id"].to_numpy(np.int64)
    owner = np.repeat(np.arange(len(bp)), counts)

    vid = _snap(coords, SNAP_M)
    coords = coords[np.unique(vid, return_index=True)[1]][vid]
    polys = shapely.polygons(shapely.linearrings(coords, indices=owner))
    area, _ = planar_areas_centroids(polys, normals)
    up = normals[:, 2] >= MIN_TARGET_NZ
    surfaces = _table("surface", np.full(up.sum(), "building", dtype=object), polys[up], normals[up],
                      area[up], np.zeros(up.sum()), building[up], face_id[up])

    # Edges (i, i+1 mod k) of every face, keyed by (building, sorted vertex ids).
    start = np.cumsum(counts) - counts
    nxt = np.arange(len(coords)) + 1
    last = start + counts - 1
    nxt[last] = start
    a, b = vid, vid[nxt]
    keys = np.stack([building[owner], np.minimum(a, b), np.maximum(a, b)], axis=1)
    _, inverse, n_use = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.ravel()
    shared = np.flatnonzero(n_use[inverse] == 2)
    shared = shared[np.argsort(inverse[shared], kind="stable")]
    first, second = shared[0::2], shared[1::2]
    f1, f2 = owner[first], owner[second]
    cos = np.einsum("ij,ij->i", normals[f1], normals[f2])
    real = (f1 != f2) & (cos < np.cos(np.radians(COPLANAR_DEG)))
    first, f1, f2 = first[real], f1[real], f2[real]
    lo, hi = np.minimum(f1, f2), np.maximum(f1, f2)
    summed = normals[lo] + normals[hi]
    norm = np.linalg.norm(summed, axis=1)
    line_n = summed / np.where(norm > 1e-9, norm, 1.0)[:, None]
    ok = (norm > 1e-9) & (line_n[:, 2] >= MIN_TARGET_NZ)
    first, lo, hi, line_n = first[ok], lo[ok], hi[ok], line_n[ok]
    if not len(first):
        return surfaces

    # One LineString per face pair: the pair's edges all lie on the crease line, so when they are
    # contiguous (total length = span along the crease) they form one segment, min to max.
    pair_keys, pair = np.unique(np.stack([lo, hi], axis=1), axis=0, return_inverse=True)
    pair = pair.ravel()
    n_pairs = len(pair_keys)
    p0, p1 = coords[first], coords[nxt[first]]
    crease = np.cross(normals[pair_keys[:, 0]], normals[pair_keys[:, 1]])
    crease /= np.linalg.norm(crease, axis=1, keepdims=True)
    ends = np.concatenate([p0, p1])
    end_pair = np.concatenate([pair, pair])
    t = np.einsum("ij,ij->i", ends, crease[end_pair])
    by_t = np.lexsort((t, end_pair))
    group_start = np.flatnonzero(np.r_[True, end_pair[by_t][1:] != end_pair[by_t][:-1]])
    group_end = np.r_[group_start[1:], len(by_t)] - 1
    span = t[by_t[group_end]] - t[by_t[group_start]]
    total = np.bincount(pair, weights=np.linalg.norm(p1 - p0, axis=1), minlength=n_pairs)
    contiguous = np.abs(total - span) <= SNAP_M * (1 + np.bincount(pair, minlength=n_pairs))
    whole = np.stack([ends[by_t[group_start]], ends[by_t[group_end]]], axis=1)[contiguous]
    split = ~contiguous[pair]
    line_xyz = np.concatenate([whole, np.stack([p0[split], p1[split]], axis=1)])
    line_pair = np.concatenate([np.flatnonzero(contiguous), pair[split]])
    lines = shapely.linestrings(line_xyz)
    pair_n = np.zeros((n_pairs, 3))
    pair_n[pair] = line_n
    pf1 = pair_keys[line_pair, 0]
    line_targets = _table("line", np.full(len(lines), "building", dtype=object), lines, pair_n[line_pair],
                          np.zeros(len(lines)), lengths_3d(lines), building[pf1], face_id[pf1])
    return pd.concat([surfaces, line_targets], ignore_index=True)


def terrain_targets(terrain_polygons: pd.DataFrame, params: TargetParams = TargetParams()) -> pd.DataFrame:
    """Point, surface and line targets of non-building polygons (columns of `photo_targets` but target_id).

    terrain_polygons: the `outlines.terrain_polygons` table. Polygons with area_m2 <
    params.point_target_max_area_m2 (vegetation: vegetation_point_target_max_area_m2) -> one point
    target at the planar centroid (area_m2 = the polygon's area); others -> a surface target and, with
    params.terrain_line_targets (the paper's rule), one line target per boundary ring (exterior and
    holes). All take the polygon's plane normal; building_id is -1, source_id the polygon_id.
    """
    if not len(terrain_polygons):
        return _empty()
    _require(terrain_polygons, _TERRAIN_COLUMNS, "terrain_polygons")
    tp = terrain_polygons.reset_index(drop=True)
    try:
        polys = shapely.from_wkb(tp["geometry"].to_numpy())
    except shapely.errors.GEOSException as exc:
        raise InputError(f"photo_targets: terrain_polygons geometry is not valid WKB: {exc}") from exc
    if not (shapely.get_type_id(polys) == shapely.GeometryType.POLYGON).all():
        raise InputError("photo_targets: terrain_polygons geometry must be Polygon Z, one per row")
    normals = unit_normals(tp[["nx", "ny", "nz"]].to_numpy(np.float64).reshape(-1, 3), "photo_targets: terrain_polygons")
    area = tp["area_m2"].to_numpy(np.float64)
    cls = tp["class"].to_numpy(object)
    pid = tp["polygon_id"].to_numpy(np.int64)
    none = np.full(len(tp), -1, dtype=np.int64)

    visible = normals[:, 2] >= MIN_TARGET_NZ
    threshold = np.where(cls == "vegetation", params.vegetation_point_target_max_area_m2,
                         params.point_target_max_area_m2)
    small = visible & (area < threshold)
    _, centroid = planar_areas_centroids(polys[small], normals[small], tp["d"].to_numpy(np.float64)[small])
    points = _table("point", cls[small], shapely.points(centroid), normals[small], area[small],
                    np.zeros(small.sum()), none[small], pid[small])

    big = visible & ~small
    surfaces = _table("surface", cls[big], polys[big], normals[big], area[big], np.zeros(big.sum()),
                      none[big], pid[big])
    if not params.terrain_line_targets:
        return pd.concat([surfaces, points], ignore_index=True)
    rings, ring_owner = shapely.get_rings(polys[big], return_index=True)
    xyz, idx = shapely.get_coordinates(rings, include_z=True, return_index=True)
    lines = shapely.linestrings(xyz, indices=idx)
    owner = np.flatnonzero(big)[ring_owner]
    boundary = _table("line", cls[owner], lines, normals[owner], np.zeros(len(lines)), lengths_3d(lines),
                      none[owner], pid[owner])
    return pd.concat([surfaces, boundary, points], ignore_index=True)


def photo_targets(building_polygons: pd.DataFrame, terrain_polygons: pd.DataFrame,
                  params: TargetParams = TargetParams()) -> pd.DataFrame:
    """All photography targets of a site (§3.4.1): building surfaces and crease lines, terrain
    surfaces, boundary lines and point targets, in that order.

    building_polygons: Polyfit table (building_id, face_id, vertices, nx, ny, nz, area);
    terrain_polygons: `outlines.terrain_polygons` table. Either may be empty, even without columns
    (e.g. a site without buildings gives terrain targets only).

    Returns a DataFrame with columns target_id (int64, 0..T-1), kind ("point" | "line" | "surface"),
    class (str), geometry (WKB Point Z / LineString Z / Polygon Z, LOCAL m), nx, ny, nz (unit normal),
    area_m2 (surface area; for a point target the area it stands for; 0 for lines), length_m (3D
    length of line targets, m; 0 otherwise), building_id (int64, -1 for non-building), source_id
    (int64: face_id of building targets — the first face for a crease line — or polygon_id).
    Targets with n_z < MIN_TARGET_NZ (facing more than 30 degrees down) are dropped.
    """
    out = pd.concat([building_targets(building_polygons), terrain_targets(terrain_polygons, params)],
                    ignore_index=True)
    out.insert(0, "target_id", np.arange(len(out), dtype=np.int64))
    return out[list(TARGET_COLUMNS)]
