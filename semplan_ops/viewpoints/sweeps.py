"""Coarse classes as sweeps (beyond the paper, issue 16): the nadir-photographed terrain of a class
(ground, and vegetation / water at their coarser GSD) flown as a few boustrophedon patterns.

The paper gives every surface target its own flight strips (§3.4.2). On terrain cut into tens of
polygons that is many short strips and many turns; a photogrammetrist flies one lawnmower over the
whole area instead. Here:

1. Regions: the near-horizontal surface targets (within `sweep_max_slope_deg`) and the point targets
   (discs of their area) of *every* swept class, projected on the XY plane, are grouped into coverage
   regions: two polygons join when they lie within half a strip spacing of each other and their mean
   heights differ by at most `sweep_band_m` (an altitude band; a terrace or a rooftop garden is its own
   region). A region is the union of its polygons closed by half a strip spacing (the narrow gaps
   between them are flown over). A region is flown once, by the class of the shortest distance among
   its members (its GSD is the finest asked for), at the largest forward overlap among them: trees
   scattered over a lawn are part of the lawn's lawnmower instead of a pattern of their own per clump
   (measured on the campus site: the terrain path 4.5 -> 2.9 km). A class's sweep asset flies the
   regions it leads; the others' targets inside them are photographed by it.
2. Direction: each region is one boustrophedon pattern. Among the axes of its minimum rotated
   rectangle and the edges of its convex hull, the strip direction minimises the flown length (strips
   plus the turns between them, one strip spacing each), i.e. few, long strips.
3. Strips: the placement rule of `strips.surface_strips` in the horizontal plane: ceil(W / s) + 1
   lines centred on the across extent W, each clipped to the region swept by +-s/2 across; pieces of a
   line closer than one sample spacing are one strip (no sample would fall into the gap); samples
   centred on each strip at the sample spacing.
4. Altitude: the camera flies the class distance d above the surface under each sample, so the GSD and
   the overlaps hold on slopes and over canopies. The surface is the DSM (`safety.shell.DSMShell`) on the
   cells of the polygons of the regions the class flies (the crowns of a lawn's trees included: flying
   the lawn's height over them halves their footprints and loses more canopy coverage, measured on the
   campus site), filled from the nearest such cell elsewhere (over a gap or a small building the strip
   keeps the surrounding height) and median-filtered over half a sample spacing (cars, single bushes do
   not make the strip jump).

Views are nadir (pitch -90) with the yaw of the strip heading; every strip of two or more views is
flown on the move (capture "distance"), a single view is a stop.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import shapely
from scipy import ndimage
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from semplan_ops.core.errors import InputError
from semplan_ops.core.labels import PHOTO_CLASSES
from semplan_ops.core.params import CameraParams, ViewpointParams
from semplan_ops.viewpoints.camera import gsd_from_distance
from semplan_ops.viewpoints.strips import (_CEIL_EPS, _centred, _check_targets, _empty_views, line_pieces,
                                           VIEW_COLUMNS, class_viewpoints, strip_capture, strip_spacings)

#: Lines beyond ceil(W / s) (the strips.surface_strips rule: the outer lines lie up to s/2 outside).
_EXTRA_LINES = 1
#: Regions are simplified by the closing radius over this.
_SIMPLIFY_FRACTION = 10.0
#: Candidate sweep directions taken from the convex hull: its longest edges, at most this many.
_HULL_DIRECTIONS = 12

__all__ = ["sweep_regions", "sweep_direction", "sweep_lines", "terrain_height", "region_sweeps",
           "sweep_viewpoints"]


def _xy_polygon(geom) -> shapely.Geometry:
    """XY projection of a target polygon (Polygon Z), made valid."""
    return shapely.make_valid(shapely.force_2d(geom))


def sweep_regions(polygons, heights, gap_m, band_m: float, rank=None) -> tuple[list, np.ndarray]:
    """Coverage regions of XY polygons (shapely, N) with mean heights (N,) m.

    gap_m: scalar or (N,) m per polygon. Two polygons whose heights differ by at most band_m are
    connected when they lie within the smaller of their gaps; each connected group is one region =
    union of its polygons closed by g / 2 (buffer out, then in), simplified by a tenth of that. g is
    the gap of the region's leading polygons: those of the lowest `rank` (N,) int (e.g. the flying class
    of `sweep_viewpoints`; default all equal), the smallest gap among them.
    Returns (regions: list of shapely (Multi)Polygon, member (N,) int64 region index of each polygon).
    """
    polys = np.asarray(polygons, dtype=object)
    z = np.asarray(heights, dtype=np.float64)
    n = len(polys)
    if n == 0:
        return [], np.zeros(0, dtype=np.int64)
    gap = np.broadcast_to(np.asarray(gap_m, dtype=np.float64), (n,))
    rank = np.zeros(n, dtype=np.int64) if rank is None else np.asarray(rank, dtype=np.int64)
    tree = shapely.STRtree(polys)
    # candidate pairs by bounding boxes grown by the largest gap; the exact distance is computed once, below
    # (a dwithin query computes it for every candidate pair, before the height band leaves most out)
    x0, y0, x1, y1 = shapely.bounds(polys).T
    g = float(gap.max())
    i, j = tree.query(shapely.box(x0 - g, y0 - g, x1 + g, y1 + g))
    keep = (i < j) & (np.abs(z[i] - z[j]) <= band_m)
    i, j = i[keep], j[keep]
    keep = shapely.distance(polys[i], polys[j]) <= np.minimum(gap[i], gap[j])
    graph = coo_matrix((np.ones(int(keep.sum())), (i[keep], j[keep])), shape=(n, n))
    _, member = connected_components(graph, directed=False)
    regions = []
    for r in range(int(member.max()) + 1):
        m = member == r
        lead = m & (rank == rank[m].min())
        half = float(gap[lead].min()) / 2
        union = shapely.union_all(polys[m])
        closed = shapely.buffer(shapely.buffer(union, half, join_style="mitre"), -half, join_style="mitre")
        region = closed if not closed.is_empty else union
        # a tenth of the closing radius (~0.5-0.8 m) keeps the outline and drops the vertices of the
        # discs and mitred corners that only slow the clipping down
        regions.append(shapely.make_valid(shapely.simplify(region, half / _SIMPLIFY_FRACTION)))
    return regions, member.astype(np.int64)


def sweep_lines(region, heading: np.ndarray, strip_spacing: float, merge_gap: float):
    """Strip pieces of one boustrophedon pattern over a region (shapely XY (Multi)Polygon) with strips
    along the unit 2-vector `heading`: ceil(W / s) + 1 lines centred on the across extent, clipped to the
    region swept by +-s/2 across, pieces of a line less than merge_gap apart joined.

    Returns (start (K, 2), end (K, 2)) XY of each piece, in line order, each piece running along +heading.
    """
    t2 = np.asarray(heading, dtype=np.float64) / np.linalg.norm(heading)
    a2 = np.array([-t2[1], t2[0]])
    rot = shapely.transform(region, lambda c: np.stack([c @ a2, c @ t2], axis=1))
    amin, _, amax, _ = rot.bounds
    width = amax - amin
    k = int(np.ceil(width / strip_spacing - _CEIL_EPS)) + _EXTRA_LINES
    a_lines = amin + (width - (k - 1) * strip_spacing) / 2 + np.arange(k) * strip_spacing
    li, t0, t1 = line_pieces(rot, a_lines, strip_spacing)
    if len(li) == 0:
        return np.zeros((0, 2)), np.zeros((0, 2))
    # Join consecutive pieces of one line separated by less than merge_gap.
    new = np.r_[True, (li[1:] != li[:-1]) | (t0[1:] - t1[:-1] >= merge_gap)]
    g_t0 = t0[new]
    g_t1 = np.maximum.reduceat(t1, np.flatnonzero(new))
    g_a = a_lines[li[new]]
    start = g_a[:, None] * a2 + g_t0[:, None] * t2
    end = g_a[:, None] * a2 + g_t1[:, None] * t2
    return start, end


def sweep_direction(region, strip_spacing: float, merge_gap: float) -> np.ndarray:
    """Unit 2-vector of the strip direction that minimises the pattern's flown length (sum of strip
    lengths + one strip spacing per turn between consecutive strips) over the axes of the region's
    minimum rotated rectangle and its convex hull's longest edges."""
    rect = np.asarray(shapely.minimum_rotated_rectangle(region).exterior.coords)
    hull = shapely.convex_hull(region)
    edges = [np.diff(rect, axis=0)]
    if hull.geom_type == "Polygon":
        h = np.diff(np.asarray(hull.exterior.coords), axis=0)
        edges.append(h[np.argsort(-np.linalg.norm(h, axis=1))[:_HULL_DIRECTIONS]])
    e = np.vstack(edges)
    e = e[np.linalg.norm(e, axis=1) > 1e-6]
    if len(e) == 0:
        return np.array([0.0, 1.0])
    ang = np.unique(np.round(np.mod(np.arctan2(e[:, 1], e[:, 0]), np.pi), 6))
    best, best_len = None, np.inf
    for a in ang:
        t2 = np.array([math.cos(a), math.sin(a)])
        s, f = sweep_lines(region, t2, strip_spacing, merge_gap)
        length = float(np.linalg.norm(f - s, axis=1).sum()) + max(len(s) - 1, 0) * strip_spacing
        if length < best_len - 1e-6:
            best, best_len = t2, length
    return best if best is not None else np.array([0.0, 1.0])


