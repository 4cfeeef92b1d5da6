"""Lightweight polygonal building models by Polyfit (Nan & Wonka 2017), §3.4.1 of the paper.

One building region at a time: connected building faces of the proxy mesh -> area-proportional point
cloud (plus the ground plane that closes the 2.5D proxy from below) -> RANSAC planes with the paper's
merging (theta_t, N_t, PCA refit), completed by vertical footprint planes where a facade is missing ->
candidate faces from the arrangement of all planes inside the enlarged bounding box -> data fitting /
model complexity / point coverage terms -> binary program with the "0 or 2 faces per edge" constraints
solved exactly by HiGHS (`scipy.optimize.milp`) -> a closed, outward-oriented polygonal surface.

All coordinates are LOCAL metres (x east, y north, z up). Planes are stored as n . p + d = 0 with unit n.
"""

from __future__ import annotations

import time
import warnings
from collections import defaultdict, deque
from dataclasses import dataclass

import numpy as np
import open3d as o3d
import pandas as pd
import shapely
from mapbox_earcut import triangulate_float64
from scipy import sparse
from scipy.optimize import Bounds, LinearConstraint, milp
from scipy.sparse.csgraph import connected_components
from scipy.spatial import Delaunay, QhullError

from semplan_ops.core.labels import BUILDING
from semplan_ops.targets.outlines import circumradii
from semplan_ops.core.params import TargetParams
from semplan_ops.core.errors import BuildingWarning, InputError

#: Columns of the building polygon table.
COLUMNS = ["building_id", "face_id", "vertices", "nx", "ny", "nz", "area"]

# Numerical tolerances (not tuning parameters): side-of-line test in the arrangement, vertex snapping.
_SIDE_TOL_M = 1e-7
_SNAP_M = 1e-5
# Vertices closer than this (m) are the same point for face adjacency (meshes split at texture seams).
_WELD_M = 1e-3
# RANSAC hypotheses per round: with >= 10 % inliers the best plane is found with near certainty.
_RANSAC_ITERATIONS = 1000
# Percentile of the ground heights around a building taken as its base (low, robust to walls' feet).
_BASE_PERCENTILE = 10.0


# --------------------------------------------------------------------------------------------------
# Building regions
# --------------------------------------------------------------------------------------------------

def _check_mesh(vertices, faces, face_labels):
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    face_labels = np.asarray(face_labels)
    if vertices.ndim != 2 or vertices.shape[1] != 3:
        raise InputError(f"vertices must be (V, 3), got {vertices.shape}")
    if faces.ndim != 2 or faces.shape[1] != 3:
        raise InputError(f"faces must be (F, 3), got {faces.shape}")
    if face_labels.shape != (len(faces),):
        raise InputError(f"face_labels must be (F,) = ({len(faces)},), got {face_labels.shape}")
    if len(faces) and (faces.min() < 0 or faces.max() >= len(vertices)):
        raise InputError(f"faces index vertices outside [0, {len(vertices)}): "
                           f"min {faces.min()}, max {faces.max()}")
    return vertices, faces, face_labels


