"""Plane segmentation of a proxy mesh by region growing with least-squares plane fitting (paper §3.3.1).

Vertices are ranked by local planarity (surface variation of their one-ring) and used as seeds in that
order. A seed's unvisited one-ring faces form the initial region; the region grows over shared edges,
admitting a candidate face when (distance) its non-shared vertex lies within `tau_d` of the region plane,
(angle) the signed angle between the region normal and the face normal is below `tau_theta`, and
(colour) the L1 distance between the region's mean colour and the face colour is below `tau_color`.
After each admission the area, the cumulative colour and the least-squares plane are updated.

The least-squares plane is fitted to the region's *surface* (area-weighted, exact second moments of
the triangles), so a single triangle already defines its own plane and large faces weigh more than
slivers. Running moments make each refit O(1): one 3x3 symmetric eigenproblem, solved in closed form
inside the numba growth loop (bench/bench_planes.py: numpy.linalg.eigh called from the numba kernels
takes 0.74 s instead of 0.40 s on the demo mesh and 4.6 s instead of 1.65 s on the 521k-face site, so
the closed form stays).

All coordinates are in the LOCAL metric frame (metres); the growth loop runs in numba.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pandas as pd
from numba import njit

from semplan_ops.core.geometry import check_faces, check_per_face, check_vertices, face_adjacency_csr
from semplan_ops.core.params import SegmentationParams
from semplan_ops.core.errors import InputError


@dataclass(frozen=True)
class PlaneSegments:
    """Result of `segment_planes`. K segments; plane of segment k: normal[k] . p + offset[k] = 0.

    face_segment (F,) int64 segment id of every face, in [0, K).
    normal (K,3) float64 unit normal, oriented like the segment's area-weighted mean face normal.
    offset (K,) float64 plane offset d, metres (LOCAL frame).
    area (K,) float64 m^2.
    mean_color (K,3) float64 RGB in [0, 1], mean over the segment's faces (the paper's C_R / |R|).
    face_count (K,) int64.
    centroid (K,3) float64 area-weighted centroid, metres (LOCAL frame).
    """

    face_segment: np.ndarray
    normal: np.ndarray
    offset: np.ndarray
    area: np.ndarray
    mean_color: np.ndarray
    face_count: np.ndarray
    centroid: np.ndarray

    @property
    def n_segments(self) -> int:
        return int(self.offset.shape[0])

    def table(self) -> pd.DataFrame:
        """One row per segment: segment_id, nx, ny, nz, d, area, r, g, b, face_count, cx, cy, cz."""
        def split(prefix, names, arr):
            return {f"{prefix}{c}": arr[:, i] for i, c in enumerate(names)}

        return pd.DataFrame({"segment_id": np.arange(self.n_segments, dtype=np.int64), **split("n", "xyz", self.normal),
                             "d": self.offset, "area": self.area, **split("", "rgb", self.mean_color),
                             "face_count": self.face_count, **split("c", "xyz", self.centroid)})


# ----------------------------------------------------------------------------------------------------
# Mesh topology (numpy, vectorised)


def vertex_faces(faces: np.ndarray, n_vertices: int) -> tuple[np.ndarray, np.ndarray]:
    """One-ring faces of every vertex in CSR form: faces of vertex v are index[indptr[v]:indptr[v+1]].

    faces (F,3) int64; returns indptr (V+1,) int64 and index (3F,) int64 (face ids, ascending per vertex).
    """
    flat = np.ascontiguousarray(faces, dtype=np.int64).ravel()
    order = np.argsort(flat, kind="stable")
    indptr = np.zeros(n_vertices + 1, dtype=np.int64)
    np.cumsum(np.bincount(flat, minlength=n_vertices), out=indptr[1:])
    return indptr, order // 3


def vertex_surface_variation(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Local non-planarity of every vertex: lambda_min / (lambda_1 + lambda_2 + lambda_3) of the covariance of
    its one-ring surface (area-weighted triangles). vertices (V,3) metres, faces (F,3) int64 -> (V,) in
    [0, 1/3]; 0 = the one-ring is flat; +inf for vertices without faces (or only zero-area ones)."""
    vertices, faces, _ = _check_inputs(vertices, faces, np.zeros((len(faces), 3)))
    area, _, centroid, moment = _face_geometry(vertices, faces)
    v_ptr, v_idx = vertex_faces(faces, vertices.shape[0])
    return _surface_variation(vertices, v_ptr, v_idx, centroid, area, moment)


