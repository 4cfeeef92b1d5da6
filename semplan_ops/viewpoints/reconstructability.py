"""Visibility and reconstructability of sample points (paper §3.4.2, after Smith et al. 2018).

For a sample s with unit normal n and two views V1, V2 that see it, Smith et al.'s pair contribution is

    c(s, V1, V2) = w1(alpha) * w2(d) * w3(alpha) * cos(theta)
    w1 = 1 / (1 + exp(-k1 (alpha - alpha1)))        parallax large enough for triangulation
    w2 = 1 - min(d / d_max, 1)                        resolution (farther = worse)
    w3 = 1 - 1 / (1 + exp(-k3 (alpha - alpha3)))    parallax small enough for matching

with alpha the parallax angle between s->V1 and s->V2, d = max(|sV1|, |sV2|) and theta the larger of
the two angles between n and the lines (no contribution when theta >= 90 deg). The paper prints the
same expression with w3 written as exp(-k3(a-a3)) / (1 + exp(-k3(a-a3))), which equals the w3 above.
H(s, V) is the sum of c over all pairs of views that see s. Visibility = camera frustum, range d_max,
front side of the sample and an unobstructed line of sight on the proxy mesh (batched ray casting).
"""

from __future__ import annotations

import math

import numba
import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree

from semplan_ops.viewpoints.camera import camera_basis, half_fov_tangents
from semplan_ops.core.geometry import check_mesh_arrays
from semplan_ops.core.params import CameraParams
from semplan_ops.core.errors import InputError

#: Smith et al. 2018 constants, as set in §3.4.2.
K1 = 32.0
ALPHA1 = math.pi / 16
K3 = 8.0
ALPHA3 = math.pi / 4

#: Rays per open3d call; bounds the ray buffers (~24 bytes/ray in, up to ~40 out) to ~60 MB.
_RAY_CHUNK = 1_000_000
#: Views per KD-tree query block in `visibility`, bounds the candidate-pair buffers (the result does not
#: depend on it). 32, not 128 (issue 18): on a 147k-face site a block of 128 wide oblique views held ~0.7M
#: candidate rays and their temporaries at once, ~110 MB above the evaluator's other memory.
_VIEW_BLOCK = 32
#: Above this many distinct d_max values `visibility` uses one tree with the largest range.
_MAX_RANGE_GROUPS = 8


