"""Fallback building models when Polyfit fails or its model is poor (no building left behind).

Polyfit (§3.4.1) can end without a model (the program selects no faces, the arrangement is too large)
or with one that does not describe the region (not closed, or far from the region's surface, e.g. a
courtyard block modelled as a solid box). Then, in order:

1. a 2.5D model: the region's alpha-shape outline (holes kept, e.g. a yard), extruded from the base
   height to the region's roof height (median z of its upward-facing samples per outline part) -- a
   closed prism with flat roof, vertical walls on every outline edge and a floor;
2. the region's own plane segments (RANSAC planes of its samples, each plane's support as alpha-shape
   polygons) as open surface targets.

All coordinates are LOCAL metres (x east, y north, z up). Polygons are (k, 3) float64 vertex arrays,
CCW seen from outside (along their normal).
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import shapely
from shapely.geometry.polygon import orient

from semplan_ops.core.params import TargetParams
from semplan_ops.evaluation.evaluate import mesh_distance
from semplan_ops.core.geometry import plane_axes
from semplan_ops.targets.outlines import alpha_shape
from semplan_ops.targets.polyfit.assembly import model_edges_closed, model_mesh
from semplan_ops.targets.polyfit.planes import detect_planes, merge_planes
from semplan_ops.viewpoints.reconstructability import MeshRaycaster

#: Model kinds of the building table and reports.
MODEL_KINDS = ("polyfit", "2.5d", "segments")
#: Percentile of the region samples' distance to a model that measures its fit (robust to a few spikes).
DISTANCE_PERCENTILE = 90.0
#: Samples whose normal is within ~70 deg of up (n_z >= this) are roof samples for the 2.5D roof height.
_ROOF_NZ = 0.35
#: Vertex grid (m) identifying shared outline vertices between roof pieces.
_GRID_M = 1e-6


def model_distance(points: np.ndarray, polygons: list) -> float:
    """DISTANCE_PERCENTILE-th percentile (m) of the distance from points (N, 3) to the polygons (list of
    (k, 3) arrays) as a surface; inf without polygons or points."""
    if not polygons or not len(points):
        return float("inf")
    v, f = model_mesh(polygons)
    if not len(f):
        return float("inf")
    return float(np.percentile(mesh_distance(MeshRaycaster(v, f), points), DISTANCE_PERCENTILE))


def _hole_free_pieces(poly) -> list:
    """Split a shapely Polygon with holes into hole-free polygons (exterior CCW) by cutting it along the
    vertical line (constant x) through each hole's representative point; recursive, exact union."""
    poly = orient(poly, 1.0)
    if not len(poly.interiors):
        return [poly]
    x = shapely.get_coordinates(shapely.Polygon(poly.interiors[0]).representative_point())[0, 0]
    x0, y0, x1, y1 = poly.bounds
    left = shapely.box(x0 - 1.0, y0 - 1.0, x, y1 + 1.0)
    right = shapely.box(x, y0 - 1.0, x1 + 1.0, y1 + 1.0)
    out = []
    for half in (left, right):
        part = shapely.intersection(poly, half)
        for g in shapely.get_parts(part):
            if g.geom_type == "Polygon" and g.area > 0:
                out += _hole_free_pieces(g)
    return out


def _outline(points: np.ndarray, params: TargetParams):
    """Simplified alpha-shape outline (shapely geometry) of the samples' xy; parts smaller than
    building_min_area_m2 are left out."""
    alpha_radius = max(params.alpha_m, 2.0 * params.sample_spacing_m)
    shape = alpha_shape(points[:, :2], alpha_radius)
    shape = shapely.make_valid(shapely.simplify(shape, params.simplify_tolerance_m))
    parts = [g for g in shapely.get_parts(shape)
             if g.geom_type == "Polygon" and g.area >= params.building_min_area_m2]
    return parts