# ----------------------------------------------------------------------------------------------------
# numba kernels

_TWO_PI_3 = 2.0 * math.pi / 3.0


@njit(cache=True)
def _face_geometry(vertices, faces):
    """Per-face area (F,) m^2, unit normal (F,3) (zero for degenerate faces), centroid (F,3) and the central
    second moment of the triangle surface J = integral (p-c)(p-c)^T dA as (F,6) [xx, yy, zz, xy, xz, yz]."""
    n_f = faces.shape[0]
    area = np.empty(n_f)
    normal = np.zeros((n_f, 3))
    centroid = np.empty((n_f, 3))
    moment = np.empty((n_f, 6))
    d = np.empty((3, 3))
    for f in range(n_f):
        i0, i1, i2 = faces[f, 0], faces[f, 1], faces[f, 2]
        ux, uy, uz = vertices[i1, 0] - vertices[i0, 0], vertices[i1, 1] - vertices[i0, 1], vertices[i1, 2] - vertices[i0, 2]
        wx, wy, wz = vertices[i2, 0] - vertices[i0, 0], vertices[i2, 1] - vertices[i0, 1], vertices[i2, 2] - vertices[i0, 2]
        cx, cy, cz = uy * wz - uz * wy, uz * wx - ux * wz, ux * wy - uy * wx
        nn = math.sqrt(cx * cx + cy * cy + cz * cz)
        a = 0.5 * nn
        area[f] = a
        if nn > 0.0:
            normal[f, 0], normal[f, 1], normal[f, 2] = cx / nn, cy / nn, cz / nn
        for i in range(3):
            centroid[f, i] = (vertices[i0, i] + vertices[i1, i] + vertices[i2, i]) / 3.0
        for i in range(3):
            d[0, i] = vertices[i0, i] - centroid[f, i]
            d[1, i] = vertices[i1, i] - centroid[f, i]
            d[2, i] = vertices[i2, i] - centroid[f, i]
        # exact triangle moment: integral (p-c)(p-c)^T dA = A/12 * sum_k (v_k - c)(v_k - c)^T
        w = a / 12.0
        moment[f, 0] = w * (d[0, 0] * d[0, 0] + d[1, 0] * d[1, 0] + d[2, 0] * d[2, 0])
        moment[f, 1] = w * (d[0, 1] * d[0, 1] + d[1, 1] * d[1, 1] + d[2, 1] * d[2, 1])
        moment[f, 2] = w * (d[0, 2] * d[0, 2] + d[1, 2] * d[1, 2] + d[2, 2] * d[2, 2])
        moment[f, 3] = w * (d[0, 0] * d[0, 1] + d[1, 0] * d[1, 1] + d[2, 0] * d[2, 1])
        moment[f, 4] = w * (d[0, 0] * d[0, 2] + d[1, 0] * d[1, 2] + d[2, 0] * d[2, 2])
        moment[f, 5] = w * (d[0, 1] * d[0, 2] + d[1, 1] * d[1, 2] + d[2, 1] * d[2, 2])
    return area, normal, centroid, moment


@njit(cache=True)
def _sym3_eigvals(c):
    """Eigenvalues (largest, middle, smallest) of the symmetric 3x3 [xx, yy, zz, xy, xz, yz] (closed form)."""
    xx, yy, zz, xy, xz, yz = c[0], c[1], c[2], c[3], c[4], c[5]
    q = (xx + yy + zz) / 3.0
    p1 = xy * xy + xz * xz + yz * yz
    p2 = (xx - q) ** 2 + (yy - q) ** 2 + (zz - q) ** 2 + 2.0 * p1
    if p2 <= 0.0:
        return q, q, q
    p = math.sqrt(p2 / 6.0)
    bxx, byy, bzz = (xx - q) / p, (yy - q) / p, (zz - q) / p
    bxy, bxz, byz = xy / p, xz / p, yz / p
    r = 0.5 * (bxx * (byy * bzz - byz * byz) - bxy * (bxy * bzz - byz * bxz) + bxz * (bxy * byz - byy * bxz))
    r = min(1.0, max(-1.0, r))
    phi = math.acos(r) / 3.0
    e1 = q + 2.0 * p * math.cos(phi)
    e3 = q + 2.0 * p * math.cos(phi + _TWO_PI_3)
    return e1, 3.0 * q - e1 - e3, e3


