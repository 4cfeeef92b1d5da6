"""Per-segment handcrafted features for the semantic random forest (§3.3.2, after Gao et al.'s SUM RF).

One row per plane segment (§3.3.1), 42 float64 columns in this fixed order (`FEATURE_COLUMNS`): Gao et
al.'s SUM RF features (geometry, hue, multiscale elevation) except their absolute brightness and
saturation statistics, then 9 water / local-shape features and 4 tile-normalised colours that take the
place of those (a synthetic palette or a photo's exposure moved the absolute ones: with them the real SUM
tile scored accuracy 0.79 / building IoU 0.62, without 0.88 / 0.75, bench/bench_classify.py). All
lengths in metres, areas in m^2, heights along +z of the LOCAL frame. "Area-weighted" means each face
counts with its triangle area, so a segment's statistics do not depend on how finely it is meshed.

Basic (5)
  mean_height           area-weighted mean z of the segment's face centroids, m.
  medial_radius         interior medial-axis radius, m: the largest distance from a face centroid of the
                        segment to the nearest midpoint of the segment's boundary edges (edges shared with
                        another segment or on the mesh border). ~ radius of the largest inscribed disc;
                        thin strips (walls' edges, kerbs) score low, large roofs and lawns high. A segment
                        without boundary (a closed surface) gets the radius of the disc of its area.
  area                  summed triangle area, m^2.
  relative_elevation    mean_height minus the local ground level, m, read at the segment centroid. Ground
                        level: a progressive morphological filter (openings with squares of half-side
                        1, 2, 4 .. `ground_radius_m` in XY) of the per-cell 10th-percentile vertex heights on
                        a grid of cell ~ radius/8 marks cells that an opening lowers by more than a
                        slope-dependent tolerance as off-ground; those take the nearest ground cell's
                        height. Objects narrower than the square are removed, slopes are followed.
  triangle_density      faces per m^2 (proxy meshes are denser on detailed, non-planar objects).
Eigen (4), from the covariance of the segment's surface (its triangles, uniformly), eigenvalues l1 >= l2 >= l3
  verticality           1 - |n_z| of the eigenvector of l3 (the fitted plane normal): 0 flat, 1 vertical.
  linearity             (l1 - l2) / l1.
  sphericity            l3 / l1.
  curvature             change of curvature l3 / (l1 + l2 + l3).
Hue (17), from the per-face RGB in [0, 1] converted to HSV (hue, saturation, value all in [0, 1])
  mean_hue              area-weighted circular mean hue, in [0, 1) (red at 0 and 1 is one colour).
  var_hue               circular variance of hue, 1 - |mean resultant|, in [0, 1].
  hue_hist_00..14       area fraction of the segment in each of 15 equal hue bins over [0, 1).
Multiscale elevation (3)
  elevation_rel_10m, elevation_rel_20m, elevation_rel_40m
                        mean_height minus the area-weighted mean z of all the mesh's face centroids within
                        10, 20 and 40 m (XY) of the segment centroid, m (grid of cell ~ smallest radius/8).

Water and local shape (5 + 4): water is flat, horizontal and locally lowest, i.e. its surroundings rise
from its rim; a roof's fall away in walls. The "rim" is the set of the segment's boundary edges shared
with a face of another segment (mesh-border edges are not part of it); across a rim edge, the rise is
the neighbouring face's centroid z minus the edge midpoint's z, m, and the rim slope that rise over the
horizontal distance between the two (at least `_MIN_RUN_M`). Statistics are weighted by edge length.
  z_std                 area-weighted standard deviation of the segment's surface height, m (0 for a
                        horizontal plane, large on slopes and walls).
  rim_rise              weighted median rise across the rim, m, clipped to +-`_RISE_CLIP_M` (> 0 in a
                        basin, < 0 on a roof); 0 without rim.
  rim_higher_fraction   fraction of the rim where the neighbour is higher by more than `_HIGHER_M`.
  rim_wall_up_fraction  fraction of the rim where the neighbour rises steeper than `_WALL_SLOPE` (a wall
                        or quay going up: ground beside buildings, harbour basins).
  rim_wall_down_fraction fraction of the rim where it falls steeper than `_WALL_SLOPE` (roof edges).
Level regions (4): a water body is often split into several plane segments (colour, reflections), so the
same statistics are also taken over its level region: connected faces within `_LEVEL_TILT_DEG` of
horizontal whose centroids differ by less than `_LEVEL_DZ_M` across each shared edge. Per face the
values of its level region (0 for faces that are not horizontal), area-weighted over the segment:
  level_area            area of the level region, m^2.
  level_z_std           standard deviation of the level region's face heights, m.
  level_rim_rise        rim_rise of the level region, m.
  level_rim_higher_fraction rim_higher_fraction of the level region.
Tile-normalised colour (4), against the area-weighted medians over all faces of the mesh (a tile's
palette, exposure and white balance then shift its own reference, not the features). With the segment's
area-weighted mean value V, mean saturation S, mean excess green G = 2G - R - B and variance of value
var_V:
  value_rel             V / the tile's median value (brightness relative to the tile).
  saturation_rel        S - the tile's median saturation.
  greenness_rel         G - the tile's median excess green.
  texture_var_rel       log10 of (var_V + 1e-5) / (the tile's segment-area-weighted median var_V + 1e-5):
                        texture variance relative to the tile (water is smooth).

Bin counts and radii come from `FeatureParams`; with other values the histogram / multiscale column
names follow them (`feature_columns(params)`), the defaults give exactly the 42 columns above.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
from scipy import ndimage, signal
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from semplan_ops.core.geometry import check_mesh_arrays, check_per_face, face_areas, face_normals
from semplan_ops.core.params import FeatureParams
from semplan_ops.core.errors import InputError

#: Ground level = lowest per-cell vertex-height quantile within the ground radius.
_GROUND_QUANTILE = 0.10
#: Grid cells per neighbourhood radius (accuracy of the disc neighbourhoods).
_CELLS_PER_RADIUS = 8
#: Neighbourhood grids never exceed this many cells per side (20 km sites stay small in memory).
_MAX_GRID_SIDE = 1500
#: Progressive morphological ground filter: height tolerance, m, and terrain slope allowed per metre
#: of radius step, and the largest tolerance, m (lower than a one-storey building).
_PMF_DH0_M = 0.5
_PMF_SLOPE = 0.3
_PMF_DH_MAX_M = 2.5
#: Level regions: faces within this tilt of horizontal, degrees, whose centroids differ by less than
#: this height across a shared edge, m (water is level to a few cm; noisy ground is not).
_LEVEL_TILT_DEG = 3.0
_LEVEL_DZ_M = 0.03
#: Rim slopes use at least this horizontal run, m (a vertical wall face has ~0 run).
_MIN_RUN_M = 0.05
#: Rim rises are clipped to +- this, m (a tall wall says "wall", not how tall).
_RISE_CLIP_M = 3.0
#: A rim neighbour counts as higher above this rise, m (above vertex noise of photogrammetric meshes).
_HIGHER_M = 0.1
#: Rim slopes steeper than this (rise / run, 1 = 45 degrees) are walls, quays or roof edges.
_WALL_SLOPE = 1.0


def feature_columns(params: FeatureParams = FeatureParams()) -> list[str]:
    """Feature column names in model order for `params` (42 names for the defaults)."""
    cols = ["mean_height", "medial_radius", "area", "relative_elevation", "triangle_density",
            "verticality", "linearity", "sphericity", "curvature", "mean_hue", "var_hue"]
    cols += [f"hue_hist_{i:02d}" for i in range(params.hue_bins)]
    cols += [f"elevation_rel_{r:g}m" for r in params.multiscale_radii_m]
    cols += ["z_std", "rim_rise", "rim_higher_fraction", "rim_wall_up_fraction", "rim_wall_down_fraction",
             "level_area", "level_z_std", "level_rim_rise", "level_rim_higher_fraction",
             "value_rel", "saturation_rel", "greenness_rel", "texture_var_rel"]
    return cols


#: The 42 feature names for the default `FeatureParams`, in model order.
FEATURE_COLUMNS: list[str] = feature_columns()


def rgb_to_hsv(rgb: np.ndarray) -> np.ndarray:
    """RGB (N, 3) in [0, 1] -> HSV (N, 3) with hue, saturation and value in [0, 1] (hue 0 = red)."""
    rgb = np.asarray(rgb, dtype=np.float64)
    r, g, b = rgb[:, 0], rgb[:, 1], rgb[:, 2]
    maxc = rgb.max(axis=1)
    minc = rgb.min(axis=1)
    delta = maxc - minc
    safe = np.where(delta > 0, delta, 1.0)
    h = np.where(maxc == r, (g - b) / safe,
                 np.where(maxc == g, 2.0 + (b - r) / safe, 4.0 + (r - g) / safe))
    h = np.where(delta > 0, (h / 6.0) % 1.0, 0.0)
    s = np.where(maxc > 0, delta / np.where(maxc > 0, maxc, 1.0), 0.0)
    return np.column_stack([h, s, maxc])


def _group_sum(seg: np.ndarray, values: np.ndarray, k: int) -> np.ndarray:
    """Sum of values (N,) or (N, m) per segment id (N,) -> (k,) or (k, m)."""
    if values.ndim == 1:
        return np.bincount(seg, weights=values, minlength=k)
    return np.column_stack([np.bincount(seg, weights=values[:, j], minlength=k) for j in range(values.shape[1])])


def _weighted_hist(seg: np.ndarray, values: np.ndarray, weights: np.ndarray, bins: int, k: int,
                   wsum: np.ndarray) -> np.ndarray:
    """Area-weighted, normalised histogram (k, bins) of values in [0, 1] per segment."""
    b = np.clip((values * bins).astype(np.int64), 0, bins - 1)
    h = np.bincount(seg * bins + b, weights=weights, minlength=k * bins).reshape(k, bins)
    return h / wsum[:, None]


def _medial_radius(vertices, faces, centroids, face_segment, k, area) -> np.ndarray:
    """(k,) largest centroid -> nearest own boundary-edge-midpoint distance per segment, m."""
    edges = np.sort(np.stack([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]], axis=1).reshape(-1, 2), axis=1)
    half_seg = np.repeat(face_segment, 3)
    # Group the half-edges by edge (1-D key sort): an edge bounds a segment when it is on the mesh border
    # or its faces belong to different segments.
    key = edges[:, 0] * len(vertices) + edges[:, 1]
    order = np.argsort(key)
    ks, ss = key[order], half_seg[order]
    starts = np.flatnonzero(np.r_[True, ks[1:] != ks[:-1]])
    n_per = np.diff(np.r_[starts, len(ks)])
    mixed = (n_per == 1) | (np.minimum.reduceat(ss, starts) != np.maximum.reduceat(ss, starts))
    boundary = np.empty(len(key), dtype=bool)
    boundary[order] = np.repeat(mixed, n_per)
    radius = np.sqrt(area / np.pi)
    if not boundary.any():
        return radius
    e = edges[boundary]
    mid = 0.5 * (vertices[e[:, 0]] + vertices[e[:, 1]])
    # A 4th coordinate of segment id x (more than the mesh diameter) keeps each query inside its segment.
    span = float(np.ptp(vertices, axis=0).max()) + 1.0
    sep = 4.0 * span
    tree = cKDTree(np.column_stack([mid, half_seg[boundary] * sep]))
    dist, _ = tree.query(np.column_stack([centroids, face_segment * sep]), k=1, workers=2)
    own = dist < 2.0 * span
    best = np.zeros(k)
    np.maximum.at(best, face_segment[own], dist[own])
    has_boundary = np.zeros(k, dtype=bool)
    has_boundary[half_seg[boundary]] = True
    return np.where(has_boundary, best, radius)


def _weighted_median(group: np.ndarray, values: np.ndarray, weights: np.ndarray, k: int) -> np.ndarray:
    """Weighted median (k,) of values (N,) per group id (N,) in 0..k-1 (0 for empty groups)."""
    out = np.zeros(k)
    if not len(values):
        return out
    order = np.lexsort((values, group))
    g, v, w = group[order], values[order], weights[order]
    cum = np.cumsum(w)
    total = np.bincount(g, weights=w, minlength=k)
    before = np.cumsum(total) - total
    has = np.unique(g)
    idx = np.searchsorted(cum, before[has] + 0.5 * total[has], side="left")
    out[has] = v[np.clip(idx, 0, len(v) - 1)]
    return out


def _manifold_edges(faces: np.ndarray, n_vertices: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Edges shared by exactly two faces: (fa (E,), fb (E,), vertex pairs (E, 2)); border and
    non-manifold edges are left out."""
    edges = np.sort(np.stack([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]], axis=1).reshape(-1, 2), axis=1)
    owner = np.repeat(np.arange(len(faces)), 3)
    key = edges[:, 0] * n_vertices + edges[:, 1]
    order = np.argsort(key, kind="stable")
    ks = key[order]
    starts = np.flatnonzero(np.r_[True, ks[1:] != ks[:-1]])
    n_per = np.diff(np.r_[starts, len(ks)])
    two = starts[n_per == 2]
    return owner[order[two]], owner[order[two + 1]], edges[order[two]]