def face_adjacency(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Pairs of faces sharing an edge, (M, 2) int64 (non-manifold edges chain their faces).

    Vertices at the same position (1 mm grid) count as one: meshes split at texture seams stay connected.
    """
    _, weld = np.unique(np.round(vertices / _WELD_M).astype(np.int64), axis=0, return_inverse=True)
    wf = weld.ravel()[faces]
    edges = np.sort(wf[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    key = edges[:, 0] * np.int64(len(vertices)) + edges[:, 1]
    order = np.argsort(key, kind="stable")
    ks, fid = key[order], order // 3
    same = ks[1:] == ks[:-1]
    return np.stack([fid[:-1][same], fid[1:][same]], axis=1)


def _face_areas(vertices, faces):
    tri = vertices[faces]
    return 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)


def building_regions(vertices: np.ndarray, faces: np.ndarray, face_labels: np.ndarray,
                     params: TargetParams = TargetParams()) -> tuple[list[np.ndarray], list[dict]]:
    """Connected building regions of the mesh (§3.4.1 preprocessing).

    vertices (V, 3) float64 LOCAL m, faces (F, 3) int64, face_labels (F,) planner codes. Faces labelled
    building (code 3) are grouped into components connected through shared edges; a component is kept
    when its area >= `building_min_area_m2` (m^2) and its height difference (max - min vertex z, m)
    >= `building_min_height_m`. Returns (regions: list of (n_i,) int64 face indices, rejections: list of
    dicts with faces, area_m2, height_m, reason), both in component order.
    """
    vertices, faces, face_labels = _check_mesh(vertices, faces, face_labels)
    is_bld = face_labels == BUILDING
    if not is_bld.any():
        return [], []
    pairs = face_adjacency(vertices, faces)
    pairs = pairs[is_bld[pairs[:, 0]] & is_bld[pairs[:, 1]]]
    bld = np.flatnonzero(is_bld)
    local = np.full(len(faces), -1, dtype=np.int64)
    local[bld] = np.arange(len(bld))
    graph = sparse.coo_matrix((np.ones(len(pairs)), (local[pairs[:, 0]], local[pairs[:, 1]])),
                              shape=(len(bld), len(bld)))
    n_comp, comp = connected_components(graph, directed=False)
    areas = _face_areas(vertices, faces[bld])
    comp_area = np.bincount(comp, weights=areas, minlength=n_comp)
    fz = vertices[faces[bld], 2]
    zmax = np.full(n_comp, -np.inf)
    zmin = np.full(n_comp, np.inf)
    np.maximum.at(zmax, comp, fz.max(axis=1))
    np.minimum.at(zmin, comp, fz.min(axis=1))
    height = zmax - zmin
    order = np.argsort(comp, kind="stable")
    split = np.split(bld[order], np.cumsum(np.bincount(comp, minlength=n_comp))[:-1])
    regions, rejections = [], []
    for c in range(n_comp):
        if comp_area[c] < params.building_min_area_m2:
            reason = f"area {comp_area[c]:.1f} m^2 < building_min_area_m2 = {params.building_min_area_m2}"
        elif height[c] < params.building_min_height_m:
            reason = f"height difference {height[c]:.2f} m < building_min_height_m = {params.building_min_height_m}"
        else:
            regions.append(split[c])
            continue
        rejections.append({"faces": int(len(split[c])), "area_m2": float(comp_area[c]),
                           "height_m": float(height[c]), "reason": reason})
    return regions, rejections


def region_base_heights(vertices: np.ndarray, faces: np.ndarray, face_labels: np.ndarray,
                        regions: list[np.ndarray], pairs: np.ndarray | None = None) -> np.ndarray:
    """Base height (m) closing each 2.5D building region from below: a low percentile of the vertex z
    of the non-building faces adjacent to the region, or of the region's own vertices when it has none.

    regions: list of (n_i,) face indices; pairs (M, 2) from `face_adjacency` (computed when None).
    Returns (R,) float64.
    """
    if pairs is None:
        pairs = face_adjacency(vertices, faces)
    region_of = np.full(len(faces), -1, dtype=np.int64)
    for r, region in enumerate(regions):
        region_of[region] = r
    not_bld = face_labels != BUILDING
    both = np.concatenate([pairs, pairs[:, ::-1]])
    hit = (region_of[both[:, 0]] >= 0) & not_bld[both[:, 1]]
    rid, nb = region_of[both[hit, 0]], both[hit, 1]
    out = np.empty(len(regions))
    order = np.argsort(rid, kind="stable")
    groups = np.split(nb[order], np.cumsum(np.bincount(rid, minlength=len(regions)))[:-1])
    for r, region in enumerate(regions):
        ring = np.unique(groups[r])
        z = vertices[faces[ring if len(ring) else region], 2]
        out[r] = np.percentile(z, _BASE_PERCENTILE)
    return out


def sample_region(vertices: np.ndarray, faces: np.ndarray, region: np.ndarray, spacing_m: float,
                  seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Area-proportional random samples of a face set: about area / spacing_m^2 points.

    Returns points (N, 3) LOCAL m and their faces' unit normals (N, 3). Deterministic for a seed.
    """
    rng = np.random.default_rng(seed)
    tri = vertices[faces[region]]
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    dbl = np.linalg.norm(cross, axis=1)
    expected = 0.5 * dbl / spacing_m ** 2
    counts = np.floor(expected).astype(np.int64)
    counts += rng.random(len(expected)) < expected - counts
    which = np.repeat(np.arange(len(tri)), counts)
    r1, r2 = rng.random(len(which)), rng.random(len(which))
    flip = r1 + r2 > 1.0
    r1[flip], r2[flip] = 1.0 - r1[flip], 1.0 - r2[flip]
    t = tri[which]
    points = t[:, 0] + r1[:, None] * (t[:, 1] - t[:, 0]) + r2[:, None] * (t[:, 2] - t[:, 0])
    normals = cross[which] / np.maximum(dbl[which], 1e-300)[:, None]
    return points, normals


# --------------------------------------------------------------------------------------------------
# Planes: RANSAC + merging
# --------------------------------------------------------------------------------------------------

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


def detect_planes(points: np.ndarray, normals: np.ndarray, params: TargetParams = TargetParams(),
                  seed: int = 0) -> Planes:
    """Iterated RANSAC (open3d `segment_plane`) on points (N, 3) with normals (N, 3).

    Each round takes the best plane of the remaining points (inliers within `ransac_distance_m` whose
    normal is within `ransac_normal_deg` of the plane's), refits it by PCA and removes them; it stops
    when fewer than `ransac_min_points` remain or three rounds in a row find no acceptable plane.
    """
    o3d.utility.random.seed(seed)
    cos_n = np.cos(np.radians(params.ransac_normal_deg))
    remaining = np.arange(len(points))
    out_n, out_d, out_s = [], [], []
    misses = 0
    while len(remaining) >= params.ransac_min_points and misses < 3:
        pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points[remaining]))
        model, inl = pc.segment_plane(params.ransac_distance_m, 3, _RANSAC_ITERATIONS)
        inl = np.asarray(inl, dtype=np.int64)
        n = np.asarray(model[:3], dtype=np.float64)
        n /= np.linalg.norm(n)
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
        dist = np.abs(points[remaining] @ n + d)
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