def terrain_height(shell, polygons, window_m: float):
    """Terrain height field of a class: the DSM top on the cells whose centre lies in one of the
    polygons (XY shapely), nearest such cell elsewhere, median-filtered over window_m.

    shell: `DSMShell`. Returns a function xy (N, 2) -> z (N,) m (nearest cell, clamped to the grid).
    """
    elev = np.asarray(shell.elevation, dtype=np.float64)
    d = float(shell.cell_size)
    centres = shell.cell_centers()
    union = shapely.union_all(np.asarray(polygons, dtype=object))
    shapely.prepare(union)
    inside = shapely.contains_xy(union, centres[..., 0].ravel(), centres[..., 1].ravel()).reshape(elev.shape)
    if inside.any():
        _, (ii, jj) = ndimage.distance_transform_edt(~inside, return_indices=True)
        elev = elev[ii, jj]
    size = max(1, int(round(window_m / d)) | 1)
    if size > 1:
        elev = ndimage.median_filter(elev, size=size, mode="nearest")
    origin = np.asarray(shell.origin_xy, dtype=np.float64)

    def height(xy):
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        i = np.clip(np.floor((xy[:, 0] - origin[0]) / d).astype(np.int64), 0, elev.shape[0] - 1)
        j = np.clip(np.floor((xy[:, 1] - origin[1]) / d).astype(np.int64), 0, elev.shape[1] - 1)
        return elev[i, j]

    return height