def prism_model(points: np.ndarray, normals: np.ndarray, base_z: float,
                params: TargetParams = TargetParams()) -> tuple[list, list, str]:
    """2.5D model of one building region: samples points (N, 3), normals (N, 3) (LOCAL m), base height
    base_z (m). Each outline part (see module docstring) becomes a prism from base_z to its roof height
    (median z of the part's samples with n_z >= 0.35, or of all its samples); roof and floor are cut into
    hole-free pieces, walls run along every outline edge, so every edge is shared by two polygons.

    Returns (polygons, outward unit normals (3,) each, reason): reason "" on success, else why no model
    was made (no outline, or no part above the base).
    """
    parts = _outline(points, params)
    if not parts:
        return [], [], "no alpha-shape outline of at least building_min_area_m2"
    polys, norms = [], []
    inside_xy = shapely.points(points[:, :2])
    roofish = normals[:, 2] >= _ROOF_NZ
    for part in parts:
        mine = shapely.contains(shapely.buffer(part, params.simplify_tolerance_m + 1e-6), inside_xy)
        z = points[mine & roofish, 2] if np.any(mine & roofish) else points[mine, 2]
        if not len(z):
            continue
        top = float(np.median(z))
        if top - base_z < params.building_min_height_m:
            continue
        pieces = _hole_free_pieces(part)
        rings = [np.asarray(p.exterior.coords)[:-1] for p in pieces]
        # directed outline edges; an edge whose reverse is also present was made by a cut (interior)
        key = {}
        for r in rings:
            ids = [tuple(np.round(c / _GRID_M).astype(np.int64)) for c in r]
            for k in range(len(ids)):
                key[(ids[k], ids[(k + 1) % len(ids)])] = (r[k], r[(k + 1) % len(r)])
        for r in rings:
            polys.append(np.column_stack([r, np.full(len(r), top)]))
            norms.append(np.array([0.0, 0.0, 1.0]))
            polys.append(np.column_stack([r[::-1], np.full(len(r), base_z)]))
            norms.append(np.array([0.0, 0.0, -1.0]))
        for (a, b), (p, q) in key.items():
            if (b, a) in key:
                continue
            d = q - p
            length = float(np.hypot(*d))
            if length <= 0:
                continue
            polys.append(np.array([[p[0], p[1], base_z], [q[0], q[1], base_z], [q[0], q[1], top],
                                   [p[0], p[1], top]]))
            norms.append(np.array([d[1], -d[0], 0.0]) / length)
    if not polys:
        return [], [], f"no outline part rises building_min_height_m = {params.building_min_height_m} m above the base"
    if not model_edges_closed(polys):
        return [], [], "2.5D prism is not closed (outline self-touching)"
    return polys, norms, ""


def segment_model(points: np.ndarray, normals: np.ndarray, params: TargetParams = TargetParams(),
                  seed: int = 0) -> tuple[list, list]:
    """The region's own plane segments as surface polygons: RANSAC planes of the samples points (N, 3),
    normals (N, 3) (merged as Polyfit's), each plane's support projected on the plane, its alpha shape
    cut into hole-free pieces; normals oriented like the supporting samples' mean normal.
    Returns (polygons, unit normals); empty lists when no plane is found."""
    planes = merge_planes(points, detect_planes(points, normals, params, seed), params)
    alpha_radius = max(params.alpha_m, 2.0 * params.sample_spacing_m)
    polys, norms = [], []
    for n, d, support in zip(planes.normal, planes.offset, planes.support):
        if normals[support].mean(axis=0) @ n < 0:
            n, d = -n, -d
        e1, e2 = plane_axes(n)
        pts = points[support]
        origin = -d * n
        uv = np.stack([(pts - origin) @ e1, (pts - origin) @ e2], axis=1)
        shape = shapely.make_valid(shapely.simplify(alpha_shape(uv, alpha_radius), params.simplify_tolerance_m))
        for part in shapely.get_parts(shape):
            if part.geom_type != "Polygon" or part.area < 1.0:
                continue
            for piece in _hole_free_pieces(part):
                # (e1, e2, n) is right-handed: CCW in the plane frame is CCW seen along +n
                c = np.asarray(piece.exterior.coords)[:-1]
                polys.append(origin + c[:, :1] * e1 + c[:, 1:2] * e2)
                norms.append(n.copy())
    return polys, norms