def _level_regions(faces, centroids, normal_z, edges) -> np.ndarray:
    """Level region id (F,) of every face: connected faces that are horizontal within `_LEVEL_TILT_DEG`
    and whose centroids differ by less than `_LEVEL_DZ_M` in height across their shared edge (a water
    surface, a flat roof or a flat, noise-free yard); -1 for faces that are not horizontal."""
    fa, fb, _ = edges
    level = np.abs(normal_z) >= np.cos(np.radians(_LEVEL_TILT_DEG))
    link = level[fa] & level[fb] & (np.abs(centroids[fa, 2] - centroids[fb, 2]) < _LEVEL_DZ_M)
    n = len(faces)
    graph = coo_matrix((np.ones(int(link.sum())), (fa[link], fb[link])), shape=(n, n))
    _, comp = connected_components(graph, directed=False)
    return np.where(level, comp, -1)


def _level_features(vertices, faces, centroids, face_area, normal_z, seg, k, w, wsum, edges) -> np.ndarray:
    """(k, 4) level_area, level_z_std, level_rim_rise, level_rim_higher_fraction (module doc)."""
    region = _level_regions(faces, centroids, normal_z, edges)
    on = region >= 0
    out = np.zeros((k, 4))
    if not on.any():
        return out
    _, r = np.unique(region[on], return_inverse=True)
    n_r = int(r.max()) + 1
    r_face = np.full(len(faces), -1)
    r_face[on] = r
    r_area = np.bincount(r, weights=face_area[on], minlength=n_r)
    r_w = np.where(r_area > 0, r_area, 1.0)
    r_z = np.bincount(r, weights=face_area[on] * centroids[on, 2], minlength=n_r) / r_w
    r_var = np.bincount(r, weights=face_area[on] * (centroids[on, 2] - r_z[r]) ** 2, minlength=n_r) / r_w
    # Rim of the level regions: group ids n_r for every non-level face keep them out of the statistics.
    group = np.where(on, r_face, n_r)
    rim = _rim_features(vertices, centroids, group, n_r + 1, edges)[:n_r]
    per_face = np.zeros((len(faces), 4))
    per_face[on] = np.column_stack([r_area, np.sqrt(r_var), rim[:, 0], rim[:, 1]])[r]
    return _group_sum(seg, per_face * w[:, None], k) / wsum[:, None]


