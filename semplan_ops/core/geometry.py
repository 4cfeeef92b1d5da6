"""Mesh geometry helpers, in one place: face areas, normals and centroids, face adjacency, the in-plane
axes of a plane, and the checks every function taking mesh arrays runs on them.

All arrays are in metres in whatever frame the caller uses (LOCAL in the pipeline). vertices (V, 3)
float64, faces (F, 3) int64 vertex indices; triangle corners in the faces' order (right-hand rule gives
the normal).
"""

from __future__ import annotations

from typing import NamedTuple

import numba
import numpy as np
import shapely

from semplan_ops.core.errors import InputError

#: Default grid (m) of `face_adjacency_pairs(weld_m=...)`: vertices closer than this count as one.
WELD_M = 1e-3


# --------------------------------------------------------------------------------------------------
# Per-face quantities


def face_cross(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(v1 - v0) x (v2 - v0) of every face, (F, 3): twice the area times the unit normal."""
    tri = np.asarray(vertices, dtype=np.float64)[np.asarray(faces, dtype=np.int64)]
    return np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])


def face_areas(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Triangle areas (F,) m^2 of faces (F, 3) over vertices (V, 3)."""
    return 0.5 * np.linalg.norm(face_cross(vertices, faces), axis=1)


def face_areas_normals(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Areas (F,) m^2 and unit normals (F, 3) from one cross product; zero-area faces get a zero normal."""
    cross = face_cross(vertices, faces)
    norm = np.linalg.norm(cross, axis=1)
    normals = np.zeros_like(cross)
    ok = norm > 0.0
    normals[ok] = cross[ok] / norm[ok, None]
    return 0.5 * norm, normals


def face_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Unit face normals (F, 3), right-hand rule on the face's vertex order; zero for zero-area faces."""
    return face_areas_normals(vertices, faces)[1]


def face_centroids(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Face centroids (F, 3), metres."""
    return np.asarray(vertices, dtype=np.float64)[np.asarray(faces, dtype=np.int64)].mean(axis=1)


# --------------------------------------------------------------------------------------------------
# Face adjacency


def face_adjacency_pairs(faces: np.ndarray, vertices: np.ndarray | None = None,
                         weld_m: float | None = None) -> np.ndarray:
    """Pairs (P, 2) int64 of faces sharing an edge; a non-manifold edge of k faces chains them
    (k - 1 pairs, face ids ascending along the chain), which keeps connected components exact.

    faces (F, 3) int. With weld_m (m; `WELD_M` = 1 mm is the usual value) and vertices (V, 3), vertices on
    the same weld_m grid cell count as one, so meshes split at texture seams stay connected.
    """
    faces = np.asarray(faces, dtype=np.int64)
    if len(faces) == 0:
        return np.zeros((0, 2), dtype=np.int64)
    if weld_m is not None:
        if vertices is None:
            raise InputError("face_adjacency_pairs: weld_m needs the vertices")
        _, weld = np.unique(np.round(np.asarray(vertices, dtype=np.float64) / weld_m).astype(np.int64), axis=0,
                            return_inverse=True)
        faces = weld.ravel()[faces]
    edges = np.sort(faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    key = edges[:, 0] * (int(faces.max()) + 1) + edges[:, 1]
    order = np.argsort(key, kind="stable")
    same = key[order][1:] == key[order][:-1]
    face_id = order // 3
    return np.column_stack([face_id[:-1][same], face_id[1:][same]])


def face_adjacency_csr(faces: np.ndarray, n_vertices: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Edge-sharing face adjacency in CSR form, with the vertex opposite the shared edge.

    faces (F,3) int64 vertex indices; n_vertices = V.
    Returns indptr (F+1,) int64, neighbor (E,) int64 and opposite (E,) int64: the neighbours of face f
    are neighbor[indptr[f]:indptr[f+1]], and opposite[j] is the vertex of neighbor[j] that is not on the
    edge it shares with f (the paper's "non-shared vertex"). Non-manifold edges (k > 2 faces) connect
    every pair of their faces.
    """
    faces = np.ascontiguousarray(faces, dtype=np.int64)
    n_faces = faces.shape[0]
    if n_faces == 0:
        return np.zeros(1, dtype=np.int64), np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    flat = faces.ravel()
    # directed edge e = 3 f + i runs from corner i to corner i+1 of face f; corner i+2 is opposite it
    nxt = faces[:, [1, 2, 0]].ravel()
    key = np.minimum(flat, nxt) * np.int64(n_vertices) + np.maximum(flat, nxt)
    del nxt
    order = np.argsort(key, kind="stable")
    key = key[order]
    run_starts = np.flatnonzero(np.r_[True, key[1:] != key[:-1], True])
    longest = int(np.diff(run_starts).max())
    del run_starts
    src, dst, dst_opp = [], [], []
    # pair every edge with the ones 1..k-1 places later in its run of k equal keys (k > 2: non-manifold)
    for shift in range(1, longest):
        same = np.flatnonzero(key[:-shift] == key[shift:])
        e_i, e_j = order[same], order[same + shift]
        opp_i, opp_j = flat[e_i + (e_i % 3 + 2) % 3 - e_i % 3], flat[e_j + (e_j % 3 + 2) % 3 - e_j % 3]
        f_i, f_j = e_i // 3, e_j // 3
        keep = f_i != f_j  # a face listing the same edge twice is not its own neighbour
        src += [f_i[keep], f_j[keep]]
        dst += [f_j[keep], f_i[keep]]
        dst_opp += [opp_j[keep], opp_i[keep]]
    del key, order
    src_a = np.concatenate(src) if src else np.zeros(0, dtype=np.int64)
    dst_a = np.concatenate(dst) if dst else np.zeros(0, dtype=np.int64)
    opp_a = np.concatenate(dst_opp) if dst_opp else np.zeros(0, dtype=np.int64)
    del src, dst, dst_opp
    order = np.argsort(src_a, kind="stable")
    indptr = np.zeros(n_faces + 1, dtype=np.int64)
    np.cumsum(np.bincount(src_a, minlength=n_faces), out=indptr[1:])
    return indptr, dst_a[order], opp_a[order]


# --------------------------------------------------------------------------------------------------
# Plane normals and axes


def unit_normals(normals, where: str) -> np.ndarray:
    """normals (3,) or (K, 3) scaled to unit length, same shape; InputError when one is zero (< 1e-9) or
    not finite."""
    n = np.asarray(normals, dtype=np.float64)
    if n.shape[-1:] != (3,) or n.ndim > 2:
        raise InputError(f"{where}: normals must have shape (3,) or (K, 3), got {n.shape}")
    # a single normal: numpy's plain 2-norm (sqrt of the dot product), as callers always computed it
    norm = np.linalg.norm(n) if n.ndim == 1 else np.linalg.norm(n, axis=-1, keepdims=True)
    bad = ~np.isfinite(n).all(axis=-1, keepdims=True) | ~(norm >= 1e-9)
    if bad.any():
        first = n.reshape(-1, 3)[int(np.flatnonzero(bad.ravel())[0])]
        raise InputError(f"{where}: zero or non-finite normals (nx, ny, nz), e.g. {first.tolist()}; "
                         "targets need a unit normal")
    return n / norm


def plane_axes(normals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """In-plane unit axes (u, v) of unit plane normals n, the one convention of the package.

    Convention: (u, v, n) is right-handed, v = n x u. For a steep plane (|n_z| <= 0.9) u = ez x n,
    normalised (horizontal, along the plane's strike); for a plane within ~25 degrees of horizontal
    (|n_z| > 0.9) u is the projection of ex (east) onto the plane, so ground and roof coordinates keep
    u ~ east, v ~ north (for an upward normal).

    normals (3,) or (K, 3) unit; returns u, v of the same shape.
    """
    n_in = np.asarray(normals, dtype=np.float64)
    n = np.atleast_2d(n_in)
    flat = np.abs(n[:, 2]) > 0.9
    u_flat = np.array([1.0, 0.0, 0.0]) - n[:, [0]] * n
    u_steep = np.cross(np.array([0.0, 0.0, 1.0]), n)
    u = np.where(flat[:, None], u_flat, u_steep)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    v = np.cross(n, u)
    if n_in.ndim == 1:
        return u[0], v[0]
    return u, v


class PlanePolygon(NamedTuple):
    """A planar polygon in its plane frame: polygon (shapely, 2D, made valid), exterior (k, 2) the input
    exterior ring's 2D coordinates, centre (3,) the mean exterior vertex, u, v (3,) the `plane_axes`;
    a 2D point (x, y) lifts to centre + x u + y v."""

    polygon: object
    exterior: np.ndarray
    centre: np.ndarray
    u: np.ndarray
    v: np.ndarray


def polygon_in_plane(polygon, normal: np.ndarray, where: str = "surface target") -> PlanePolygon:
    """Project a planar shapely Polygon Z (holes allowed, LOCAL m) with unit normal (3,) into its plane
    frame (`plane_axes`) about its mean exterior vertex. InputError when the polygon is not 3D."""
    ext = np.asarray(polygon.exterior.coords, dtype=np.float64)
    if ext.ndim != 2 or ext.shape[1] != 3:
        raise InputError(f"{where}: polygon must be 3D (Polygon Z)")
    centre = ext[:-1].mean(axis=0)
    u, v = plane_axes(normal)

    def to2d(c):
        rel = np.asarray(c, dtype=np.float64)[:, :3] - centre
        return np.stack([rel @ u, rel @ v], axis=1)

    ext2 = to2d(ext)
    poly2 = shapely.make_valid(shapely.Polygon(ext2, [to2d(r.coords) for r in polygon.interiors]))
    return PlanePolygon(poly2, ext2, centre, u, v)


# --------------------------------------------------------------------------------------------------
# Mesh-array checks


def check_vertices(vertices, where: str, name: str = "vertices") -> np.ndarray:
    """vertices as a contiguous (V, 3) float64 array of finite values, else InputError naming `name`."""
    arr = np.asarray(vertices)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise InputError(f"{where}: {name} must have shape (V, 3), got {arr.shape}")
    if not (np.issubdtype(arr.dtype, np.floating) or np.issubdtype(arr.dtype, np.integer)):
        raise InputError(f"{where}: {name} must hold numbers, got dtype {arr.dtype}")
    arr = np.ascontiguousarray(arr, dtype=np.float64)
    bad = ~np.isfinite(arr).all(axis=1)
    if bad.any():
        raise InputError(f"{where}: vertex {int(np.flatnonzero(bad)[0])} of {name} has a NaN/inf coordinate "
                         f"({int(bad.sum())} such vertices); clean the mesh (mesh_io.load_mesh rejects it)")
    return arr


def check_faces(faces, n_vertices: int, where: str, name: str = "faces", allow_empty: bool = True) -> np.ndarray:
    """faces as a contiguous (F, 3) int64 array of vertex indices in [0, n_vertices), else InputError."""
    arr = np.asarray(faces)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise InputError(f"{where}: {name} must have shape (F, 3) (triangulate first), got {arr.shape}")
    if len(arr) == 0:
        if not allow_empty:
            raise InputError(f"{where}: the mesh has no faces ({name} is empty); nothing to work on")
        return np.zeros((0, 3), dtype=np.int64)
    if not np.issubdtype(arr.dtype, np.integer):
        raise InputError(f"{where}: {name} must hold integer vertex indices, got dtype {arr.dtype}")
    arr = np.ascontiguousarray(arr, dtype=np.int64)
    lo, hi = int(arr.min()), int(arr.max())
    if lo < 0 or hi >= n_vertices:
        raise InputError(f"{where}: face indices span [{lo}, {hi}] in {name} but there are {n_vertices} "
                         "vertices; the mesh is inconsistent")
    return arr


def check_per_face(values, n_faces: int, where: str, name: str, width: int | None = None,
                   dtype=None) -> np.ndarray:
    """A per-face array: shape (F,) (width None) or (F, width), cast to dtype when given, else InputError."""
    arr = np.asarray(values) if dtype is None else np.asarray(values, dtype=dtype)
    want = (n_faces,) if width is None else (n_faces, width)
    if arr.shape != want:
        label = "(F,)" if width is None else f"(F, {width})"
        raise InputError(f"{where}: {name} must have shape {label} = {want}, one per face, got {arr.shape}")
    return arr


def check_mesh_arrays(vertices, faces, where: str, allow_empty: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """`check_vertices` then `check_faces`: (V, 3) finite float64 and (F, 3) int64 indices in range."""
    v = check_vertices(vertices, where)
    return v, check_faces(faces, len(v), where, allow_empty=allow_empty)


@numba.njit(cache=True)
def _clipped_triangle_area(tri, poly, lo, hi, buf_a, buf_b) -> float:
    """Area (m^2) of triangle tri (3, 2) inside the convex counter-clockwise polygon poly[lo:hi] (Sutherland-
    Hodgman, one half-plane per polygon edge; buf_a / buf_b scratch (>= 3 + hi - lo, 2))."""
    n = 3
    for i in range(3):
        buf_a[i, 0], buf_a[i, 1] = tri[i, 0], tri[i, 1]
    m = hi - lo
    for e in range(m):
        ax, ay = poly[lo + e, 0], poly[lo + e, 1]
        bx, by = poly[lo + (e + 1) % m, 0], poly[lo + (e + 1) % m, 1]
        ex, ey = bx - ax, by - ay
        k = 0
        for i in range(n):
            px, py = buf_a[i, 0], buf_a[i, 1]
            qx, qy = buf_a[(i + 1) % n, 0], buf_a[(i + 1) % n, 1]
            sp = ex * (py - ay) - ey * (px - ax)
            sq = ex * (qy - ay) - ey * (qx - ax)
            if sp >= 0.0:
                buf_b[k, 0], buf_b[k, 1] = px, py
                k += 1
            if (sp >= 0.0) != (sq >= 0.0):
                t = sp / (sp - sq)
                buf_b[k, 0], buf_b[k, 1] = px + t * (qx - px), py + t * (qy - py)
                k += 1
        n = k
        if n < 3:
            return 0.0
        buf_a, buf_b = buf_b, buf_a
    area = 0.0
    for i in range(n):
        j = (i + 1) % n
        area += buf_a[i, 0] * buf_a[j, 1] - buf_a[j, 0] * buf_a[i, 1]
    return 0.5 * abs(area)


@numba.njit(cache=True)
def _pair_overlap_areas(tris, poly, ptr, pair_t, pair_p, n_polys):
    out = np.zeros(n_polys)
    m_max = 0
    for p in range(n_polys):
        m_max = max(m_max, ptr[p + 1] - ptr[p])
    buf_a = np.empty((3 + m_max + 1, 2))
    buf_b = np.empty((3 + m_max + 1, 2))
    for k in range(len(pair_t)):
        p = pair_p[k]
        out[p] += _clipped_triangle_area(tris[pair_t[k]], poly, ptr[p], ptr[p + 1], buf_a, buf_b)
    return out


def triangles_in_convex_polygons(triangles, polygons) -> np.ndarray:
    """Area (F,) m^2 of the union of non-overlapping triangles (T, 3, 2) inside each convex polygon of
    `polygons` (F sequences of (m_i, 2) vertices, either orientation): the sum of each triangle's
    clipped area, since the triangles do not overlap (e.g. Delaunay cells of an alpha shape)."""
    tris = np.ascontiguousarray(np.asarray(triangles, dtype=np.float64).reshape(-1, 3, 2))
    polys = [np.asarray(p, dtype=np.float64).reshape(-1, 2) for p in polygons]
    if not polys:
        return np.zeros(0)
    # counter-clockwise, so the inside of each edge is on its left
    polys = [p if np.sum(p[:, 0] * np.roll(p[:, 1], -1) - np.roll(p[:, 0], -1) * p[:, 1]) >= 0 else p[::-1]
             for p in polys]
    ptr = np.concatenate([[0], np.cumsum([len(p) for p in polys])]).astype(np.int64)
    flat = np.ascontiguousarray(np.vstack(polys))
    if not len(tris):
        return np.zeros(len(polys))
    t_lo, t_hi = tris.min(axis=1), tris.max(axis=1)
    p_lo = np.array([p.min(axis=0) for p in polys])
    p_hi = np.array([p.max(axis=0) for p in polys])
    hit = ((t_lo[:, None, :] <= p_hi[None, :, :]) & (t_hi[:, None, :] >= p_lo[None, :, :])).all(axis=2)
    pair_t, pair_p = np.nonzero(hit)
    return _pair_overlap_areas(tris, flat, ptr, pair_t.astype(np.int64), pair_p.astype(np.int64), len(polys))
