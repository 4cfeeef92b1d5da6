"""Polyfit's planes (§3.4.1): iterated RANSAC with the paper's merging (theta_t, N_t, PCA refit), and
vertical footprint planes where the proxy lacks a facade.

Planes are stored as n . p + d = 0 with unit n; coordinates LOCAL metres.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np
import shapely

from semplan_ops.core.params import TargetParams
from semplan_ops.targets.outlines import alpha_triangles

# RANSAC hypotheses per round: with >= 10 % inliers the best plane is found with near certainty.
_RANSAC_ITERATIONS = 1000
# A round stops early once this is the probability of having drawn an all-inlier triple of the best plane.
_RANSAC_CONFIDENCE = 0.99999999


@dataclass
class Planes:
    """Planes n . p + d = 0: normal (K, 3) unit, offset (K,), support list of (n_k,) point indices."""

    normal: np.ndarray
    offset: np.ndarray
    support: list

    def __len__(self):
        return len(self.offset)


def _pca_plane(pts):
    c = pts.mean(axis=0)
    _, _, vt = np.linalg.svd(pts - c, full_matrices=False)
    n = vt[-1]
    return n, -float(n @ c)


@numba.njit(cache=True)
def _ransac_plane(points, picks, threshold, confidence):
    """The plane of the most inliers (|n . p + d| <= threshold, m; ties: the smaller inlier RMSE) among
    the planes through the point triples `picks` (K, 3) of uniform [0, 1) draws (scaled to indices into
    points (N, 3)), tried in order, stopping once a triple of the best plane's inliers has been drawn
    with probability `confidence` -> (n (3,) unit, d, inlier count). Sequential, so a seed gives one
    answer. Degenerate triples (repeated or collinear points) count as tried."""
    n_pts = len(points)
    best_n = np.zeros(3)
    best_d = 0.0
    best_count = -1
    best_sse = math.inf
    limit = len(picks)
    it = 0
    while it < limit:
        i = min(int(picks[it, 0] * n_pts), n_pts - 1)
        j = min(int(picks[it, 1] * n_pts), n_pts - 1)
        k = min(int(picks[it, 2] * n_pts), n_pts - 1)
        it += 1
        if i == j or j == k or i == k:
            continue
        ax, ay, az = points[j, 0] - points[i, 0], points[j, 1] - points[i, 1], points[j, 2] - points[i, 2]
        bx, by, bz = points[k, 0] - points[i, 0], points[k, 1] - points[i, 1], points[k, 2] - points[i, 2]
        nx, ny, nz = ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx
        length = math.sqrt(nx * nx + ny * ny + nz * nz)
        if length < 1e-12:
            continue
        nx, ny, nz = nx / length, ny / length, nz / length
        d = -(nx * points[i, 0] + ny * points[i, 1] + nz * points[i, 2])
        count = 0
        sse = 0.0
        for m in range(n_pts):
            r = abs(nx * points[m, 0] + ny * points[m, 1] + nz * points[m, 2] + d)
            if r <= threshold:
                count += 1
                sse += r * r
        if count > best_count or (count == best_count and sse < best_sse):
            best_n[0], best_n[1], best_n[2] = nx, ny, nz
            best_d, best_count, best_sse = d, count, sse
            w = count / n_pts
            p_all = w * w * w
            if p_all >= 1.0:
                limit = it
            elif p_all > 0.0:
                limit = min(limit, int(math.ceil(math.log(1.0 - confidence) / math.log(1.0 - p_all))))
    return best_n, best_d, best_count


def detect_planes(points: np.ndarray, normals: np.ndarray, params: TargetParams = TargetParams(),
                  seed: int = 0) -> Planes:
    """Iterated RANSAC on points (N, 3) with normals (N, 3); one seed gives one answer.

    Each round takes the best plane of the remaining points (`_ransac_plane`: most inliers within
    `ransac_distance_m`, at most _RANSAC_ITERATIONS hypotheses), keeps its inliers whose normal is within
    `ransac_normal_deg` of the plane's, refits it by PCA and removes them; it stops when fewer than
    `ransac_min_points` remain or three rounds in a row find no acceptable plane. (open3d's
    segment_plane, which this replaces, draws its hypotheses on several threads and gave different
    planes for the same seed from one run to the next.)
    """
    rng = np.random.default_rng(seed)
    points = np.ascontiguousarray(points, dtype=np.float64)
    cos_n = np.cos(np.radians(params.ransac_normal_deg))
    remaining = np.arange(len(points))
    out_n, out_d, out_s = [], [], []
    misses = 0
    while len(remaining) >= params.ransac_min_points and misses < 3:
        pts = points[remaining]
        n, d, count = _ransac_plane(pts, rng.random((_RANSAC_ITERATIONS, 3)), float(params.ransac_distance_m),
                                    _RANSAC_CONFIDENCE)
        if count < 0:
            break  # no triple spans a plane: the remaining points are (nearly) collinear
        inl = np.flatnonzero(np.abs(pts @ n + d) <= params.ransac_distance_m)
        good = inl[np.abs(normals[remaining[inl]] @ n) >= cos_n]
        if len(good) < params.ransac_min_points:
            # a plane across several surfaces (normals disagree): drop its agreeing few, or all if none
            misses += 1
            remaining = np.delete(remaining, good if len(good) else inl)
            continue
        misses = 0
        idx = remaining[good]
        n, d = _pca_plane(points[idx])
        # re-collect inliers of the refitted plane among the remaining points (RANSAC's model is noisy)
        dist = np.abs(pts @ n + d)
        take = (dist <= params.ransac_distance_m) & (np.abs(normals[remaining] @ n) >= cos_n)
        idx = remaining[take] if take.sum() >= len(good) else idx
        out_n.append(n)
        out_d.append(d)
        out_s.append(idx)
        remaining = np.setdiff1d(remaining, idx, assume_unique=True)
    return Planes(np.array(out_n).reshape(-1, 3), np.array(out_d, dtype=np.float64), out_s)


def merge_planes(points: np.ndarray, planes: Planes, params: TargetParams = TargetParams()) -> Planes:
    """The paper's plane merging: plane pairs in increasing angle order are merged when their angle is
    below theta_t (`merge_angle_deg`) and more than N_t (`merge_support_fraction` of the smaller support
    set) of the smaller set lies within `ransac_distance_m` of the other plane; the merged support is
    refitted by PCA and the search restarts until no pair qualifies."""
    normal = [n for n in planes.normal]
    offset = list(planes.offset)
    support = list(planes.support)
    cos_t = np.cos(np.radians(params.merge_angle_deg))
    while len(normal) > 1:
        nrm = np.array(normal)
        cosang = np.abs(nrm @ nrm.T)
        iu, ju = np.triu_indices(len(normal), 1)
        c = cosang[iu, ju]
        cand = np.flatnonzero(c > cos_t)
        merged = False
        for k in cand[np.argsort(-c[cand], kind="stable")]:
            i, j = int(iu[k]), int(ju[k])
            small, big = (i, j) if len(support[i]) <= len(support[j]) else (j, i)
            near = np.abs(points[support[small]] @ normal[big] + offset[big]) <= params.ransac_distance_m
            if near.sum() > params.merge_support_fraction * len(support[small]):
                idx = np.union1d(support[i], support[j])
                n, d = _pca_plane(points[idx])
                for r in (j, i):
                    del normal[r], offset[r], support[r]
                normal.append(n)
                offset.append(d)
                support.append(idx)
                merged = True
                break
        if not merged:
            break
    return Planes(np.array(normal).reshape(-1, 3), np.array(offset, dtype=np.float64), support)


def _alpha_triangles(uv, radius):
    """The metric alpha shape's cells (`outlines.alpha_triangles`) of uv (n, 2) as shapely polygons."""
    return shapely.polygons(alpha_triangles(uv, radius)) if len(uv) >= 3 else np.empty(0, dtype=object)