def _rim_features(vertices, centroids, group, k, edges) -> np.ndarray:
    """(k, 4) rim_rise, rim_higher_fraction, rim_wall_up_fraction, rim_wall_down_fraction (module doc) of
    the face groups `group` (F,) in 0..k-1 (segments or level regions), over the manifold `edges`."""
    fa, fb, e = edges
    cross = group[fa] != group[fb]
    fa, fb, e = fa[cross], fb[cross], e[cross]
    out = np.zeros((k, 4))
    if not len(e):
        return out
    mid = 0.5 * (vertices[e[:, 0]] + vertices[e[:, 1]])
    length = np.linalg.norm(vertices[e[:, 0]] - vertices[e[:, 1]], axis=1)
    own = np.concatenate([fa, fb])
    other = np.concatenate([fb, fa])
    mid2 = np.concatenate([mid, mid])
    w = np.concatenate([length, length])
    rise = centroids[other, 2] - mid2[:, 2]
    run = np.maximum(np.linalg.norm(centroids[other, :2] - mid2[:, :2], axis=1), _MIN_RUN_M)
    slope = rise / run
    seg = group[own]
    rim_len = np.bincount(seg, weights=w, minlength=k)
    safe = np.where(rim_len > 0, rim_len, 1.0)
    out[:, 0] = _weighted_median(seg, np.clip(rise, -_RISE_CLIP_M, _RISE_CLIP_M), w, k)
    out[:, 1] = np.bincount(seg, weights=w * (rise > _HIGHER_M), minlength=k) / safe
    out[:, 2] = np.bincount(seg, weights=w * (slope > _WALL_SLOPE), minlength=k) / safe
    out[:, 3] = np.bincount(seg, weights=w * (slope < -_WALL_SLOPE), minlength=k) / safe
    return out


