"""Outlines of non-building plane segments (§3.4.1, "Non-Building Area Photography Target Extraction").

Plane segmentation (§3.3.1, with its colour criterion) cuts ground and canopies into many small
segments; adjacent same-class segments are first merged into near-planar photo regions
(`merge_photo_regions`), so coarse classes become few large surface targets flown with regular strips.
For each region the faces are projected onto its fitted plane, the projected point set is
triangulated (Delaunay) and its metric alpha shape (triangles with circumradius <= alpha, holes
kept) is taken as the region's polygon; Douglas–Peucker then removes the jagged contour and the
polygon is lifted back to 3D on the plane. All coordinates are in the LOCAL metric frame (metres).

Plane frame convention (the package's one, core.geometry.plane_axes): for a unit normal n, `plane_axes`
gives in-plane unit axes u, v with (u, v, n) right-handed; a 2D point (x, y) of a plane n.p + d = 0 lifts to
p = o + x u + y v with o a point of the plane. A ring that is counter-clockwise in (x, y) is therefore
counter-clockwise seen from the side n points to.
"""

from __future__ import annotations

import heapq

import numba
import numpy as np
import pandas as pd
import scipy.sparse
import shapely
from scipy.spatial import Delaunay, QhullError

from semplan_ops.core.labels import CLASS_NAMES, GROUND, UNCLASSIFIED, VEGETATION, WATER
from semplan_ops.core.params import TargetParams
from semplan_ops.core.geometry import check_faces, check_per_face, check_vertices, face_adjacency_csr, face_areas, face_cross, plane_axes
from semplan_ops.core.errors import InputError

#: Classes that get an outline here (buildings go through Polyfit, unclassified gets no target).
OUTLINE_CLASSES = (GROUND, VEGETATION, WATER)

#: Columns of the `terrain_polygons` table, in order.
TERRAIN_POLYGON_COLUMNS = ("polygon_id", "segment_id", "class", "nx", "ny", "nz", "d", "geometry", "area_m2",
                           "segment_ids")

#: Planes whose normal is within 10 degrees of horizontal (|n_z| < sin 10 deg) are "near-vertical":
#: their side is taken from the mean face normal instead of n_z >= 0.
_NEAR_VERTICAL_NZ = float(np.sin(np.radians(10.0)))

#: Segments with at most this many faces skip the Delaunay/alpha-shape path (convex hull instead).
_HULL_MAX_FACES = 2

#: Triangles with less area than this (m^2) are numerically flat and ignored.
_FLAT_TRIANGLE_M2 = 1e-12

#: Triangles per batch of `_union_parts`.
_UNION_BATCH = 100_000

_SEGMENT_COLUMNS = ("segment_id", "nx", "ny", "nz", "d", "area", "cx", "cy", "cz")


_CLASS_NAME_ARRAY = np.array([CLASS_NAMES.get(c, "unclassified") for c in range(max(CLASS_NAMES) + 1)], dtype=object)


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


def _union_parts(tris: np.ndarray, owner: np.ndarray) -> np.ndarray:
    """Polygon parts (Q,) of the union of Delaunay triangles (T, 3, 2) whose owners (T,) never share an
    edge (each owner's triangles lie in a tile of their own). The union is taken over batches of whole
    owners of about `_UNION_BATCH` triangles, so only one batch of shapely triangles (~600 bytes each)
    is alive at a time."""
    order = np.argsort(owner, kind="stable")
    tris, owner = tris[order], owner[order]
    starts = np.flatnonzero(np.r_[True, owner[1:] != owner[:-1]])
    batch = starts // _UNION_BATCH
    cuts = np.r_[starts[np.r_[True, batch[1:] != batch[:-1]]], len(tris)]
    return np.concatenate([shapely.get_parts(_union(tris[a:b])) for a, b in zip(cuts[:-1], cuts[1:])])