@njit(cache=True)
def _smallest_eigvec(c, out):
    """Unit eigenvector of the smallest eigenvalue of the symmetric 3x3 c (6-vector) into out (3,).

    Returns False when the smallest eigenvalue is not separated (no defined plane normal)."""
    e1, e2, e3 = _sym3_eigvals(c)
    if e2 - e3 <= 1e-12 * max(abs(e1), 1e-300):
        return False
    r0x, r0y, r0z = c[0] - e3, c[3], c[4]
    r1x, r1y, r1z = c[3], c[1] - e3, c[5]
    r2x, r2y, r2z = c[4], c[5], c[2] - e3
    # the eigenvector is orthogonal to every row of (C - e3 I): take the best-conditioned row cross product
    ax, ay, az = r0y * r1z - r0z * r1y, r0z * r1x - r0x * r1z, r0x * r1y - r0y * r1x
    bx, by, bz = r0y * r2z - r0z * r2y, r0z * r2x - r0x * r2z, r0x * r2y - r0y * r2x
    cx, cy, cz = r1y * r2z - r1z * r2y, r1z * r2x - r1x * r2z, r1x * r2y - r1y * r2x
    na, nb, nc = ax * ax + ay * ay + az * az, bx * bx + by * by + bz * bz, cx * cx + cy * cy + cz * cz
    if na >= nb and na >= nc:
        vx, vy, vz, nn = ax, ay, az, na
    elif nb >= nc:
        vx, vy, vz, nn = bx, by, bz, nb
    else:
        vx, vy, vz, nn = cx, cy, cz, nc
    if nn <= 0.0:
        return False
    s = 1.0 / math.sqrt(nn)
    out[0], out[1], out[2] = vx * s, vy * s, vz * s
    return True


@njit(cache=True)
def _surface_variation(vertices, v_ptr, v_idx, centroid, area, moment):
    """Surface variation lambda_min / trace of the one-ring surface covariance per vertex (V,); 0 = flat.
    Vertices without faces get +inf."""
    n_v = vertices.shape[0]
    out = np.full(n_v, np.inf)
    cov = np.zeros(6)
    for v in range(n_v):
        s0 = sx = sy = sz = sxx = syy = szz = sxy = sxz = syz = 0.0
        for j in range(v_ptr[v], v_ptr[v + 1]):
            f = v_idx[j]
            a = area[f]
            dx, dy, dz = centroid[f, 0] - vertices[v, 0], centroid[f, 1] - vertices[v, 1], centroid[f, 2] - vertices[v, 2]
            s0 += a
            sx += a * dx
            sy += a * dy
            sz += a * dz
            sxx += moment[f, 0] + a * dx * dx
            syy += moment[f, 1] + a * dy * dy
            szz += moment[f, 2] + a * dz * dz
            sxy += moment[f, 3] + a * dx * dy
            sxz += moment[f, 4] + a * dx * dz
            syz += moment[f, 5] + a * dy * dz
        if s0 <= 0.0:
            continue
        mx, my, mz = sx / s0, sy / s0, sz / s0
        cov[0] = sxx / s0 - mx * mx
        cov[1] = syy / s0 - my * my
        cov[2] = szz / s0 - mz * mz
        cov[3] = sxy / s0 - mx * my
        cov[4] = sxz / s0 - mx * mz
        cov[5] = syz / s0 - my * mz
        trace = cov[0] + cov[1] + cov[2]
        if trace <= 0.0:
            continue
        _, _, e3 = _sym3_eigvals(cov)
        out[v] = max(e3, 0.0) / trace
    return out