def _tile_weighted_median(values: np.ndarray, weights: np.ndarray) -> float:
    """Weighted median of values (N,) with weights (N,) >= 0 (one group; 0 when empty)."""
    if not len(values):
        return 0.0
    order = np.argsort(values, kind="stable")
    cum = np.cumsum(weights[order])
    return float(values[order[min(int(np.searchsorted(cum, 0.5 * cum[-1])), len(cum) - 1)]])


def _grid_index(xy: np.ndarray, lo: np.ndarray, cell: float) -> np.ndarray:
    return np.floor((xy - lo) / cell).astype(np.int64)


def _disc(radius_cells: float) -> np.ndarray:
    r = int(np.ceil(radius_cells))
    yy, xx = np.mgrid[-r:r + 1, -r:r + 1]
    return (xx ** 2 + yy ** 2) <= radius_cells ** 2 + 1e-9


def _opening(grid: np.ndarray, radius_cells: float) -> np.ndarray:
    """Grey-scale opening (erosion then dilation) of a grid whose empty cells are +inf, with a square of
    side 2 r + 1 cells (separable, so its cost does not grow with the radius; a disc's would)."""
    size = 2 * int(np.ceil(radius_cells)) + 1
    eroded = ndimage.minimum_filter(grid, size=size, mode="constant", cval=np.inf)
    eroded[~np.isfinite(eroded)] = -np.inf  # no data within the radius: ignored by the dilation
    return ndimage.maximum_filter(eroded, size=size, mode="constant", cval=-np.inf)