def region_sweeps(region, distance_m: float, height, camera: CameraParams = CameraParams(),
                  forward_overlap: float = 0.65, side_overlap: float = 0.5) -> dict:
    """One boustrophedon pattern over a region (shapely XY (Multi)Polygon) at photography distance
    distance_m above the terrain `height` (xy (N, 2) -> z (N,), see `terrain_height`).

    Returns a dict: samples (M, 3) terrain points, positions (M, 3) = samples + d up, pitch_deg (M,) = -90,
    yaw_deg (M,) = strip heading, strip (M,) int64 (0-based, in line order), order (M,) int64,
    n_strips, heading (2,), strip_spacing_m, sample_spacing_m.
    """
    strip_sp, sample_sp = strip_spacings(distance_m, camera, forward_overlap, side_overlap)
    heading = sweep_direction(region, strip_sp, sample_sp)
    start, end = sweep_lines(region, heading, strip_sp, sample_sp)
    length = np.linalg.norm(end - start, axis=1)
    piece, pos, order = _centred(np.zeros(len(start)), length, sample_sp)
    xy = start[piece] + pos[:, None] * heading
    z = height(xy)
    samples = np.column_stack([xy, z])
    m = len(samples)
    yaw = float(np.degrees(np.arctan2(heading[0], heading[1])) % 360.0)
    return {"samples": samples, "positions": samples + np.array([0.0, 0.0, distance_m]),
            "pitch_deg": np.full(m, -90.0), "yaw_deg": np.full(m, yaw), "strip": piece.astype(np.int64),
            "order": order.astype(np.int64), "n_strips": len(start), "heading": heading,
            "strip_spacing_m": strip_sp, "sample_spacing_m": sample_sp}


