"""Building regions of a labelled proxy mesh for Polyfit (§3.4.1 preprocessing): connected building
faces, the base height closing each 2.5D region from below, and area-proportional samples.

All coordinates are LOCAL metres (x east, y north, z up).
"""

from __future__ import annotations

import numpy as np
from scipy import sparse
from scipy.sparse.csgraph import connected_components

from semplan_ops.core.geometry import (WELD_M, check_mesh_arrays, check_per_face, face_adjacency_pairs,
                                       face_areas)
from semplan_ops.core.labels import BUILDING
from semplan_ops.core.params import TargetParams

# Percentile of the ground heights around a building taken as its base (low, robust to walls' feet).
_BASE_PERCENTILE = 10.0


def _check_mesh(vertices, faces, face_labels):
    vertices, faces = check_mesh_arrays(vertices, faces, "building models")
    return vertices, faces, check_per_face(face_labels, len(faces), "building models", "face_labels")


def face_adjacency(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Pairs of faces sharing an edge, (M, 2) int64 (non-manifold edges chain their faces).

    Vertices at the same position (`geometry.WELD_M` = 1 mm grid) count as one: meshes split at
    texture seams stay connected.
    """
    return face_adjacency_pairs(faces, vertices, WELD_M)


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
    areas = face_areas(vertices, faces[bld])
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