@njit(cache=True)
def _add_face(f, ref, area, centroid, moment, normal, color, acc):
    """Add face f to the running region sums acc = [A, S1(3), S2(6), N(3), C(3), count] about ref."""
    a = area[f]
    dx, dy, dz = centroid[f, 0] - ref[0], centroid[f, 1] - ref[1], centroid[f, 2] - ref[2]
    acc[0] += a
    acc[1] += a * dx
    acc[2] += a * dy
    acc[3] += a * dz
    acc[4] += moment[f, 0] + a * dx * dx
    acc[5] += moment[f, 1] + a * dy * dy
    acc[6] += moment[f, 2] + a * dz * dz
    acc[7] += moment[f, 3] + a * dx * dy
    acc[8] += moment[f, 4] + a * dx * dz
    acc[9] += moment[f, 5] + a * dy * dz
    acc[10] += a * normal[f, 0]
    acc[11] += a * normal[f, 1]
    acc[12] += a * normal[f, 2]
    acc[13] += color[f, 0]
    acc[14] += color[f, 1]
    acc[15] += color[f, 2]
    acc[16] += 1.0


@njit(cache=True)
def _fit_plane(acc, plane, cov, vec):
    """Least-squares plane of the region sums: plane = [nx, ny, nz, d] with n.(p - ref) + d = 0.

    The normal's sign follows the area-weighted mean face normal. Without a defined least-squares
    normal (zero area, or a degenerate covariance) the mean face normal is used; failing that the
    previous plane is kept."""
    s0 = acc[0]
    if s0 <= 0.0:
        return
    mx, my, mz = acc[1] / s0, acc[2] / s0, acc[3] / s0
    cov[0] = acc[4] / s0 - mx * mx
    cov[1] = acc[5] / s0 - my * my
    cov[2] = acc[6] / s0 - mz * mz
    cov[3] = acc[7] / s0 - mx * my
    cov[4] = acc[8] / s0 - mx * mz
    cov[5] = acc[9] / s0 - my * mz
    if not _smallest_eigvec(cov, vec):
        nn = math.sqrt(acc[10] ** 2 + acc[11] ** 2 + acc[12] ** 2)
        if nn <= 0.0:
            return
        vec[0], vec[1], vec[2] = acc[10] / nn, acc[11] / nn, acc[12] / nn
    if vec[0] * acc[10] + vec[1] * acc[11] + vec[2] * acc[12] < 0.0:
        vec[0], vec[1], vec[2] = -vec[0], -vec[1], -vec[2]
    plane[0], plane[1], plane[2] = vec[0], vec[1], vec[2]
    plane[3] = -(vec[0] * mx + vec[1] * my + vec[2] * mz)


@njit(cache=True)
def _grow_region(k, start, tail, ref, seg, queue, vertices, adj_ptr, adj_nbr, adj_opp,
                 area, centroid, moment, normal, color, acc, plane, cov, vec,
                 tau_d, cos_theta, tau_color, refit_every):
    """Grow region k whose initial faces are queue[start:tail] (already summed into acc). Returns tail."""
    plane[0], plane[1], plane[2], plane[3] = 0.0, 0.0, 1.0, 0.0
    _fit_plane(acc, plane, cov, vec)
    since_fit = 0
    head = start
    while head < tail:
        g = queue[head]
        head += 1
        for j in range(adj_ptr[g], adj_ptr[g + 1]):
            h = adj_nbr[j]
            if seg[h] >= 0:
                continue
            o = adj_opp[j]
            dist = (plane[0] * (vertices[o, 0] - ref[0]) + plane[1] * (vertices[o, 1] - ref[1])
                    + plane[2] * (vertices[o, 2] - ref[2]) + plane[3])
            if abs(dist) >= tau_d:
                continue
            if plane[0] * normal[h, 0] + plane[1] * normal[h, 1] + plane[2] * normal[h, 2] <= cos_theta:
                continue
            cnt = acc[16]
            l1 = (abs(acc[13] / cnt - color[h, 0]) + abs(acc[14] / cnt - color[h, 1])
                  + abs(acc[15] / cnt - color[h, 2]))
            if l1 >= tau_color:
                continue
            seg[h] = k
            queue[tail] = h
            tail += 1
            _add_face(h, ref, area, centroid, moment, normal, color, acc)
            since_fit += 1
            if since_fit >= refit_every:
                _fit_plane(acc, plane, cov, vec)
                since_fit = 0
    return tail