def _ground_level(low: np.ndarray, cell: float, radius_m: float) -> np.ndarray:
    """Ground height per cell (same shape as `low`, m) by a progressive morphological filter (after
    Zhang et al. 2003): openings of the low-height grid with squares of half-side 1, 2, 4, ... up to
    radius_m; a cell is off the ground when an opening lowers it by more than `_PMF_DH0_M` +
    `_PMF_SLOPE` x the radius step (capped at `_PMF_DH_MAX_M`): objects narrower than the square stand
    out, while sloping ground, which an opening keeps, stays. Off-ground and empty cells take the height
    of the nearest ground cell. Empty cells of `low` are +inf; all-empty grids give +inf."""
    finite = np.isfinite(low)
    if not finite.any():
        return low
    surface = low
    off = ~finite
    radii = [r for r in 2.0 ** np.arange(0, 12) if r < radius_m] + [radius_m]
    prev = 0.0
    for r in radii:
        opened = _opening(surface, max(r / cell, 1.0))
        threshold = min(_PMF_DH0_M + _PMF_SLOPE * (r - prev), _PMF_DH_MAX_M)
        off |= finite & (surface - opened > threshold)
        surface = np.where(np.isfinite(opened), opened, surface)
        prev = r
    if off.all():
        return np.where(finite, surface, np.inf)
    _, (ii, jj) = ndimage.distance_transform_edt(off, return_indices=True)
    return low[ii, jj]