def alpha_triangles(points: np.ndarray, alpha_m: float, cover: np.ndarray | None = None) -> np.ndarray:
    """The cells of the metric alpha shape of 2D points (N, 2), metres: the Delaunay triangles (T, 3, 2)
    whose circumradius is <= alpha_m (flat ones left out; none when the points are fewer than 3 or
    collinear). They form a coverage (edge-matched, no overlaps), so `shapely.coverage_union_all` of
    `shapely.polygons(...)` of them is the alpha shape.

    cover: optional (M, 3, 2) triangles known to belong to the region (the projected faces); a
    Delaunay triangle whose centroid lies inside one of them is kept whatever its circumradius, so
    mesh triangles coarser than alpha do not open false holes.
    """
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise InputError(f"alpha_shape: points must be (N, 2), got shape {pts.shape}")
    if not np.isfinite(alpha_m) or alpha_m <= 0:
        raise InputError(f"alpha_shape: alpha_m = {alpha_m} must be a positive number of metres")
    pts = np.unique(pts, axis=0)
    if len(pts) < 3:
        return np.empty((0, 3, 2))
    cover = None if cover is None else np.asarray(cover, dtype=np.float64).reshape(-1, 3, 2)
    tris, _ = _kept_triangles(pts, np.zeros(len(pts), np.int64), alpha_m, cover,
                              None if cover is None else np.zeros(len(cover), np.int64))
    return tris


def alpha_shape(points: np.ndarray, alpha_m: float, cover: np.ndarray | None = None):
    """Metric alpha shape of 2D points (N, 2), metres: the union of `alpha_triangles` (holes kept).
    Returns a shapely Polygon or MultiPolygon (empty Polygon when no triangle survives)."""
    return _union(alpha_triangles(points, alpha_m, cover))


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
    tris, tri_group = _kept_triangles(pts + shift[owner], owner, alpha_m,
                                      (tri + shift[group_of_face][:, None, :])[coarse], group_of_face[coarse])
    if not len(tris):
        return np.empty(0, dtype=object), np.empty(0, np.int64)
    parts = _union_parts(tris, tri_group)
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


# Photo regions: merging adjacent same-class plane segments into near-planar regions (see
# merge_photo_regions). Kernels work on segment rows 0..K-1.


@numba.njit(cache=True)
def _fit_plane(a, s, q, ref_n):
    """Area-weighted least-squares plane of surface moments (area a, first moment s (3,), second
    moment q (3, 3)): unit normal (3,) on the side of ref_n, and the area centroid (3,)."""
    c = s / a
    cov = q - np.outer(s, c)
    n = np.linalg.eigh(cov)[1][:, 0].copy()
    if n[0] * ref_n[0] + n[1] * ref_n[1] + n[2] * ref_n[2] < 0:
        n = -n
    return n, c


@numba.njit(cache=True)
def _seg_excess(m, n, c, hull_ptr, hull_xyz, thick, seg_normal):
    """Upper bound of |n.(p - c)| over the vertices p of segment m: its vertices lie within thick[m]
    of its own plane, inside the convex hull of their projections (hull_xyz rows hull_ptr[m]..), so
    the maximum is at a hull corner plus the thickness term. Also returns a bound of max |p - c|
    (farthest corner plus the thickness)."""
    far, reach = 0.0, 0.0
    for h in range(hull_ptr[m], hull_ptr[m + 1]):
        r0, r1, r2 = hull_xyz[h, 0] - c[0], hull_xyz[h, 1] - c[1], hull_xyz[h, 2] - c[2]
        far = max(far, abs(n[0] * r0 + n[1] * r1 + n[2] * r2))
        reach = max(reach, np.sqrt(r0 * r0 + r1 * r1 + r2 * r2))
    nm = seg_normal[m]
    return far + thick[m] * abs(n[0] * nm[0] + n[1] * nm[1] + n[2] * nm[2]), reach + thick[m]


@numba.njit(cache=True)
def _push_neighbours(heap, m, n, region, seg_class, seg_normal, adj_ptr, adj_nbr):
    """Push the unassigned same-class neighbours of segment m, keyed by -|cos| to the plane normal n."""
    for j in range(adj_ptr[m], adj_ptr[m + 1]):
        b = adj_nbr[j]
        if region[b] < 0 and seg_class[b] == seg_class[m]:
            nb = seg_normal[b]
            heapq.heappush(heap, (-abs(n[0] * nb[0] + n[1] * nb[1] + n[2] * nb[2]), b))