def _as_points(name: str, a, n: int | None = None) -> np.ndarray:
    a = np.asarray(a, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 3:
        raise InputError(f"{name}: expected an (N, 3) array, got shape {a.shape}")
    if n is not None and len(a) != n:
        raise InputError(f"{name}: expected {n} rows to match the other inputs, got {len(a)}")
    if not np.isfinite(a).all():
        raise InputError(f"{name}: contains NaN or inf")
    return a


class MeshRaycaster:
    """First-hit and occlusion queries on a triangle mesh (open3d RaycastingScene, Embree).

    `vertices` (V, 3) float64 LOCAL metres, `faces` (F, 3) int. Stored as float32: LOCAL coordinates keep
    magnitudes small (a 2 km site has ~0.1 mm float32 resolution).
    """

    def __init__(self, vertices, faces):
        import open3d as o3d  # ~1 s to import: only when a mesh is ray cast, not with the module

        vertices, faces = check_mesh_arrays(vertices, faces, "MeshRaycaster", allow_empty=False)
        self.scene = o3d.t.geometry.RaycastingScene()
        self.scene.add_triangles(o3d.core.Tensor(vertices.astype(np.float32)),
                                 o3d.core.Tensor(faces.astype(np.uint32)))
        self.n_faces = len(faces)

    def first_hit_distance(self, origins, directions) -> np.ndarray:
        """Distance (m) along unit `directions` (N, 3) from `origins` (N, 3) to the first hit -> (N,) float64.

        inf where the ray hits nothing.
        """
        import open3d as o3d

        origins = _as_points("origins", origins)
        directions = _as_points("directions", directions, len(origins))
        out = np.empty(len(origins), dtype=np.float64)
        for lo in range(0, len(origins), _RAY_CHUNK):
            hi = min(lo + _RAY_CHUNK, len(origins))
            rays = np.hstack([origins[lo:hi], directions[lo:hi]]).astype(np.float32)
            out[lo:hi] = self.scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy()
        return out

    def occluded(self, a, b, eps: float = 0.05) -> np.ndarray:
        """Whether the segment a -> b (each (N, 3), m) hits the mesh before b - eps -> (N,) bool.

        Segments not longer than eps are never occluded.
        """
        import open3d as o3d

        a = _as_points("a", a)
        b = _as_points("b", b, len(a))
        seg = b - a
        length = np.linalg.norm(seg, axis=1)
        reach = length - eps
        out = np.zeros(len(a), dtype=bool)
        idx = np.flatnonzero(reach > 0)
        for lo in range(0, len(idx), _RAY_CHUNK):
            sel = idx[lo:lo + _RAY_CHUNK]
            # Direction scaled so that t = 1 is the point eps before b: one scalar tfar serves all rays.
            rays = np.empty((len(sel), 6), dtype=np.float32)
            rays[:, :3] = a[sel]
            rays[:, 3:] = seg[sel] * (reach[sel] / length[sel])[:, None]
            out[sel] = self.scene.test_occlusions(o3d.core.Tensor(rays), tnear=0.0, tfar=1.0).numpy()
        return out


def _broadcast_dmax(d_max, n: int) -> np.ndarray:
    d = np.broadcast_to(np.asarray(d_max, dtype=np.float64), (n,)).copy()
    if not (np.isfinite(d) & (d > 0)).all():
        raise InputError("d_max: must be positive and finite (scalar or one value per sample)")
    return d


@numba.njit(cache=True)
def _seen_pairs(s_idx, v_idx, samples, normals, positions, forward, right, up, dmax, tx, ty):
    """Which candidate pairs (sample s_idx[k], view v_idx[k]) pass `visibility`'s geometric tests ->
    (N,) bool: |sV| <= dmax[s], the view on the front side of the sample, and the sample inside the
    view's frustum (the test of `camera.frustum_contains`: in front of the camera, |x| <= tx z and
    |y| <= ty z in the camera frame, tx / ty the half-FOV tangents), pair by pair without temporaries."""
    keep = np.zeros(len(s_idx), dtype=np.bool_)
    for k in range(len(s_idx)):
        s, v = s_idx[k], v_idx[k]
        rx = samples[s, 0] - positions[v, 0]
        ry = samples[s, 1] - positions[v, 1]
        rz = samples[s, 2] - positions[v, 2]
        if rx * rx + ry * ry + rz * rz > dmax[s] * dmax[s]:
            continue
        if rx * normals[s, 0] + ry * normals[s, 1] + rz * normals[s, 2] >= 0.0:
            continue
        z = rx * forward[v, 0] + ry * forward[v, 1] + rz * forward[v, 2]
        x = rx * right[v, 0] + ry * right[v, 1] + rz * right[v, 2]
        y = rx * up[v, 0] + ry * up[v, 1] + rz * up[v, 2]
        keep[k] = z > 0.0 and abs(x) <= tx * z and abs(y) <= ty * z
    return keep


def visibility(samples, normals, positions, pitch_deg, yaw_deg, raycaster: MeshRaycaster | None,
               camera: CameraParams = CameraParams(), d_max=np.inf, offset_m: float = 0.05) -> sp.csr_matrix:
    """Visibility indicator v(s, V) of samples (S, 3) with unit normals (S, 3) from views -> (S, V) bool CSR.

    Views: positions (V, 3) m, pitch_deg/yaw_deg (V,) in the camera.py convention. A pair is visible when
    |sV| <= d_max (scalar or (S,), m), s is inside the view's frustum, V is on the front side of the
    sample's plane, and the segment from s + offset_m * n to V does not hit the mesh (`raycaster`; None
    skips the occlusion test). Candidate pairs come from KD-tree range queries per block of views, so the
    work scales with the visible pairs, not with S x V.
    """
    samples = _as_points("samples", samples)
    normals = _as_points("normals", normals, len(samples))
    positions = _as_points("positions", positions)
    n_s, n_v = len(samples), len(positions)
    pitch = np.broadcast_to(np.asarray(pitch_deg, dtype=np.float64), (n_v,))
    yaw = np.broadcast_to(np.asarray(yaw_deg, dtype=np.float64), (n_v,))
    dmax = np.broadcast_to(np.asarray(d_max, dtype=np.float64), (n_s,))
    if n_s == 0 or n_v == 0:
        return sp.csr_matrix((n_s, n_v), dtype=bool)
    # An unbounded range still needs a finite query radius: the diagonal of everything's bounding box.
    everything = np.vstack([samples, positions])
    dmax = np.minimum(dmax, np.linalg.norm(np.ptp(everything, axis=0)) + 1.0)
    forward, right, up = camera_basis(pitch, yaw)
    # One KD-tree per distinct range (one per class in practice), so short-range samples are not
    # queried with the longest range.
    values, group = np.unique(dmax, return_inverse=True)
    if len(values) > _MAX_RANGE_GROUPS:
        values, group = values[-1:], np.zeros(n_s, dtype=np.int64)
    # The frustum cut at range R lies in the ball of radius R / (2 cos phi) centred that far along the
    # optical axis (phi = half diagonal field of view), ~3x smaller than the ball of radius R.
    cos_phi = 1.0 / math.sqrt(1.0 + float(np.hypot(*half_fov_tangents(camera))) ** 2)
    scale = 1.0 / (2.0 * cos_phi) if cos_phi > 0.5 else 0.0
    tx, ty = half_fov_tangents(camera)
    rows, cols = [], []
    index = np.int32 if max(n_s, n_v) < np.iinfo(np.int32).max else np.int64
    for g, range_m in enumerate(values):
        members = np.flatnonzero(group == g)
        tree = cKDTree(samples[members])
        radius = range_m * scale if scale else range_m
        centres = positions + forward * (range_m * scale)
        for lo in range(0, n_v, _VIEW_BLOCK):
            hi = min(lo + _VIEW_BLOCK, n_v)
            near = tree.sparse_distance_matrix(cKDTree(centres[lo:hi]), radius, output_type="ndarray")
            s_idx = members[near["i"]]
            v_idx = near["j"].astype(np.int64) + lo
            keep = _seen_pairs(s_idx, v_idx, samples, normals, positions, forward, right, up, dmax, tx, ty)
            s_idx, v_idx = s_idx[keep], v_idx[keep]
            # Occlusion per block, so only one block's candidate rays are held at a time.
            if raycaster is not None and len(s_idx):
                clear = ~raycaster.occluded(samples[s_idx] + offset_m * normals[s_idx], positions[v_idx])
                s_idx, v_idx = s_idx[clear], v_idx[clear]
            # The visible pairs are kept until the matrix is built (millions on a big site): as int32,
            # which the matrix's indices are anyway (scipy picks int32 indices for them either way).
            rows.append(s_idx.astype(index, copy=False))
            cols.append(v_idx.astype(index, copy=False))
            del near, s_idx, v_idx, keep
    rows = np.concatenate(rows) if rows else np.zeros(0, index)
    cols = np.concatenate(cols) if cols else np.zeros(0, index)
    vis = sp.csr_matrix((np.ones(len(rows), dtype=bool), (rows, cols)), shape=(n_s, n_v))
    vis.sum_duplicates()
    vis.sort_indices()
    return vis


@numba.njit(cache=True)
def _pair_c_of(ux, uy, uz, du, cu, vx, vy, vz, dv, cv, dmax, k1, a1, k3, a3):
    """Smith et al. contribution c(s, p, q) from the offsets u = p - s, v = q - s (m) of the two views,
    their lengths du, dv > 0 and the cosines cu = u.n / du, cv = v.n / dv to the sample's normal."""
    # theta = the larger observation angle, i.e. the smaller cosine.
    cos_theta = min(cu, cv)
    if cos_theta <= 0.0:
        return 0.0
    d = max(du, dv)
    w2 = 1.0 - min(d / dmax, 1.0)
    if w2 <= 0.0:
        return 0.0
    cos_a = (ux * vx + uy * vy + uz * vz) / (du * dv)
    alpha = math.acos(max(-1.0, min(1.0, cos_a)))
    w1 = 1.0 / (1.0 + math.exp(-k1 * (alpha - a1)))
    w3 = 1.0 - 1.0 / (1.0 + math.exp(-k3 * (alpha - a3)))
    return w1 * w2 * w3 * cos_theta


@numba.njit(cache=True)
def _pair_c(sx, sy, sz, nx, ny, nz, p, q, dmax, k1, a1, k3, a3):
    """Smith et al. contribution c(s, p, q) for one sample and two view positions p, q (3,)."""
    ux, uy, uz = p[0] - sx, p[1] - sy, p[2] - sz
    vx, vy, vz = q[0] - sx, q[1] - sy, q[2] - sz
    du = math.sqrt(ux * ux + uy * uy + uz * uz)
    dv = math.sqrt(vx * vx + vy * vy + vz * vz)
    if du == 0.0 or dv == 0.0:
        return 0.0
    return _pair_c_of(ux, uy, uz, du, (ux * nx + uy * ny + uz * nz) / du, vx, vy, vz, dv,
                      (vx * nx + vy * ny + vz * nz) / dv, dmax, k1, a1, k3, a3)


@numba.njit(cache=True)
def _h_of_row(s, lo, hi, indices, use, samples, normals, positions, dmax, k1, a1, k3, a3, h_cap, off, dist, cos):
    """H of sample s over its visible views indices[lo:hi] with use[view]: sum of _pair_c over their pairs
    i < j, stopped once >= h_cap. Each view's offset, distance and cosine are computed once (into the
    scratch arrays off, dist, cos; the same values `_pair_c` uses)."""
    sx, sy, sz = samples[s, 0], samples[s, 1], samples[s, 2]
    nx, ny, nz = normals[s, 0], normals[s, 1], normals[s, 2]
    k = 0
    for i in range(lo, hi):
        if not use[indices[i]]:
            continue
        p = positions[indices[i]]
        ux, uy, uz = p[0] - sx, p[1] - sy, p[2] - sz
        off[k, 0], off[k, 1], off[k, 2] = ux, uy, uz
        dist[k] = math.sqrt(ux * ux + uy * uy + uz * uz)
        cos[k] = (ux * nx + uy * ny + uz * nz) / dist[k] if dist[k] != 0.0 else 0.0
        k += 1
    acc = 0.0
    for i in range(k):
        if dist[i] != 0.0:
            for j in range(i + 1, k):
                if dist[j] != 0.0:
                    acc += _pair_c_of(off[i, 0], off[i, 1], off[i, 2], dist[i], cos[i], off[j, 0], off[j, 1],
                                      off[j, 2], dist[j], cos[j], dmax[s], k1, a1, k3, a3)
        if acc >= h_cap:
            break
    return acc


@numba.njit(cache=True)
def _h_rows(rows, indptr, indices, use, samples, normals, positions, dmax, k1, a1, k3, a3, h_cap):
    """H (k,) of the CSR rows `rows` (k,) over the views with use[view] (`_h_of_row`)."""
    k_max = 0
    for s in rows:
        k_max = max(k_max, indptr[s + 1] - indptr[s])
    off = np.empty((k_max, 3))
    dist = np.empty(k_max)
    cos = np.empty(k_max)
    h = np.zeros(len(rows))
    for k in range(len(rows)):
        s = rows[k]
        h[k] = _h_of_row(s, indptr[s], indptr[s + 1], indices, use, samples, normals, positions, dmax, k1, a1, k3,
                         a3, h_cap, off, dist, cos)
    return h


@numba.njit(cache=True)
def pair_sum(s, view, indptr, indices, selected, samples, normals, positions, dmax, k1, a1, k3, a3):
    """Increase of H of sample s (a CSR row of the visibility) when view `view` joins the views with
    selected[w]: the sum of c(s, view, w) over the row's views w != view with selected[w]. The one
    gain formula of every greedy view choice (`_gain_rows`, `coverage.initial_gains`)."""
    p = positions[view]
    acc = 0.0
    for i in range(indptr[s], indptr[s + 1]):
        w = indices[i]
        if w != view and selected[w]:
            acc += _pair_c(samples[s, 0], samples[s, 1], samples[s, 2], normals[s, 0], normals[s, 1],
                           normals[s, 2], p, positions[w], dmax[s], k1, a1, k3, a3)
    return acc


@numba.njit(cache=True)
def _gain_rows(rows, view, indptr, indices, selected, samples, normals, positions, dmax, k1, a1, k3, a3):
    """For each sample in `rows`: `pair_sum` (sum of c(s, view, w) over its visible views w with selected[w])."""
    out = np.zeros(len(rows))
    for k in range(len(rows)):
        out[k] = pair_sum(rows[k], view, indptr, indices, selected, samples, normals, positions, dmax,
                          k1, a1, k3, a3)
    return out


@numba.njit(cache=True)
def _loss_rows(rows, removed, indptr, indices, selected, samples, normals, positions, dmax, k1, a1, k3, a3):
    """For each sample in `rows`: the decrease of its H when the views with removed[v] leave the views
    with selected[v] (removed implies selected): the sum of c(s, r, w) over its visible pairs of selected
    views with r removed, each pair once."""
    out = np.zeros(len(rows))
    for k in range(len(rows)):
        s = rows[k]
        lo, hi = indptr[s], indptr[s + 1]
        acc = 0.0
        for i in range(lo, hi):
            r = indices[i]
            if not removed[r]:
                continue
            p = positions[r]
            for j in range(lo, hi):
                w = indices[j]
                # a pair of two removed views is counted from its lower view index
                if w == r or not selected[w] or (removed[w] and w < r):
                    continue
                acc += _pair_c(samples[s, 0], samples[s, 1], samples[s, 2], normals[s, 0], normals[s, 1],
                               normals[s, 2], p, positions[w], dmax[s], k1, a1, k3, a3)
        out[k] = acc
    return out


def pair_contribution(sample, normal, p1, p2, d_max, k1=K1, alpha1=ALPHA1, k3=K3, alpha3=ALPHA3) -> float:
    """c(s, V1, V2) of one sample (3,), unit normal (3,) and two view positions (3,), d_max in m."""
    s = np.asarray(sample, dtype=np.float64)
    n = np.asarray(normal, dtype=np.float64)
    return float(_pair_c(s[0], s[1], s[2], n[0], n[1], n[2], np.asarray(p1, dtype=np.float64),
                         np.asarray(p2, dtype=np.float64), float(d_max), k1, alpha1, k3, alpha3))


def _check_visible(visible, n_s: int, n_v: int, sort: bool = True) -> sp.csr_matrix:
    vis = sp.csr_matrix(visible)
    if vis.shape != (n_s, n_v):
        raise InputError(f"visible: expected shape ({n_s}, {n_v}) (samples x views), got {vis.shape}")
    if sort:
        vis.sort_indices()
    return vis


def reconstructability(samples, normals, positions, visible, d_max, k1=K1, alpha1=ALPHA1, k3=K3,
                       alpha3=ALPHA3, h_cap: float = np.inf) -> np.ndarray:
    """H(s, V) for samples (S, 3) m with unit normals (S, 3), views at positions (V, 3) m -> (S,) float64.

    `visible` (S, V) sparse bool is v(s, V_i) (see `visibility`); d_max scalar or (S,) m. With a finite
    h_cap a sample stops accumulating once H >= h_cap (its value is then >= h_cap, not exact): the
    threshold test H >= H_T stays exact for h_cap >= H_T and dense view sets cost O(k) instead of O(k^2).
    """
    samples = _as_points("samples", samples)
    normals = _as_points("normals", normals, len(samples))
    positions = _as_points("positions", positions)
    vis = _check_visible(visible, len(samples), len(positions))
    dmax = _broadcast_dmax(d_max, len(samples))
    return _h_rows(np.arange(len(samples), dtype=np.int64), vis.indptr.astype(np.int64),
                   vis.indices.astype(np.int64), np.ones(len(positions), dtype=np.bool_), samples, normals,
                   positions, dmax, float(k1), float(alpha1), float(k3), float(alpha3), float(h_cap))


class ViewGains:
    """Repeated gain queries for a greedy view selection: the inputs are checked and converted once.

    samples (S, 3) m, unit normals (S, 3), view positions (V, 3) m, visible (S, V) sparse bool
    (`visibility`), d_max scalar or (S,) m; Smith et al. constants as in `reconstructability`. The
    gains sum over each sample's views in the order `visible` stores them (it is not re-sorted).
    """

    def __init__(self, samples, normals, positions, visible, d_max, k1=K1, alpha1=ALPHA1, k3=K3, alpha3=ALPHA3):
        self.samples = _as_points("samples", samples)
        self.normals = _as_points("normals", normals, len(self.samples))
        self.positions = _as_points("positions", positions)
        self.visible = _check_visible(visible, len(self.samples), len(self.positions), sort=False)
        self._indptr = self.visible.indptr.astype(np.int64)
        self._indices = self.visible.indices.astype(np.int64)
        self.d_max = _broadcast_dmax(d_max, len(self.samples))
        self._constants = (float(k1), float(alpha1), float(k3), float(alpha3))

    def gain(self, view: int, rows, selected) -> np.ndarray:
        """Increase of H (k,) of the samples `rows` (k,) when view `view` joins the views with
        selected (V,) bool: for each, the sum over the selected views w that see it of c(s, view, w)."""
        return _gain_rows(np.asarray(rows, dtype=np.int64), int(view), self._indptr, self._indices,
                          np.asarray(selected, dtype=np.bool_), self.samples, self.normals, self.positions,
                          self.d_max, *self._constants)

    def h(self, rows, selected, h_cap: float = np.inf) -> np.ndarray:
        """H (k,) of the samples `rows` (k,) over the views with selected (V,) bool, summed up to h_cap (as
        `reconstructability` of those views' columns: the same value)."""
        return _h_rows(np.asarray(rows, dtype=np.int64), self._indptr, self._indices,
                       np.asarray(selected, dtype=np.bool_), self.samples, self.normals, self.positions,
                       self.d_max, *self._constants, float(h_cap))

    def loss(self, removed, rows, selected) -> np.ndarray:
        """Decrease of H (k,) of the samples `rows` (k,) when the views with removed (V,) bool leave
        the views with selected (V,) bool (every removed view selected): for each, the sum of
        c(s, r, w) over the pairs of selected views that see it with r removed (a pair of two removed
        views once), i.e. H(selected) - H(selected and not removed) up to rounding."""
        return _loss_rows(np.asarray(rows, dtype=np.int64), np.asarray(removed, dtype=np.bool_), self._indptr,
                          self._indices, np.asarray(selected, dtype=np.bool_), self.samples, self.normals,
                          self.positions, self.d_max, *self._constants)

def reconstructability_gain(view: int, samples, normals, positions, visible: sp.csr_matrix, selected,
                            d_max, rows=None, k1=K1, alpha1=ALPHA1, k3=K3, alpha3=ALPHA3) -> tuple[np.ndarray, np.ndarray]:
    """Increase of H when view `view` joins the selected views: for each sample s that sees it,
    sum over the selected views w that see s of c(s, view, w).

    `visible` (S, V) CSR bool, `selected` (V,) bool, d_max scalar or (S,) m; `rows` optionally restricts
    the samples. Returns (sample indices (k,), gains (k,)).
    """
    vis = _check_visible(visible, np.shape(samples)[0], np.shape(positions)[0])
    gains = ViewGains(samples, normals, positions, vis, d_max, k1, alpha1, k3, alpha3)
    if rows is None:
        rows = np.flatnonzero(gains.visible[:, view].toarray().ravel())
    rows = np.asarray(rows, dtype=np.int64)
    return rows, gains.gain(view, rows, selected)