def _neighbourhood_features(vertices, centroids, face_area, seg_centroid_xy, mean_height, params):
    """Relative elevation (k,) and multiscale elevations (k, len(radii)) from disc neighbourhoods on a grid."""
    radii = [float(r) for r in params.multiscale_radii_m]
    lo = vertices[:, :2].min(axis=0)
    span = float(np.ptp(vertices[:, :2], axis=0).max())
    cell = max(min(radii + [params.ground_radius_m]) / _CELLS_PER_RADIUS, span / _MAX_GRID_SIDE, 1e-3)
    shape = tuple(_grid_index(vertices[:, :2].max(axis=0), lo, cell) + 1)
    seg_cell = np.clip(_grid_index(seg_centroid_xy, lo, cell), 0, np.array(shape) - 1)

    # Per-cell low quantile of vertex z (sort by cell then z, pick the quantile rank within each run).
    vc = _grid_index(vertices[:, :2], lo, cell)
    flat = vc[:, 0] * shape[1] + vc[:, 1]
    order = np.lexsort((vertices[:, 2], flat))
    flat_sorted = flat[order]
    starts = np.flatnonzero(np.r_[True, flat_sorted[1:] != flat_sorted[:-1]])
    n_per = np.diff(np.r_[starts, len(flat_sorted)])
    pick = order[starts + np.floor(_GROUND_QUANTILE * (n_per - 1)).astype(np.int64)]
    low = np.full(shape, np.inf)
    low.flat[flat_sorted[starts]] = vertices[pick, 2]
    ground = _ground_level(low, cell, params.ground_radius_m)[seg_cell[:, 0], seg_cell[:, 1]]
    rel = np.where(np.isfinite(ground), mean_height - ground, 0.0)

    # Area-weighted mean height within each radius: disc convolution of per-cell sums.
    fc = _grid_index(centroids[:, :2], lo, cell)
    fc = np.clip(fc, 0, np.array(shape) - 1)
    fflat = fc[:, 0] * shape[1] + fc[:, 1]
    n_cells = shape[0] * shape[1]
    area_grid = np.bincount(fflat, weights=face_area, minlength=n_cells).reshape(shape)
    z_grid = np.bincount(fflat, weights=face_area * centroids[:, 2], minlength=n_cells).reshape(shape)
    out = np.empty((len(mean_height), len(radii)))
    for j, r in enumerate(radii):
        kern = _disc(r / cell).astype(np.float64)
        a = signal.fftconvolve(area_grid, kern, mode="same")[seg_cell[:, 0], seg_cell[:, 1]]
        z = signal.fftconvolve(z_grid, kern, mode="same")[seg_cell[:, 0], seg_cell[:, 1]]
        # FFT round-off can leave ~1e-12 in empty neighbourhoods; those have no surroundings to compare with.
        tiny = a <= 1e-9 * max(float(face_area.sum()), 1.0)
        out[:, j] = np.where(tiny, 0.0, mean_height - z / np.where(tiny, 1.0, a))
    return rel, out