@numba.njit(cache=True)
def _grow_photo_regions(order, seg_class, seg_normal, m0, m1, m2, hull_ptr, hull_xyz, thick, adj_ptr, adj_nbr,
                        cos_limit, flatness):
    """Greedy region growing over the segment adjacency (CSR adj_ptr/adj_nbr), seeds in `order`,
    neighbours best-first (most parallel to the region plane when pushed).

    A neighbour of the same class joins when its normal is within the class angle of the region plane
    (|cos| >= cos_limit[class]) and the refitted plane keeps every member within flatness[class].
    Members are re-checked only when a cheap bound (old residual envelope + how far the plane moved
    over the region's reach) exceeds the tolerance, so large regions grow in O(1) per neighbour.
    Returns region (K,) (-1 for rows not in `order`), and per region: seed row, unit normal, centroid.
    """
    k = len(seg_class)
    region = np.full(k, -1, np.int64)
    seed_of = np.empty(len(order), np.int64)
    normal_of = np.empty((len(order), 3))
    centroid_of = np.empty((len(order), 3))
    members = np.empty(k, np.int64)
    n_regions = 0
    for seed in order:
        if region[seed] >= 0:
            continue
        r = n_regions
        n_regions += 1
        cls = seg_class[seed]
        region[seed] = r
        members[0] = seed
        n_mem = 1
        a, s, q = m0[seed], m1[seed].copy(), m2[seed].copy()
        n, c = _fit_plane(a, s, q, seg_normal[seed])
        envelope, reach = _seg_excess(seed, n, c, hull_ptr, hull_xyz, thick, seg_normal)
        # Best-first: the most coplanar neighbour first, so the flat bulk fixes the plane before
        # the region's rim (slopes, kerbs) is tested against it.
        heap = [(0.0, seed)]  # typed (priority, row) list for numba, emptied before use
        heap.pop()
        _push_neighbours(heap, seed, n, region, seg_class, seg_normal, adj_ptr, adj_nbr)
        while heap:
            cand = heapq.heappop(heap)[1]
            if region[cand] >= 0:
                continue
            nc = seg_normal[cand]
            if abs(n[0] * nc[0] + n[1] * nc[1] + n[2] * nc[2]) < cos_limit[cls]:
                continue
            a2, s2, q2 = a + m0[cand], s + m1[cand], q + m2[cand]
            n2, c2 = _fit_plane(a2, s2, q2, n)
            own, own_reach = _seg_excess(cand, n2, c2, hull_ptr, hull_xyz, thick, seg_normal)
            if own > flatness[cls]:
                continue
            shift = np.sqrt(((c2 - c) ** 2).sum())
            # |n2.(p - c2)| <= |n.(p - c)| + |n2 - n| |p - c2| + |n.(c - c2)| for every member point p.
            reach2 = reach + shift
            bound = envelope + np.sqrt(((n2 - n) ** 2).sum()) * reach2 + abs((n * (c - c2)).sum())
            if bound > flatness[cls]:
                bound, reach2 = 0.0, 0.0
                for i in range(n_mem):
                    e, rr = _seg_excess(members[i], n2, c2, hull_ptr, hull_xyz, thick, seg_normal)
                    bound = max(bound, e)
                    reach2 = max(reach2, rr)
                    if bound > flatness[cls]:
                        break
                if bound > flatness[cls]:
                    continue
            region[cand] = r
            members[n_mem] = cand
            n_mem += 1
            a, s, q, n, c = a2, s2, q2, n2, c2
            envelope, reach = max(bound, own), max(reach2, own_reach)
            _push_neighbours(heap, cand, n, region, seg_class, seg_normal, adj_ptr, adj_nbr)
        seed_of[r] = seed
        normal_of[r] = n
        centroid_of[r] = c
    return region, seed_of[:n_regions], normal_of[:n_regions], centroid_of[:n_regions]