@njit(cache=True)
def _grow_all(seeds, v_ptr, v_idx, vertices, adj_ptr, adj_nbr, adj_opp, area, centroid, moment, normal,
              color, tau_d, cos_theta, tau_color, refit_every):
    """Region growing from the seed vertices in order, then from every face no seed reached.
    Returns face_segment (F,) int64 and the number of segments."""
    n_f = area.shape[0]
    seg = np.full(n_f, -1, dtype=np.int64)
    queue = np.empty(n_f, dtype=np.int64)
    acc = np.zeros(17)
    plane = np.zeros(4)
    cov = np.zeros(6)
    vec = np.zeros(3)
    ref = np.zeros(3)
    k = 0
    tail = 0
    for v in seeds:
        start = tail
        acc[:] = 0.0
        # moments about the seed keep the sums well conditioned far from the frame origin
        ref[0], ref[1], ref[2] = vertices[v, 0], vertices[v, 1], vertices[v, 2]
        for j in range(v_ptr[v], v_ptr[v + 1]):
            f = v_idx[j]
            if seg[f] < 0:
                seg[f] = k
                queue[tail] = f
                tail += 1
                _add_face(f, ref, area, centroid, moment, normal, color, acc)
        if tail == start:
            continue
        tail = _grow_region(k, start, tail, ref, seg, queue, vertices, adj_ptr, adj_nbr, adj_opp, area,
                            centroid, moment, normal, color, acc, plane, cov, vec, tau_d, cos_theta,
                            tau_color, refit_every)
        k += 1
    for f in range(n_f):
        if seg[f] >= 0:
            continue
        start = tail
        acc[:] = 0.0
        ref[0], ref[1], ref[2] = centroid[f, 0], centroid[f, 1], centroid[f, 2]
        seg[f] = k
        queue[tail] = f
        tail += 1
        _add_face(f, ref, area, centroid, moment, normal, color, acc)
        tail = _grow_region(k, start, tail, ref, seg, queue, vertices, adj_ptr, adj_nbr, adj_opp, area,
                            centroid, moment, normal, color, acc, plane, cov, vec, tau_d, cos_theta,
                            tau_color, refit_every)
        k += 1
    return seg, k


@njit(cache=True)
def _summarize(seg, n_seg, area, normal, centroid, moment, color):
    """Final per-segment planes and statistics from one pass over the faces, with the same surface
    moments and plane fit as the growth. Zero-area segments get normal +z through the plain mean of
    their face centroids."""
    n_f = seg.shape[0]
    acc = np.zeros((n_seg, 17))
    ref = np.zeros((n_seg, 3))
    plain = np.zeros((n_seg, 3))
    seen = np.zeros(n_seg, dtype=np.bool_)
    for f in range(n_f):
        k = seg[f]
        if not seen[k]:
            seen[k] = True
            ref[k, 0], ref[k, 1], ref[k, 2] = centroid[f, 0], centroid[f, 1], centroid[f, 2]
        _add_face(f, ref[k], area, centroid, moment, normal, color, acc[k])
        plain[k, 0] += centroid[f, 0]
        plain[k, 1] += centroid[f, 1]
        plain[k, 2] += centroid[f, 2]
    seg_normal = np.empty((n_seg, 3))
    offset = np.empty(n_seg)
    seg_area = np.empty(n_seg)
    mean_color = np.empty((n_seg, 3))
    count = np.empty(n_seg, dtype=np.int64)
    seg_centroid = np.empty((n_seg, 3))
    plane = np.zeros(4)
    cov = np.zeros(6)
    vec = np.zeros(3)
    for k in range(n_seg):
        a = acc[k]
        plane[0], plane[1], plane[2], plane[3] = 0.0, 0.0, 1.0, 0.0
        _fit_plane(a, plane, cov, vec)
        cnt = a[16]
        for i in range(3):
            seg_normal[k, i] = plane[i]
            mean_color[k, i] = a[13 + i] / cnt
            seg_centroid[k, i] = ref[k, i] + a[1 + i] / a[0] if a[0] > 0.0 else plain[k, i] / cnt
        seg_area[k] = a[0]
        count[k] = np.int64(cnt)
        offset[k] = -(plane[0] * seg_centroid[k, 0] + plane[1] * seg_centroid[k, 1] + plane[2] * seg_centroid[k, 2])
    return seg_normal, offset, seg_area, mean_color, count, seg_centroid


