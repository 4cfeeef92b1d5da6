"""`buildings.ply`: the lightweight polygonal building models (Polyfit or fallback) for MeshLab / CloudCompare.

Written in the INPUT frame as binary little-endian PLY of triangles: each building's vertices are shared
by all its faces (vertices of one building closer than `WELD_TOLERANCE_M` are one vertex), so a closed
model is watertight as written; per face `building_id`, `polygon_id` (the model face it triangulates) and
the building display colour and label. Each planar polygon is triangulated by ear clipping (mapbox_earcut)
in its own plane without new vertices, so shared polygon edges stay shared. Triangles, not polygons:
trimesh, MeshLab and CloudCompare all read triangle lists with per-face properties the same way. Written
here rather than by trimesh's export_ply, which stores vertices as float32 (0.5 m steps at projected
coordinates of ~7e6 m).
"""

from __future__ import annotations

import mapbox_earcut
import numpy as np
from scipy.cluster.hierarchy import DisjointSet
from scipy.spatial import cKDTree

from semplan_ops.core.errors import InfeasiblePlanError
from semplan_ops.core.labels import BUILDING, class_colors

#: Vertices of one building closer than this (m) are welded into one.
WELD_TOLERANCE_M = 1e-3


def buildings_ply_bytes(polygons: list[np.ndarray], building_ids, origin: np.ndarray) -> bytes:
    """buildings.ply bytes. polygons: list of (k, 3) float64 LOCAL vertex loops (k >= 3, planar, CCW seen
    from outside); building_ids: (len(polygons),) int, the building each polygon belongs to; origin (3,)
    float64 is added back (INPUT frame)."""
    polys = [np.asarray(q, dtype=np.float64).reshape(-1, 3) for q in polygons]
    ids = np.asarray(building_ids, dtype=np.int64).reshape(-1)
    if len(ids) != len(polys):
        raise InfeasiblePlanError(f"buildings.ply: {len(polys)} polygons but {len(ids)} building ids")
    short = [i for i, q in enumerate(polys) if len(q) < 3]
    if short:
        raise InfeasiblePlanError(f"buildings.ply: polygon {short[0]} has fewer than 3 vertices")
    vertices, tri, tri_poly = [], [], []
    n_v = 0
    for b in np.unique(ids):
        members = np.flatnonzero(ids == b)
        pts = np.concatenate([polys[i] for i in members])
        weld = _weld(pts)
        uniq, inverse = np.unique(weld, return_inverse=True)
        vertices.append(pts[uniq])
        start = 0
        for i in members:
            k = len(polys[i])
            local = _triangulate(polys[i])
            tri.append(inverse[start:start + k][local] + n_v)
            tri_poly.append(np.full(len(local), i))
            start += k
        n_v += len(uniq)
    v = (np.concatenate(vertices) if vertices else np.zeros((0, 3))) + np.asarray(origin, dtype=np.float64)
    f = np.concatenate(tri) if tri else np.zeros((0, 3), dtype=np.int64)
    poly_of = np.concatenate(tri_poly) if tri_poly else np.zeros(0, dtype=np.int64)
    rgb = class_colors(np.array([BUILDING]))[0]
    header = "\n".join(["ply", "format binary_little_endian 1.0", "comment semplan building models",
                        f"element vertex {len(v)}", "property double x", "property double y", "property double z",
                        f"element face {len(f)}", "property list uchar int vertex_indices",
                        "property uchar red", "property uchar green", "property uchar blue", "property int label",
                        "property int building_id", "property int polygon_id", "end_header"]) + "\n"
    face_dtype = np.dtype([("n", "u1"), ("i", "<i4", (3,)), ("rgb", "u1", (3,)), ("label", "<i4"),
                           ("building_id", "<i4"), ("polygon_id", "<i4")])
    faces = np.zeros(len(f), dtype=face_dtype)
    faces["n"] = 3
    faces["i"] = f
    faces["rgb"] = rgb
    faces["label"] = BUILDING
    faces["building_id"] = ids[poly_of] if len(f) else 0
    faces["polygon_id"] = poly_of
    return header.encode("ascii") + v.astype("<f8").tobytes() + faces.tobytes()


def _weld(pts: np.ndarray) -> np.ndarray:
    """(n,) representative index per point: points within WELD_TOLERANCE_M (transitively) share one."""
    sets = DisjointSet(range(len(pts)))
    for a, b in cKDTree(pts).query_pairs(WELD_TOLERANCE_M, output_type="ndarray"):
        sets.merge(int(a), int(b))
    return np.array([sets[i] for i in range(len(pts))], dtype=np.int64)


def _triangulate(loop: np.ndarray) -> np.ndarray:
    """(k - 2, 3) indices into one planar (k, 3) loop: ear clipping in the polygon's plane, oriented like
    the loop (CCW seen from outside stays outward)."""
    centred = loop - loop.mean(axis=0)
    normal = np.cross(centred, np.roll(centred, -1, axis=0)).sum(axis=0)  # Newell: area-weighted, oriented
    norm = np.linalg.norm(normal)
    if norm <= 0:
        raise InfeasiblePlanError("buildings.ply: a building polygon has no area")
    n = normal / norm
    u = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
    u /= np.linalg.norm(u)
    w = np.cross(n, u)
    xy = np.column_stack([centred @ u, centred @ w])
    idx = np.asarray(mapbox_earcut.triangulate_float64(xy, np.array([len(loop)], dtype=np.uint32)),
                     dtype=np.int64).reshape(-1, 3)
    if len(idx) != len(loop) - 2:
        raise InfeasiblePlanError(f"buildings.ply: a {len(loop)}-vertex building polygon does not triangulate "
                                  f"(self-intersecting outline)")
    flip = np.cross(loop[idx[:, 1]] - loop[idx[:, 0]], loop[idx[:, 2]] - loop[idx[:, 0]]) @ n < 0
    idx[flip] = idx[flip][:, ::-1]
    return idx