def segment_features(vertices: np.ndarray, faces: np.ndarray, face_colors: np.ndarray,
                     face_segment: np.ndarray, segments: pd.DataFrame,
                     params: FeatureParams = FeatureParams()) -> pd.DataFrame:
    """The §3.3.2 features of every plane segment.

    vertices (V, 3) float64 LOCAL metres; faces (F, 3) int64; face_colors (F, 3) RGB in [0, 1];
    face_segment (F,) int64 segment id of each face; segments: the plane-segment table with a
    `segment_id` column (one row per segment, every face's id among them).
    Returns a DataFrame in the table's row order: `segment_id` (int64) then `feature_columns(params)`
    (float64; 42 columns for the defaults, documented in the module docstring).
    Raises InputError on inconsistent shapes, ids or empty segments.
    """
    where = "segment_features"
    vertices, faces = check_mesh_arrays(vertices, faces, where, allow_empty=False)
    face_colors = check_per_face(face_colors, len(faces), where, "face_colors", width=3, dtype=np.float64)
    face_segment = check_per_face(face_segment, len(faces), where, "face_segment", dtype=np.int64)
    if "segment_id" not in segments.columns:
        raise InputError("segment_features: the segment table has no 'segment_id' column")
    ids = segments["segment_id"].to_numpy(dtype=np.int64)
    if face_segment.min() < 0 or not np.isin(np.unique(face_segment), ids).all():
        raise InputError("segment_features: face_segment holds ids that are not in the segment table; "
                           "pass the face_segment and table of the same segmentation")
    k = int(max(ids.max(), face_segment.max())) + 1
    counts = np.bincount(face_segment, minlength=k)
    if (counts[ids] == 0).any():
        raise InputError(f"segment_features: segments {ids[counts[ids] == 0][:5].tolist()} have no faces")

    tri = vertices[faces]
    centroids = tri.mean(axis=1)
    face_area = face_areas(vertices, faces)
    seg = face_segment
    area = _group_sum(seg, face_area, k)
    # Zero-area segments (all faces degenerate) fall back to unweighted statistics.
    w = np.where(area[seg] > 0, face_area, 1.0)
    wsum = np.where(area > 0, area, counts.astype(np.float64).clip(min=1))

    centre = _group_sum(seg, centroids * w[:, None], k) / wsum[:, None]
    mean_height = centre[:, 2]
    medial = _medial_radius(vertices, faces, centroids, seg, k, area)
    density = counts / np.where(area > 0, area, np.inf)

    # Eigen features: covariance of the segment surface (uniform density over its triangles, exact second
    # moment A/12 (sum d_i d_i^T + s s^T) per triangle, so the triangulation does not bias it), taken
    # about the segment centre (two-pass for precision).
    d = tri - centre[seg][:, None, :]
    ssum = d.sum(axis=1)
    outer = (np.einsum("fci,fcj->fij", d, d) + np.einsum("fi,fj->fij", ssum, ssum)) * (w / 12.0)[:, None, None]
    cov = _group_sum(seg, outer.reshape(-1, 9), k).reshape(k, 3, 3) / wsum[:, None, None]
    evals, evecs = np.linalg.eigh(cov)
    l3, l2, l1 = (np.clip(evals[:, i], 0.0, None) for i in range(3))
    l1s = np.where(l1 > 0, l1, 1.0)
    lsum = np.where(l1 + l2 + l3 > 0, l1 + l2 + l3, 1.0)
    verticality = 1.0 - np.abs(evecs[:, 2, 0])
    linearity = (l1 - l2) / l1s
    sphericity = l3 / l1s
    curvature = l3 / lsum

    hsv = rgb_to_hsv(face_colors)
    ang = 2.0 * np.pi * hsv[:, 0]
    cs = _group_sum(seg, np.column_stack([np.cos(ang), np.sin(ang)]) * w[:, None], k) / wsum[:, None]
    mean_hue = (np.arctan2(cs[:, 1], cs[:, 0]) / (2.0 * np.pi)) % 1.0
    var_hue = np.clip(1.0 - np.hypot(cs[:, 0], cs[:, 1]), 0.0, 1.0)
    sv = hsv[:, 1:]
    mean_sv = _group_sum(seg, sv * w[:, None], k) / wsum[:, None]
    var_sv = _group_sum(seg, (sv - mean_sv[seg]) ** 2 * w[:, None], k) / wsum[:, None]
    exg = 2.0 * face_colors[:, 1] - face_colors[:, 0] - face_colors[:, 2]
    greenness = _group_sum(seg, exg * w, k) / wsum

    hist_h = _weighted_hist(seg, hsv[:, 0], w, params.hue_bins, k, wsum)

    rel, multi = _neighbourhood_features(vertices, centroids, face_area, centre[:, :2], mean_height, params)

    z_std = np.sqrt(np.clip(cov[:, 2, 2], 0.0, None))
    edges = _manifold_edges(faces, len(vertices))
    rim = _rim_features(vertices, centroids, seg, k, edges)
    normal_z = face_normals(vertices, faces)[:, 2]
    level = _level_features(vertices, faces, centroids, face_area, normal_z, seg, k, w, wsum, edges)
    tile_value = max(_tile_weighted_median(hsv[:, 2], face_area), 0.02)
    tile_sat = _tile_weighted_median(hsv[:, 1], face_area)
    tile_green = _tile_weighted_median(exg, face_area)
    tile_var = _tile_weighted_median(var_sv[ids, 1], area[ids])
    colour_rel = np.column_stack([mean_sv[:, 1] / tile_value, mean_sv[:, 0] - tile_sat, greenness - tile_green,
                                  np.log10((var_sv[:, 1] + 1e-5) / (tile_var + 1e-5))])

    table = np.column_stack([
        mean_height, medial, area, rel, density,
        verticality, linearity, sphericity, curvature,
        mean_hue, var_hue, hist_h, multi, z_std, rim, level, colour_rel,
    ])[ids]
    out = pd.DataFrame(table, columns=feature_columns(params))
    out.insert(0, "segment_id", ids)
    return out