# ----------------------------------------------------------------------------------------------------
# public API


def _check_inputs(vertices, faces, face_colors):
    where = "segment_planes"
    vertices = check_vertices(vertices, where)
    faces = check_faces(faces, len(vertices), where, allow_empty=False)
    face_colors = np.ascontiguousarray(check_per_face(face_colors, len(faces), where, "face_colors", width=3),
                                       dtype=np.float64)
    if not np.isfinite(face_colors).all() or face_colors.min() < 0.0 or face_colors.max() > 1.0:
        raise InputError(f"{where}: face_colors must be finite RGB in [0, 1] (divide 8-bit colours by 255)")
    return vertices, faces, face_colors


def segment_planes(vertices: np.ndarray, faces: np.ndarray, face_colors: np.ndarray,
                   params: SegmentationParams = SegmentationParams()) -> PlaneSegments:
    """Segment a triangle mesh into planar regions by region growing (paper §3.3.1).

    vertices (V,3) float64 metres (LOCAL frame); faces (F,3) int64; face_colors (F,3) RGB in [0, 1].
    params: tau_d (m) distance of a candidate's non-shared vertex to the region plane, tau_theta_deg
    (deg) signed angle between region and face normals (faces must be consistently oriented),
    tau_color L1 RGB distance to the region's mean colour, seed_planarity_quantile (fraction of the
    most planar vertices used as seeds; faces none of them reaches seed their own regions afterwards),
    refit_every (refit the plane after this many admitted faces).

    Every face ends in exactly one segment. Returns PlaneSegments (see its docstring); the per-segment
    planes are refitted on the final regions. Raises InputError on malformed arrays.
    """
    vertices, faces, face_colors = _check_inputs(vertices, faces, face_colors)
    n_v = vertices.shape[0]
    area, normal, centroid, moment = _face_geometry(vertices, faces)
    v_ptr, v_idx = vertex_faces(faces, n_v)
    adj_ptr, adj_nbr, adj_opp = face_adjacency_csr(faces, n_v)

    # seeds: most planar vertices first (the paper sorts vertices by local planarity)
    variation = _surface_variation(vertices, v_ptr, v_idx, centroid, area, moment)
    n_candidates = int(np.isfinite(variation).sum())
    n_seeds = min(n_candidates, math.ceil(params.seed_planarity_quantile * n_candidates))
    seeds = np.argsort(variation, kind="stable")[:n_seeds].astype(np.int64)

    seg, n_seg = _grow_all(seeds, v_ptr, v_idx, vertices, adj_ptr, adj_nbr, adj_opp, area, centroid, moment,
                           normal, face_colors, float(params.tau_d), math.cos(math.radians(params.tau_theta_deg)),
                           float(params.tau_color), int(params.refit_every))
    return _segment_summary(seg, n_seg, area, normal, centroid, moment, face_colors)


def _segment_summary(seg, n_seg, area, normal, centroid, moment, face_colors) -> PlaneSegments:
    """Per-segment area, colour, centroid and final least-squares plane."""
    seg_normal, offset, seg_area, mean_color, count, seg_centroid = _summarize(
        seg, n_seg, area, normal, centroid, moment, face_colors)
    return PlaneSegments(face_segment=seg, normal=seg_normal, offset=offset, area=seg_area,
                         mean_color=mean_color, face_count=count, centroid=seg_centroid)