def merge_photo_regions(vertices: np.ndarray, faces: np.ndarray, face_row: np.ndarray, seg_class: np.ndarray,
                        seg_normal: np.ndarray, seg_d: np.ndarray, params: TargetParams = TargetParams()):
    """Merge adjacent same-class plane segments into near-planar photo regions (coarse surface targets).

    vertices (V, 3) float64 LOCAL m; faces (F, 3) int; face_row (F,) segment row 0..K-1 of each face;
    seg_class (K,) planner class codes; seg_normal (K, 3) unit plane normals and seg_d (K,) offsets
    (n.p + d = 0, m) of the segments. Only ground, vegetation and water segments take part.

    Region growing over the segment adjacency (segments whose faces share an edge), seeds largest
    area first: a neighbour of the seed's class joins when the angle between its normal and the
    region plane is below `<class>_merge_angle_deg` and the region plane refitted with it (area-
    weighted least squares over the member faces' surface moments, kept as running sums) keeps every
    member within `<class>_flatness_m`. The flatness test is an upper bound of max |distance| of the
    member faces' vertices: each segment's vertices lie within its thickness (max |distance| to its
    own plane) of that plane, inside the convex hull of their projections, so the bound is the
    hull corners' distance plus the thickness times |cos| of the two normals. An angle or flatness
    of 0 disables merging for that class.

    Returns region (K,) int64 (-1 for segments of other classes), seed (R,) int64 row of each
    region's largest (seed) segment, normal (R, 3) unit fitted plane normal and centroid (R, 3)
    area centroid, LOCAL m (a zero-area segment keeps its own normal and its vertex mean).
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    face_row = np.asarray(face_row, dtype=np.int64)
    seg_class = np.asarray(seg_class, dtype=np.int64)
    seg_normal = np.asarray(seg_normal, dtype=np.float64)
    seg_d = np.asarray(seg_d, dtype=np.float64)
    k = len(seg_class)
    n_codes = max(CLASS_NAMES) + 1
    cos_limit = np.full(n_codes, 2.0)  # |cos| never reaches 2: classes outside OUTLINE_CLASSES never merge
    flatness = np.zeros(n_codes)
    for code in OUTLINE_CLASSES:
        name = CLASS_NAMES[code]
        angle, flat = getattr(params, f"{name}_merge_angle_deg"), getattr(params, f"{name}_flatness_m")
        if angle > 0 and flat > 0:
            cos_limit[code], flatness[code] = np.cos(np.radians(angle)), flat
    wanted = np.isin(seg_class, OUTLINE_CLASSES)
    fsel = np.flatnonzero(wanted[face_row])
    fr, fv = face_row[fsel], faces[fsel]
    # Moments about the vertex mean keep the covariance subtraction well conditioned.
    ref = vertices.mean(axis=0) if len(vertices) else np.zeros(3)
    tri = vertices[fv] - ref
    area = face_areas(vertices - ref, fv)
    cen = tri.mean(axis=1)
    # Exact triangle second moment: A/12 (sum_i v_i v_i^T + 9 c c^T).
    second = (area / 12.0)[:, None, None] * (np.einsum("fci,fcj->fij", tri, tri) + 9.0 * np.einsum("fi,fj->fij", cen, cen))
    m0 = np.bincount(fr, weights=area, minlength=k)
    m1 = np.stack([np.bincount(fr, weights=area * cen[:, i], minlength=k) for i in range(3)], axis=1)
    m2 = np.stack([np.bincount(fr, weights=second[:, i // 3, i % 3], minlength=k) for i in range(9)],
                  axis=1).reshape(k, 3, 3)

    # Per segment: thickness about its own plane and the convex hull of its projected vertices.
    keys = np.unique(fr[:, None] * len(vertices) + fv)
    pr, pv = keys // len(vertices), keys % len(vertices)
    dist = np.einsum("ij,ij->i", vertices[pv], seg_normal[pr]) + seg_d[pr]
    thick = np.zeros(k)
    np.maximum.at(thick, pr, np.abs(dist))
    u, v = plane_axes(seg_normal)
    rel = vertices[pv] - ref
    hull_rows, hull_index = np.unique(pr, return_inverse=True)
    xy = np.stack([np.einsum("ij,ij->i", rel, u[pr]), np.einsum("ij,ij->i", rel, v[pr])], axis=1)
    hulls = shapely.convex_hull(shapely.multipoints(xy, indices=hull_index.ravel()))
    hxy, hidx = shapely.get_coordinates(hulls, return_index=True)
    hrow = hull_rows[hidx]
    # A projected point p - ref = x u + y v + level n with level = -(n.ref + d).
    level = -(seg_normal[hrow] @ ref + seg_d[hrow])
    hull_xyz = hxy[:, :1] * u[hrow] + hxy[:, 1:] * v[hrow] + level[:, None] * seg_normal[hrow]
    hull_ptr = np.zeros(k + 1, np.int64)
    np.cumsum(np.bincount(hrow, minlength=k), out=hull_ptr[1:])

    # Segment adjacency from the edge-sharing face adjacency; only same-class pairs can merge.
    indptr, nbr, _ = face_adjacency_csr(fv, len(vertices))
    ra = fr[np.repeat(np.arange(len(fv)), np.diff(indptr))]
    rb = fr[nbr]
    pair = (ra != rb) & (seg_class[ra] == seg_class[rb])
    adj = scipy.sparse.csr_matrix((np.ones(int(pair.sum())), (ra[pair], rb[pair])), shape=(k, k))
    adj.sum_duplicates()

    grow = np.flatnonzero(wanted & (m0 > 0))
    order = grow[np.argsort(-m0[grow], kind="stable")]
    region, seed, normal, centroid = _grow_photo_regions(
        order, seg_class, seg_normal, m0, m1, m2, hull_ptr, hull_xyz, thick,
        adj.indptr.astype(np.int64), adj.indices.astype(np.int64), cos_limit, flatness)
    # Zero-area segments (no moments) stay alone, with their own plane.
    lone = np.flatnonzero(wanted & (m0 <= 0))
    region[lone] = len(seed) + np.arange(len(lone))
    seed = np.r_[seed, lone]
    normal = np.vstack([normal, seg_normal[lone]])
    lone_pts = np.isin(pr, lone)
    lone_at = np.searchsorted(lone, pr[lone_pts])
    lone_mean = np.zeros((len(lone), 3))
    np.add.at(lone_mean, lone_at, rel[lone_pts])
    lone_mean /= np.maximum(np.bincount(lone_at, minlength=len(lone)), 1)[:, None]
    centroid = np.vstack([centroid, lone_mean]) + ref
    return region, seed, normal, centroid


def _check_inputs(vertices, faces, face_segment, segments, face_labels):
    where = "terrain_polygons"
    vertices = check_vertices(vertices, where)
    faces = check_faces(faces, len(vertices), where)
    face_segment = check_per_face(face_segment, len(faces), where, "face_segment", dtype=np.int64)
    face_labels = check_per_face(face_labels, len(faces), where, "face_labels", dtype=np.int64)
    missing = [c for c in _SEGMENT_COLUMNS if c not in segments.columns]
    if missing:
        raise InputError(f"terrain_polygons: segments table lacks columns {missing}; "
                           "pass PlaneSegments.table()")
    seg_ids = segments["segment_id"].to_numpy(np.int64)
    if len(faces) and (face_segment.min() < 0 or not np.isin(np.unique(face_segment), seg_ids).all()):
        raise InputError("terrain_polygons: face_segment holds ids missing from segments['segment_id']")
    if face_labels.size and (face_labels.min() < 0 or face_labels.max() > max(CLASS_NAMES)):
        raise InputError(f"terrain_polygons: face_labels must be planner codes 0..{max(CLASS_NAMES)}")
    return vertices, faces, face_segment, face_labels


def _empty_table() -> pd.DataFrame:
    return pd.DataFrame({
        "polygon_id": np.empty(0, np.int64), "segment_id": np.empty(0, np.int64),
        "class": pd.Series([], dtype=object), "nx": np.empty(0), "ny": np.empty(0), "nz": np.empty(0),
        "d": np.empty(0), "geometry": pd.Series([], dtype=object), "area_m2": np.empty(0),
        "segment_ids": pd.Series([], dtype=object),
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
    ring_area = shapely.area(shapely.polygons(rings))
    keep_ring = first | (ring_area >= min_area_m2)
    # Every part keeps its shell, so the rebuilt array lines up with `parts`.
    parts = shapely.polygons(rings[keep_ring], indices=ring_part[keep_ring])
    ok = shapely.area(parts) >= max(min_area_m2, _FLAT_TRIANGLE_M2)
    return parts[ok], idx[ok]


def terrain_polygons(vertices, faces, face_segment, segments: pd.DataFrame, face_labels,
                     params: TargetParams = TargetParams()) -> pd.DataFrame:
    """Polygon outlines of the non-building photo regions (§3.4.1): merged plane segments.

    vertices (V, 3) float64 LOCAL m; faces (F, 3) int; face_segment (F,) segment ids; segments the
    `PlaneSegments.table()` DataFrame (segment_id, nx, ny, nz, d, area, r, g, b, face_count, cx, cy,
    cz); face_labels (F,) planner class codes (labels.py).

    A segment's class is the area majority of its faces' labels; only ground, vegetation and water
    segments are outlined. The plane segmentation splits ground and canopies into many small
    segments; `merge_photo_regions` first merges adjacent same-class segments into near-planar photo
    regions (params `<class>_merge_angle_deg`, `<class>_flatness_m`), so each coarse surface is one
    target flown with few regular strips. A region of one segment keeps that segment's plane; a
    merged region takes the area-weighted least-squares plane of its faces. Plane normals are
    oriented n_z >= 0, except for near-vertical planes (within 10 degrees of vertical) which take
    the side of their area-weighted mean face normal. Regions with area <
    params.point_target_max_area_m2 or at most two faces get the convex hull of their projected
    vertices (they become point targets; no triangulation needed); the others get the alpha shape
    (alpha = params.alpha_m) of their faces' projected, edge-densified vertices, simplified by
    Douglas–Peucker (params.simplify_tolerance_m) with holes and pieces smaller than tolerance^2
    dropped. A region whose outline has several pieces gives several rows.

    Returns a DataFrame with columns polygon_id (int64), segment_id (int64: the region's seed, its
    largest segment), class (str), nx, ny, nz (unit plane normal), d (plane n.p + d = 0, m),
    geometry (WKB Polygon Z with holes, LOCAL m, on the plane, exterior counter-clockwise seen from
    the normal side), area_m2 (planar area, m^2), segment_ids (int64 array of every member segment
    id, ascending). Rows are ordered by segment_id.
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
    cross = face_cross(vertices, faces)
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

    wanted = np.isin(seg_class, OUTLINE_CLASSES)
    if not wanted[row].any():
        return _empty_table()
    region, seed, fit_normal, fit_centroid = merge_photo_regions(vertices, faces, row, seg_class, n, d, params)
    wrow = np.flatnonzero(wanted)
    n_reg = len(seed)
    size = np.bincount(region[wrow], minlength=n_reg)
    # A one-segment region keeps its segment's oriented plane; a merged one takes the region fit,
    # oriented by the same rule (near-vertical: side of the members' summed face normals).
    merged = size > 1
    rn, rd, r_origin = n[seed], d[seed], origin[seed]
    reg_mean_normal = np.zeros((n_reg, 3))
    np.add.at(reg_mean_normal, region[wrow], mean_normal[wrow])
    fn = fit_normal
    fit_side = np.where(np.abs(fn[:, 2]) >= _NEAR_VERTICAL_NZ, fn[:, 2], np.einsum("ij,ij->i", fn, reg_mean_normal))
    fn = np.where(fit_side[:, None] < 0, -fn, fn)
    rn[merged] = fn[merged]
    rd[merged] = -np.einsum("ij,ij->i", fn, fit_centroid)[merged]
    r_origin[merged] = fit_centroid[merged]
    u, v = plane_axes(rn)
    r_class = seg_class[seed]
    r_area = np.bincount(region[wrow], weights=seg["area"].to_numpy(np.float64)[wrow], minlength=n_reg)
    face_region = region[row]
    face_sel = np.flatnonzero(face_region >= 0)
    fr = face_region[face_sel]
    r_faces = np.bincount(fr, minlength=n_reg)
    hull_reg = (r_area < params.point_target_max_area_m2) | (r_faces <= _HULL_MAX_FACES)

    geoms, owners = [], []
    hull_faces = face_sel[hull_reg[fr]]
    if len(hull_faces):
        hull_faces = hull_faces[np.argsort(face_region[hull_faces], kind="stable")]
        hr = face_region[hull_faces]
        rel = tri[hull_faces] - r_origin[hr][:, None, :]
        corners2d = np.stack([np.einsum("fcj,fj->fc", rel, u[hr]), np.einsum("fcj,fj->fc", rel, v[hr])], axis=-1)
        hull_owner, hull_index = np.unique(np.repeat(hr, 3), return_inverse=True)
        hulls = shapely.convex_hull(shapely.multipoints(corners2d.reshape(-1, 2), indices=hull_index))
        is_poly = (shapely.get_type_id(hulls) == shapely.GeometryType.POLYGON) & (shapely.area(hulls) > 0)
        geoms.append(hulls[is_poly])
        owners.append(hull_owner[is_poly])

    alpha_faces = face_sel[~hull_reg[fr]]
    if len(alpha_faces):
        # One plane per (region, vertex): a vertex shared by two regions is projected onto each.
        ar = face_region[alpha_faces]
        keys, corner = np.unique(np.repeat(ar, 3) * len(vertices) + faces[alpha_faces].ravel(), return_inverse=True)
        pr, pv = keys // len(vertices), keys % len(vertices)
        rel = vertices[pv] - r_origin[pr]
        pts2d = np.stack([np.einsum("ij,ij->i", rel, u[pr]), np.einsum("ij,ij->i", rel, v[pr])], axis=1)
        outlines, outline_owner = face_outlines(pts2d, corner.reshape(-1, 3), ar, params.alpha_m)
        parts, part_idx = simplify_outlines(outlines, params.simplify_tolerance_m, params.simplify_tolerance_m ** 2)
        geoms.append(parts)
        owners.append(outline_owner[part_idx])

    geoms = np.concatenate(geoms) if geoms else np.empty(0, dtype=object)
    owners = np.concatenate(owners).astype(np.int64) if owners else np.empty(0, np.int64)
    if not len(geoms):
        return _empty_table()
    # Rows in segment order of the regions' seeds.
    order = np.argsort(seed[owners], kind="stable")
    geoms, owners = shapely.orient_polygons(geoms[order], exterior_cw=False), owners[order]
    area_m2 = shapely.area(geoms)

    # Lift to 3D: p = o + x u + y v on the (oriented) region plane.
    xy, idx = shapely.get_coordinates(geoms, return_index=True)
    o = owners[idx]
    xyz = r_origin[o] + xy[:, :1] * u[o] + xy[:, 1:] * v[o]
    geoms3 = shapely.set_coordinates(shapely.force_3d(geoms), xyz)

    by_region = np.argsort(region[wrow], kind="stable")
    member_ids = np.split(seg_ids[wrow[by_region]], np.cumsum(size)[:-1])
    return pd.DataFrame({
        "polygon_id": np.arange(len(geoms3), dtype=np.int64),
        "segment_id": seg_ids[seed[owners]],
        "class": pd.Series(_CLASS_NAME_ARRAY[r_class[owners]], dtype=object),
        "nx": rn[owners, 0], "ny": rn[owners, 1], "nz": rn[owners, 2],
        "d": rd[owners],
        "geometry": pd.Series(list(shapely.to_wkb(geoms3, output_dimension=3)), dtype=object),
        "area_m2": area_m2.astype(np.float64),
        "segment_ids": pd.Series([member_ids[o] for o in owners], dtype=object),
    })