def footprint_walls(points: np.ndarray, normal: np.ndarray, offset: np.ndarray, base_z: float,
                    alpha_radius: float, params: TargetParams = TargetParams(),
                    every_edge: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Vertical planes along the building footprint where no detected plane runs: the proxy's walls are
    often missing (nadir imagery) or cut off at the mesh border, and Polyfit can only close a model with
    planes it has. Footprint = alpha shape (circumradius <= alpha_radius, m) of the samples' xy,
    simplified by Douglas-Peucker (`simplify_tolerance_m`); each outline edge longer than 2 alpha_radius
    gets a vertical plane unless a detected plane within `merge_angle_deg` passes within
    max(2 ransac_distance_m, simplify_tolerance_m) of both its ends (at mid height), or the region comes
    down to the ground there (10th percentile of z of the samples within alpha_radius of the edge,
    away from its ends, less than `building_min_height_m` above base_z, m): a slope reaching the
    ground needs no wall (every_edge=True skips this test).

    points (N, 3) samples; normal (K, 3), offset (K,) detected planes. Returns wall normals (W, 3),
    offsets (W,), without support points (the selection takes them only to close the surface).
    """
    xy = points[:, :2]
    empty = (np.zeros((0, 3)), np.zeros(0))
    cells = _alpha_triangles(xy, alpha_radius)
    if not len(cells):
        return empty
    shape = shapely.simplify(shapely.coverage_union_all(cells), params.simplify_tolerance_m)
    rings = [np.asarray(r.coords) for g in getattr(shape, "geoms", [shape]) if g.geom_type == "Polygon"
             for r in [g.exterior, *g.interiors]]
    if not rings:
        return empty
    seg = np.vstack([np.stack([r[:-1], r[1:]], axis=1) for r in rings])
    vec = seg[:, 1] - seg[:, 0]
    length = np.linalg.norm(vec, axis=1)
    # shorter edges are mostly alpha-shape chamfers at concave corners, not missing walls
    long_edge = length > 2.0 * alpha_radius
    seg, vec, length = seg[long_edge], vec[long_edge], length[long_edge]
    if not len(seg):
        return empty
    wn = np.column_stack([vec[:, 1], -vec[:, 0], np.zeros(len(vec))]) / length[:, None]
    wd = -np.einsum("ij,ij->i", wn[:, :2], seg[:, 0])
    zmid = 0.5 * (points[:, 2].min() + points[:, 2].max())
    ends = np.concatenate([seg, np.full((len(seg), 2, 1), zmid)], axis=2)          # (W, 2, 3)
    tol = max(2 * params.ransac_distance_m, params.simplify_tolerance_m)
    if len(offset):
        parallel = np.abs(wn @ normal.T) > np.cos(np.radians(params.merge_angle_deg))   # (W, K)
        dist = np.abs(np.einsum("wej,kj->wek", ends, normal) + offset)                  # (W, 2, K)
        covered = (parallel & (dist.max(axis=1) <= tol)).any(axis=1)
    else:
        covered = np.zeros(len(seg), dtype=bool)
    # xy distance of every sample to every uncovered edge: is the region high (cut off) along it?
    open_edges = np.flatnonzero(~covered)
    rel = xy[None, :, :] - seg[open_edges, None, 0]                                  # (W', N, 2)
    along = np.einsum("wnj,wj->wn", rel, vec[open_edges]) / length[open_edges, None]      # m
    gap = np.linalg.norm(rel - (along / length[open_edges, None])[..., None] * vec[open_edges, None], axis=2)
    # the edge's ends are left out: the adjacent facades' feet lie there
    inner = (along >= alpha_radius) & (along <= length[open_edges, None] - alpha_radius)
    high = np.zeros(len(seg), dtype=bool)
    for w, near in zip(open_edges, (gap <= alpha_radius) & inner):
        high[w] = every_edge or (near.any() and
                                 np.percentile(points[near, 2], 10) - base_z >= params.building_min_height_m)
    return wn[high], wd[high]