# --------------------------------------------------------------------------------------------------
# Candidate faces: arrangement of the planes in the bounding box
# --------------------------------------------------------------------------------------------------

def _plane_frame(n, d, center):
    helper = np.array([0.0, 0.0, 1.0]) if abs(n[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    e1 = np.cross(n, helper)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    origin = center - (n @ center + d) * n
    return origin, e1, e2


def _clip(poly, labels, line, lab, keep_negative):
    """Clip a convex polygon (list of (u, v), outgoing-edge labels) to the side a u + b v + c <= 0
    (keep_negative) or >= 0 of `line`; returns (poly, labels) of the kept part; the new edge is `lab`."""
    a, b, c = line
    sgn = -1.0 if keep_negative else 1.0
    s = [sgn * (a * u + b * v + c) for u, v in poly]
    cls = [1 if x > _SIDE_TOL_M else (-1 if x < -_SIDE_TOL_M else 0) for x in s]
    out, out_lab = [], []
    m = len(poly)
    for k in range(m):
        q = (k + 1) % m
        cp, cq = cls[k], cls[q]
        if cp >= 0:
            out.append(poly[k])
            out_lab.append(lab if (cp == 0 and cq < 0) else labels[k])
            if cp > 0 and cq < 0:
                t = s[k] / (s[k] - s[q])
                out.append((poly[k][0] + t * (poly[q][0] - poly[k][0]), poly[k][1] + t * (poly[q][1] - poly[k][1])))
                out_lab.append(lab)
        elif cq > 0:
            t = s[k] / (s[k] - s[q])
            out.append((poly[k][0] + t * (poly[q][0] - poly[k][0]), poly[k][1] + t * (poly[q][1] - poly[k][1])))
            out_lab.append(labels[k])
    return out, out_lab


def _area2d(poly):
    u = np.array([p[0] for p in poly])
    v = np.array([p[1] for p in poly])
    return 0.5 * float(np.dot(u, np.roll(v, -1)) - np.dot(v, np.roll(u, -1)))


@dataclass
class Candidates:
    """Candidate faces of a plane arrangement.

    vertices (W, 3) LOCAL m (snapped); face_vertices list of (k,) int vertex ids, CCW seen from the
    side the plane normal points to; face_plane (N,) plane index; face_poly2d list of (k, 2) coords in
    the plane frame (frames[i] = origin, e1, e2); edge_faces dict (a, b) with a < b -> list of faces.
    """

    vertices: np.ndarray
    face_vertices: list
    face_plane: np.ndarray
    face_poly2d: list
    frames: list
    edge_faces: dict


def candidate_faces(normal: np.ndarray, offset: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                    max_faces: int | None = None) -> Candidates | None:
    """Arrangement of K planes (normal (K, 3), offset (K,)) clipped to the box [lo, hi] (3,) each, m.

    Each plane's box polygon is split by its intersection line with every other plane. Vertices are
    identified by the three planes (incl. box sides) meeting there, computed once per triple and snapped
    to a 1e-5 m grid so that faces of different planes share their edges exactly. Returns None as soon
    as the face count exceeds max_faces (the caller simplifies rather than waiting for a huge set).
    """
    k_planes = len(offset)
    box_n = np.vstack([-np.eye(3), np.eye(3)])
    box_d = np.concatenate([lo, -hi])
    all_n = np.vstack([normal, box_n])
    all_d = np.concatenate([offset, box_d])
    center = 0.5 * (lo + hi)
    radius = float(np.linalg.norm(hi - lo))
    vid: dict = {}
    vpos: list = []
    triple_cache: dict = {}
    faces_v, faces_p, faces_2d, frames = [], [], [], []

    def vertex_id(i, a, b, uv, frame):
        key = tuple(sorted((i, a, b)))
        if key not in triple_cache:
            mat = all_n[list(key)]
            if len(set(key)) == 3 and abs(np.linalg.det(mat)) > 1e-12:
                p = np.linalg.solve(mat, -all_d[list(key)])
            else:
                p = frame[0] + uv[0] * frame[1] + uv[1] * frame[2]
            triple_cache[key] = p
        p = triple_cache[key]
        snap = tuple(np.round(p / _SNAP_M).astype(np.int64))
        if snap not in vid:
            vid[snap] = len(vpos)
            vpos.append(p)
        return vid[snap]

    for i in range(k_planes):
        frame = _plane_frame(all_n[i], all_d[i], center)
        frames.append(frame)
        o, e1, e2 = frame

        def line_of(j):
            a, b, c = all_n[j] @ e1, all_n[j] @ e2, all_n[j] @ o + all_d[j]
            nrm = np.hypot(a, b)
            return None if nrm < 1e-9 else (a / nrm, b / nrm, c / nrm)

        poly = [(-radius, -radius), (radius, -radius), (radius, radius), (-radius, radius)]
        labels = [-1, -1, -1, -1]
        for j in range(k_planes, k_planes + 6):
            line = line_of(j)
            if line is None:
                continue
            poly, labels = _clip(poly, labels, line, j, keep_negative=True)
            if len(poly) < 3:
                break
        if len(poly) < 3 or _area2d(poly) < 1e-9:
            continue
        cells = [(poly, labels)]
        for j in range(k_planes):
            if j == i:
                continue
            line = line_of(j)
            if line is None:
                continue
            nxt = []
            for cpoly, clab in cells:
                s = [line[0] * u + line[1] * v + line[2] for u, v in cpoly]
                if max(s) > _SIDE_TOL_M and min(s) < -_SIDE_TOL_M:
                    for neg in (True, False):
                        p2, l2 = _clip(cpoly, clab, line, j, keep_negative=neg)
                        if len(p2) >= 3 and _area2d(p2) > 1e-9:
                            nxt.append((p2, l2))
                else:
                    nxt.append((cpoly, clab))
            cells = nxt
        if max_faces is not None and len(faces_v) + len(cells) > max_faces:
            return None
        for cpoly, clab in cells:
            ids = []
            m = len(cpoly)
            for k in range(m):
                v = vertex_id(i, clab[k - 1], clab[k], cpoly[k], frame)
                if not ids or ids[-1] != v:
                    ids.append(v)
            if len(ids) > 1 and ids[0] == ids[-1]:
                ids.pop()
            if len(ids) < 3:
                continue
            faces_v.append(np.array(ids, dtype=np.int64))
            faces_p.append(i)
            faces_2d.append(np.array(cpoly, dtype=np.float64))
    edge_faces: dict = defaultdict(list)
    for f, ids in enumerate(faces_v):
        for a, b in zip(ids, np.roll(ids, -1)):
            edge_faces[(min(a, b), max(a, b))].append(f)
    return Candidates(np.array(vpos).reshape(-1, 3), faces_v, np.array(faces_p, dtype=np.int64),
                      faces_2d, frames, dict(edge_faces))


# --------------------------------------------------------------------------------------------------
# Face terms and selection
# --------------------------------------------------------------------------------------------------

def _alpha_triangles(uv, radius):
    """Delaunay triangles of uv (n, 2) with circumradius <= radius: the cells of a metric alpha shape."""
    if len(uv) < 3:
        return np.empty(0, dtype=object)
    try:
        tri = Delaunay(uv)
    except QhullError:
        return np.empty(0, dtype=object)
    t = uv[tri.simplices]
    circ, _ = circumradii(t[:, 0], t[:, 1], t[:, 2])
    return shapely.polygons(t[circ <= radius])


def face_terms(cand: Candidates, points: np.ndarray, planes: Planes, alpha_radius: float):
    """Per candidate face: support points projecting inside it (N,) int, face area (N,) m^2 and the
    area of its plane's support alpha shape (circumradius <= alpha_radius, m) inside it (N,) m^2."""
    n_faces = len(cand.face_plane)
    count = np.zeros(n_faces, dtype=np.int64)
    area = np.zeros(n_faces)
    covered = np.zeros(n_faces)
    for i in range(len(planes)):
        fids = np.flatnonzero(cand.face_plane == i)
        if len(fids) == 0:
            continue
        o, e1, e2 = cand.frames[i]
        rel = points[planes.support[i]] - o
        uv = np.stack([rel @ e1, rel @ e2], axis=1)
        polys = np.array([shapely.Polygon(cand.face_poly2d[f]) for f in fids], dtype=object)
        area[fids] = shapely.area(polys)
        tree = shapely.STRtree(polys)
        hit = tree.query(shapely.points(uv), predicate="within")
        count[fids] = np.bincount(hit[1], minlength=len(fids))
        tris = _alpha_triangles(uv, alpha_radius)
        if len(tris):
            # Delaunay cells form a coverage (edge-matched, no overlaps): their fast coverage union is exact
            alpha = shapely.coverage_union_all(tris)
            covered[fids] = shapely.area(shapely.intersection(polys, alpha))
    return count, area, covered


def _drop_dangling(cand: Candidates) -> np.ndarray:
    """Faces that can be selected: a face with an edge no other face shares can never be in a closed
    surface (0 or 2 faces per edge); removing it may leave further such faces, so iterate."""
    alive = np.ones(len(cand.face_plane), dtype=bool)
    edge_items = list(cand.edge_faces.values())
    changed = True
    while changed:
        changed = False
        for fl in edge_items:
            live = [f for f in fl if alive[f]]
            if len(live) == 1:
                alive[live[0]] = False
                changed = True
    return alive


def select_faces(cand: Candidates, count: np.ndarray, area: np.ndarray, covered: np.ndarray,
                 n_points: int, box_area: float, params: TargetParams):
    """Binary program of Nan & Wonka: minimise lambda_f E_f + lambda_m E_m + lambda_c E_c subject to
    sum of selected faces at each edge in {0, 2}; sharp-edge indicators s_e >= x_f + x_g - 1 for faces of
    different planes at an edge. Returns (selected (N,) bool, info dict with milp_vars, milp_constraints,
    milp_status, objective)."""
    n_faces = len(cand.face_plane)
    alive = _drop_dangling(cand)
    fmap = np.full(n_faces, -1, dtype=np.int64)
    live = np.flatnonzero(alive)
    fmap[live] = np.arange(len(live))
    edges = []
    for fl in cand.edge_faces.values():
        lf = [int(fmap[f]) for f in fl if alive[f]]
        if len(lf) >= 2:
            edges.append(lf)
    info = {"milp_vars": 0, "milp_constraints": 0, "milp_status": "empty", "objective": 0.0}
    if not len(live) or not edges:
        return np.zeros(n_faces, dtype=bool), info
    nx = len(live)
    plane_of = cand.face_plane[live]
    sharp_edges = [e for e in edges if len(set(plane_of[e].tolist())) > 1]
    ny, ns = len(edges), len(sharp_edges)
    n_var = nx + ny + ns
    c = np.zeros(n_var)
    c[:nx] = (-params.lambda_fitting * count[live] / max(n_points, 1)
              + params.lambda_coverage * np.maximum(area[live] - covered[live], 0.0) / box_area)
    # normalised by all edges of the arrangement, as in Nan & Wonka's implementation
    c[nx + ny:] = params.lambda_complexity / max(len(cand.edge_faces), 1)
    rows, cols, vals = [], [], []
    for r, e in enumerate(edges):
        rows += [r] * (len(e) + 1)
        cols += e + [nx + r]
        vals += [1.0] * len(e) + [-2.0]
    a_eq = sparse.csr_matrix((vals, (rows, cols)), shape=(ny, n_var))
    rows, cols, vals = [], [], []
    r = 0
    for k, e in enumerate(sharp_edges):
        for a in range(len(e)):
            for b in range(a + 1, len(e)):
                if plane_of[e[a]] == plane_of[e[b]]:
                    continue
                rows += [r, r, r]
                cols += [e[a], e[b], nx + ny + k]
                vals += [1.0, 1.0, -1.0]
                r += 1
    constraints = [LinearConstraint(a_eq, 0, 0)]
    if r:
        constraints.append(LinearConstraint(sparse.csr_matrix((vals, (rows, cols)), shape=(r, n_var)), -np.inf, 1))
    res = milp(c, integrality=np.ones(n_var), bounds=Bounds(0, 1), constraints=constraints,
               options={"time_limit": params.milp_time_limit_s})
    info.update(milp_vars=int(n_var), milp_constraints=int(ny + r),
                milp_status={0: "optimal", 1: "limit"}.get(res.status, f"status {res.status}: {res.message}"))
    selected = np.zeros(n_faces, dtype=bool)
    if res.x is not None:
        info["objective"] = float(res.fun)
        selected[live] = res.x[:nx] > 0.5
    return selected, info


# --------------------------------------------------------------------------------------------------
# Assembling the model: merge coplanar faces, drop collinear vertices, orient outward
# --------------------------------------------------------------------------------------------------

def _merge_coplanar(face_vertices, face_plane):
    """Merge selected faces of one plane that share edges into one polygon when the union's boundary is
    a single loop (no holes, no pinch vertex); otherwise keep them. Returns (polygons, plane ids)."""
    out_v, out_p = [], []
    for i in np.unique(face_plane):
        fids = np.flatnonzero(face_plane == i)
        owner = {}
        for f in fids:
            ids = face_vertices[f]
            for a, b in zip(ids, np.roll(ids, -1)):
                owner.setdefault((min(a, b), max(a, b)), []).append(f)
        local = {f: k for k, f in enumerate(fids)}
        pr = [(local[fl[0]], local[fl[1]]) for fl in owner.values() if len(fl) == 2]
        if pr:
            pr = np.array(pr)
            g = sparse.coo_matrix((np.ones(len(pr)), (pr[:, 0], pr[:, 1])), shape=(len(fids), len(fids)))
            _, comp = connected_components(g, directed=False)
        else:
            comp = np.arange(len(fids))
        for cc in np.unique(comp):
            members = fids[comp == cc]
            loop = _single_boundary_loop([face_vertices[f] for f in members])
            if loop is None:
                out_v += [face_vertices[f] for f in members]
                out_p += [i] * len(members)
            else:
                out_v.append(loop)
                out_p.append(i)
    return out_v, np.array(out_p, dtype=np.int64)


def _single_boundary_loop(polys):
    if len(polys) == 1:
        return polys[0]
    directed = set()
    for ids in polys:
        directed.update(zip(ids.tolist(), np.roll(ids, -1).tolist()))
    boundary = [(a, b) for a, b in directed if (b, a) not in directed]
    nxt = {}
    for a, b in boundary:
        if a in nxt:
            return None
        nxt[a] = b
    start = boundary[0][0]
    loop = [start]
    while nxt[loop[-1]] != start:
        loop.append(nxt[loop[-1]])
        if len(loop) > len(boundary):
            return None
    return np.array(loop, dtype=np.int64) if len(loop) == len(boundary) else None


def _drop_degree2_vertices(polys):
    """Remove vertices with exactly two incident edges in the whole model: they lie on the line where
    their two faces meet, so dropping them keeps every edge shared by the same two faces."""
    nbr = defaultdict(set)
    for ids in polys:
        for a, b in zip(ids.tolist(), np.roll(ids, -1).tolist()):
            nbr[a].add(b)
            nbr[b].add(a)
    deg2 = {v for v, s in nbr.items() if len(s) == 2}
    return [np.array([v for v in ids.tolist() if v not in deg2], dtype=np.int64) for ids in polys]


def _orient_outward(polys, vertices):
    """Flags (n,) bool: reverse polygon k so that all are consistently oriented (opposite directions on
    each shared edge) with positive enclosed volume per connected shell."""
    owner = defaultdict(list)
    for k, ids in enumerate(polys):
        for a, b in zip(ids.tolist(), np.roll(ids, -1).tolist()):
            owner[(min(a, b), max(a, b))].append((k, a < b))
    flip = np.zeros(len(polys), dtype=bool)
    seen = np.zeros(len(polys), dtype=bool)
    adj = defaultdict(list)
    for items in owner.values():
        if len(items) == 2:
            (f, df), (g, dg) = items
            adj[f].append((g, df == dg))
            adj[g].append((f, df == dg))
    for s in range(len(polys)):
        if seen[s]:
            continue
        shell, queue = [s], deque([s])
        seen[s] = True
        while queue:
            f = queue.popleft()
            for g, same_dir in adj[f]:
                if not seen[g]:
                    seen[g] = True
                    flip[g] = flip[f] ^ same_dir
                    shell.append(g)
                    queue.append(g)
        vol = 0.0
        for k in shell:
            p = vertices[polys[k][::-1] if flip[k] else polys[k]]
            vol += float(np.einsum("ij,ij->i", np.repeat(p[:1], len(p) - 2, 0), np.cross(p[1:-1], p[2:])).sum())
        if vol < 0:
            flip[shell] = ~flip[shell]
    return flip


def _newell(p):
    n = np.cross(p, np.roll(p, -1, axis=0)).sum(axis=0)
    norm = np.linalg.norm(n)
    return n / max(norm, 1e-300), 0.5 * norm


def model_edges_closed(polygons: list) -> bool:
    """True when every edge of the polygons (list of (k, 3) arrays, m) is shared by exactly two of them
    (vertices matched on a 1e-6 m grid)."""
    if not polygons:
        return False
    allp = np.vstack(polygons)
    _, inv = np.unique(np.round(allp / 1e-6).astype(np.int64), axis=0, return_inverse=True)
    inv = inv.ravel()
    counts = defaultdict(int)
    start = 0
    for p in polygons:
        ids = inv[start:start + len(p)]
        start += len(p)
        for a, b in zip(ids.tolist(), np.roll(ids, -1).tolist()):
            if a != b:
                counts[(min(a, b), max(a, b))] += 1
    return all(c == 2 for c in counts.values())


def model_mesh(polygons: list) -> tuple[np.ndarray, np.ndarray]:
    """Triangulate planar polygons (list of (k, 3) arrays, m; convex or not) with earcut in each
    polygon's plane. Returns vertices (V, 3) and triangles (T, 3) int64, winding as the polygons'."""
    verts, tris, base = [], [], 0
    for p in polygons:
        n, _ = _newell(p)
        e1 = p[1] - p[0]
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(n, e1)
        uv = np.stack([(p - p[0]) @ e1, (p - p[0]) @ e2], axis=1)
        t = np.asarray(triangulate_float64(uv, np.array([len(p)], dtype=np.uint32)), dtype=np.int64).reshape(-1, 3)
        tris.append(t + base)
        verts.append(p)
        base += len(p)
    if not verts:
        return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64)
    return np.vstack(verts), np.vstack(tris)


# --------------------------------------------------------------------------------------------------
# One building, all buildings
# --------------------------------------------------------------------------------------------------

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


def _select_model(all_pts, normal, offset, support, base_support, base_z, lo, hi, box_area, alpha_radius,
                  params: TargetParams, report: dict):
    """Arrangement, face terms and binary program for one plane set (the ground plane z = base_z with
    support base_support is appended). Planes are dropped smallest-support first until the arrangement
    has at most `max_candidate_faces` faces. Updates report; returns (candidates, planes, selected (N,)
    bool, info) or a failure reason (str)."""
    up = np.array([0.0, 0.0, 1.0])
    order = np.argsort([-len(sp) for sp in support], kind="stable")
    n_use = len(order)
    report["simplified"] = False
    while True:
        use = order[:n_use]
        allp = Planes(np.vstack([normal[use], up]), np.append(offset[use], -base_z),
                      [support[k] for k in use] + [base_support])
        cand = candidate_faces(allp.normal, allp.offset, lo, hi, params.max_candidate_faces)
        if cand is not None:
            break
        if n_use <= 3:
            return (f"more than max_candidate_faces = {params.max_candidate_faces} candidates even with the "
                    f"3 largest planes")
        # the face count grows about cubically with the plane count: shrink by at least one plane, more
        # when far over the limit
        n_use = max(3, min(n_use - 1, int(0.8 * n_use)))
        report["simplified"] = True
    report.update(n_planes=len(allp), n_candidates=len(cand.face_plane))
    count, area, covered = face_terms(cand, all_pts, allp, alpha_radius)
    selected, info = select_faces(cand, count, area, covered, len(all_pts), box_area, params)
    report.update(milp_vars=info["milp_vars"], milp_constraints=info["milp_constraints"],
                  milp_status=info["milp_status"])
    return cand, allp, selected, info


def _empty_report() -> dict:
    """Report of one building region before reconstruction (every key always present)."""
    return {"n_points": 0, "n_planes": 0, "n_footprint_walls": 0, "n_candidates": 0, "milp_vars": 0,
            "milp_constraints": 0, "seconds": 0.0, "simplified": False, "status": "ok", "reason": "",
            "base_z": float("nan"), "milp_status": "", "closed": False}


def reconstruct_building(points: np.ndarray, normals: np.ndarray, base_z: float,
                         params: TargetParams = TargetParams(), seed: int = 0) -> tuple[list, list, dict]:
    """Polyfit model of one building from its samples points (N, 3), normals (N, 3) (LOCAL m) and base
    height base_z (m; a horizontal plane closing the 2.5D region from below).

    Returns (polygons: list of (k, 3) float64 vertex arrays CCW seen from outside, normals: list of (3,)
    outward unit normals, report dict). Detected planes are completed by `footprint_walls` where the
    proxy lacks a facade; when no closed surface is selected that way, the program is solved once more
    with a wall on every long footprint edge. status "skipped" for a degenerate region (all points on
    one plane, or fewer than three planes besides the ground), "failed" when even three planes give
    more than `max_candidate_faces` candidates or the program selects no closed surface.
    """
    t0 = time.perf_counter()
    report = {**_empty_report(), "n_points": int(len(points)), "base_z": float(base_z)}

    def done(status, reason, polys=(), norms=()):
        report.update(status=status, reason=reason, seconds=time.perf_counter() - t0)
        return list(polys), list(norms), report

    if len(points) < params.ransac_min_points:
        return done("skipped", f"degenerate region: {len(points)} samples < ransac_min_points = "
                               f"{params.ransac_min_points}")
    planes = merge_planes(points, detect_planes(points, normals, params, seed), params)
    # the ground plane replaces any detected plane that duplicates it (a strip of wall feet or ground)
    up = np.array([0.0, 0.0, 1.0])
    dup = (np.abs(planes.normal @ up) > np.cos(np.radians(params.merge_angle_deg))) & \
          (np.abs(-planes.offset / np.where(np.abs(planes.normal[:, 2]) > 0, planes.normal[:, 2], 1.0) - base_z)
           <= params.ransac_distance_m)
    keep = np.flatnonzero(~dup)
    if len(keep) < 2:
        return done("skipped", f"degenerate region: all points on one plane ({len(keep)} plane(s) found "
                               f"besides the ground); no volume to enclose")
    alpha_radius = max(params.alpha_m, 2.0 * params.sample_spacing_m)
    detected = (planes.normal[keep], planes.offset[keep], [planes.support[k] for k in keep])
    # footprint samples on the base plane: the 2.5D region's xy projection is the building's footprint
    base_pts = np.column_stack([points[:, :2], np.full(len(points), base_z)])
    all_pts = np.vstack([points, base_pts])
    lo = np.minimum(points.min(axis=0), [np.inf, np.inf, base_z])
    hi = points.max(axis=0)
    margin = max(1.0, 0.05 * float(np.linalg.norm(hi - lo)))
    lo, hi = lo - margin, hi + margin
    box_area = 2.0 * float(np.prod(hi - lo) * np.sum(1.0 / (hi - lo)))
    # first with footprint walls only where the region is cut off high; when nothing closes that way
    # (e.g. a dome reaching the ground), once more with a wall on every long footprint edge
    result, tried = None, set()
    for every_edge in (False, True):
        walls_n, walls_d = footprint_walls(points, detected[0], detected[1], base_z, alpha_radius, params,
                                           every_edge)
        if len(walls_d) in tried:
            break
        tried.add(len(walls_d))
        if len(detected[1]) + len(walls_d) < 3:
            continue
        report["n_footprint_walls"] = int(len(walls_d))
        result = _select_model(all_pts, np.vstack([detected[0], walls_n]), np.concatenate([detected[1], walls_d]),
                               detected[2] + [np.zeros(0, dtype=np.int64)] * len(walls_d),
                               np.arange(len(points), len(all_pts)), base_z, lo, hi, box_area, alpha_radius,
                               params, report)
        if isinstance(result, str) or result[2].any():
            break
    if result is None:
        return done("skipped", f"degenerate region: {len(detected[1])} plane(s) besides the ground and no "
                               f"footprint walls; need >= 3 to enclose a volume")
    if isinstance(result, str):
        return done("failed", result)
    cand, allp, selected, info = result
    if not selected.any():
        return done("failed", f"optimisation selected no faces (HiGHS: {info['milp_status']})")
    sel = np.flatnonzero(selected)
    polys, pl = _merge_coplanar([cand.face_vertices[f] for f in sel], cand.face_plane[sel])
    polys = _drop_degree2_vertices(polys)
    flip = _orient_outward(polys, cand.vertices)
    out_p, out_n = [], []
    for ids, i, f in zip(polys, pl, flip):
        p = cand.vertices[ids[::-1] if f else ids]
        out_p.append(p)
        out_n.append(-allp.normal[i] if f else allp.normal[i].copy())
    report["closed"] = model_edges_closed(out_p)
    if not report["closed"]:
        return done("failed", "selected faces do not form a closed surface", out_p, out_n)
    return done("ok", "", out_p, out_n)


def reconstruct_buildings(vertices: np.ndarray, faces: np.ndarray, face_labels: np.ndarray,
                          params: TargetParams = TargetParams()) -> tuple[pd.DataFrame, list[dict]]:
    """Polyfit models of all building regions of a labelled proxy mesh.

    vertices (V, 3) float64 LOCAL m, faces (F, 3) int64, face_labels (F,) planner codes (3 = building).
    Returns (table, reports). table columns: building_id int64, face_id int64, vertices (list of [x, y, z]
    LOCAL m, CCW seen from outside), nx, ny, nz (outward unit normal), area (m^2). reports: one dict per
    connected building region: building_id, n_region_faces, n_points (samples), n_planes (incl. the
    ground plane and footprint walls), n_footprint_walls, n_candidates, milp_vars, milp_constraints,
    seconds, simplified (planes dropped to meet max_candidate_faces), status "ok" | "skipped" | "failed",
    reason, base_z (m), milp_status ("optimal" | "limit" = time limit, best solution used), closed.
    Regions rejected by the area/height thresholds are reported as skipped with building_id -1. A mesh
    without building faces gives an empty table and a BuildingWarning.
    """
    vertices, faces, face_labels = _check_mesh(vertices, faces, face_labels)
    regions, rejections = building_regions(vertices, faces, face_labels, params)
    reports = [{"building_id": -1, "n_region_faces": r["faces"], **_empty_report(), "status": "skipped",
                "reason": r["reason"]} for r in rejections]
    if not (face_labels == BUILDING).any():
        warnings.warn("no building faces in the mesh: no building models", BuildingWarning, stacklevel=2)
    base = region_base_heights(vertices, faces, face_labels, regions) if regions else np.zeros(0)
    rows = []
    for b, (region, base_z) in enumerate(zip(regions, base)):
        pts, nrm = sample_region(vertices, faces, region, params.sample_spacing_m, seed=b)
        polys, norms, rep = reconstruct_building(pts, nrm, base_z, params, seed=b)
        reports.append({"building_id": b, "n_region_faces": int(len(region)), **rep})
        if rep["status"] != "ok":
            continue
        for k, (p, n) in enumerate(zip(polys, norms)):
            rows.append((b, k, p.tolist(), n[0], n[1], n[2], _newell(p)[1]))
    table = pd.DataFrame(rows, columns=COLUMNS)
    return table.astype({"building_id": "int64", "face_id": "int64", "nx": "float64", "ny": "float64",
                         "nz": "float64", "area": "float64"}), reports