def _flying_rank(params: ViewpointParams) -> dict[str, int]:
    """Rank of each swept class as the leader of a shared region: shortest class distance first (its GSD
    is the finest), ties in PHOTO_CLASSES order."""
    swept = [c for c in PHOTO_CLASSES if c in params.sweep_classes and c in params.classes]
    return {c: k for k, c in enumerate(sorted(swept, key=lambda c: (params.class_distance(c), PHOTO_CLASSES.index(c))))}


def sweep_viewpoints(targets: pd.DataFrame, cls: str, shell, params: ViewpointParams = ViewpointParams(),
                     camera: CameraParams = CameraParams()) -> pd.DataFrame:
    """Viewpoint table (VIEW_COLUMNS) of one class: the sweeps of the regions it leads (when cls is in
    params.sweep_classes), everything else of the class by `strips.class_viewpoints`.

    Regions (`sweep_regions`) are built over the near-horizontal surface targets and the point targets
    (discs of their area) of all swept classes, each polygon with half its class's strip spacing as gap;
    a region is led by its member class of the shortest distance (`_flying_rank`) and flown at that
    class's distance with the largest sweep forward overlap (`ViewpointParams.sweep_forward_overlap`)
    among its member classes. The views of a class's sweeps carry that class (the flying one), target_id
    of the polygon nearest their sample (of any member class), building_id -1, kind "surface".

    targets: the photo_targets table (LOCAL m); shell: the `DSMShell` (terrain heights). view_id and
    strip_id are local (0-based). Steep surface targets of the class smaller than one photo cell (strip x
    sample spacing) lie inside the sweep's footprints and get no strip of their own. attrs:
    skipped_out_of_gimbal (from class_viewpoints), sweep_regions (regions the class leads), sweep_strips,
    sweep_targets (targets in those regions, any class), joined_targets (of them, other classes'),
    absorbed_steep_targets.
    """
    _check_targets(targets)
    rank_of = _flying_rank(params)
    if cls not in params.classes or cls not in rank_of:
        out = class_viewpoints(targets, cls, params, camera)
        out.attrs.update(sweep_regions=0, sweep_strips=0, sweep_targets=0, joined_targets=0, absorbed_steep_targets=0)
        return out
    d = params.class_distance(cls)
    n = targets[["nx", "ny", "nz"]].to_numpy(dtype=np.float64)
    norm = np.linalg.norm(n, axis=1)
    if np.any(~np.isfinite(norm) | (norm < 1e-9)):
        raise InputError("photo targets: a normal is zero or not finite; targets need a unit normal")
    slope = np.degrees(np.arccos(np.clip(n[:, 2] / norm, -1.0, 1.0)))
    strip_sp, sample_sp = strip_spacings(d, camera, params.sweep_forward_overlap(cls), params.side_overlap)
    target_cls = targets["class"].to_numpy()
    swept = np.isin(target_cls, list(rank_of))
    of_class = target_cls == cls
    surface = (targets["kind"] == "surface").to_numpy()
    flat = swept & surface & (slope <= params.sweep_max_slope_deg)
    # Steep bits smaller than one photo cell (curbs, car sides, bank slivers) lie inside the sweep's
    # footprints: counted, not given a strip each. Point targets are swept as discs of their area (the
    # point-target selection of merge_viewpoints still adds views where H stays short).
    absorbed = of_class & surface & ~flat & (targets["area_m2"].to_numpy(dtype=np.float64) < strip_sp * sample_sp)
    points = swept & (targets["kind"] == "point").to_numpy()
    rest = class_viewpoints(targets[~((flat | absorbed) & of_class)], cls, params, camera)
    sel = targets[flat | points]
    geoms = shapely.from_wkb(sel["geometry"].to_numpy())
    is_point = (sel["kind"] == "point").to_numpy()
    radius = np.sqrt(np.maximum(sel["area_m2"].to_numpy(dtype=np.float64), 1e-6) / np.pi)
    polys = np.array([shapely.buffer(shapely.force_2d(g), r) if pt else _xy_polygon(g)
                      for g, pt, r in zip(geoms, is_point, radius)], dtype=object)
    ok = ~shapely.is_empty(polys) & (shapely.area(polys) > 0) if len(polys) else np.zeros(0, dtype=bool)
    polys, geoms, sel = polys[ok], geoms[ok], sel[ok]
    heights = (np.array([shapely.get_coordinates(g, include_z=True)[:, 2].mean() for g in geoms])
               if len(geoms) else np.zeros(0))
    sel_cls = sel["class"].to_numpy()
    gap = np.array([strip_spacings(params.class_distance(c), camera, params.sweep_forward_overlap(c),
                                   params.side_overlap)[0] / 2 for c in sel_cls])
    rank = np.array([rank_of[c] for c in sel_cls], dtype=np.int64)
    all_regions, member = sweep_regions(polys, heights, gap, params.sweep_band_m, rank)
    lead = np.array([rank[member == r].min() for r in range(len(all_regions))], dtype=np.int64)
    mine = np.flatnonzero(lead == rank_of[cls])
    regions = [all_regions[r] for r in mine]
    forward = [max(params.sweep_forward_overlap(c) for c in set(sel_cls[member == r])) for r in mine]
    in_mine = np.isin(member, mine)
    own = sel_cls == cls
    parts, offset = [], 0
    gsd = float(gsd_from_distance(d, camera))
    tids = sel["target_id"].to_numpy(dtype=np.int64)
    tree = shapely.STRtree(polys) if len(polys) else None
    height = terrain_height(shell, polys[in_mine], sample_sp / 2) if len(regions) else None
    for region, fwd in zip(regions, forward):
        res = region_sweeps(region, d, height, camera, fwd, params.side_overlap)
        m = len(res["samples"])
        if m == 0:
            continue
        near = tree.nearest(shapely.points(res["samples"][:, :2]))
        parts.append({
            "x": res["positions"][:, 0], "y": res["positions"][:, 1], "z": res["positions"][:, 2],
            "pitch_deg": res["pitch_deg"], "yaw_deg": res["yaw_deg"], "target_x": res["samples"][:, 0],
            "target_y": res["samples"][:, 1], "target_z": res["samples"][:, 2],
            "target_nx": np.zeros(m), "target_ny": np.zeros(m), "target_nz": np.ones(m),
            "class": np.full(m, cls, dtype=object), "kind": np.full(m, "surface", dtype=object),
            "gsd_m": np.full(m, gsd), "strip_id": res["strip"] + offset, "strip_order": res["order"],
            "target_id": tids[near], "building_id": np.full(m, -1, dtype=np.int64), "distance_m": np.full(m, d),
            "capture": strip_capture(res["strip"], res["pitch_deg"], res["yaw_deg"])})
        offset += res["n_strips"]
    tables = []
    if parts:
        tables.append(pd.DataFrame({k: np.concatenate([p[k] for p in parts]) for k in parts[0]}))
    if len(rest):
        r = rest.copy()
        r["strip_id"] = np.where(r["strip_id"] >= 0, r["strip_id"] + offset, -1)
        tables.append(r.drop(columns="view_id"))
    out = pd.concat(tables, ignore_index=True) if tables else _empty_views().drop(columns="view_id")
    out.insert(0, "view_id", np.arange(len(out), dtype=np.int64))
    out = out[list(VIEW_COLUMNS)].astype({c: "int64" for c in ("view_id", "strip_id", "strip_order", "target_id",
                                                               "building_id")})
    out.attrs.update(skipped_out_of_gimbal=int(rest.attrs.get("skipped_out_of_gimbal", 0)),
                     sweep_regions=len(regions), sweep_strips=int(offset), sweep_targets=int(in_mine.sum()),
                     joined_targets=int((in_mine & ~own).sum()), absorbed_steep_targets=int(absorbed.sum()))
    return out
