"""Sky-view RTK check (§3.5.2): visible-sky fraction of an upward fisheye, and raising of low views.

The paper renders upward images of the proxy with OpenGL, remaps them to a fisheye and counts sky
pixels. Here the fisheye's pixels are ray cast directly (open3d RaycastingScene through
`semplan_ops.viewpoints.reconstructability.MeshRaycaster`): each pixel gets exactly the ray it would show, which
is what rendering + remapping approximates.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
import open3d as o3d
import pandas as pd

from semplan_ops.viewpoints.camera import pitch_yaw_from_direction
from semplan_ops.core.params import SafetyParams, SkyViewParams
from semplan_ops.safety.shell import SAFETY_STATUSES, ShellCollider, sight_lines_blocked
from semplan_ops.core.errors import InputError

#: Rays per open3d call (views x pixels are flattened and cast in chunks of this size, ~50 bytes a ray).
_RAY_CHUNK = 1 << 19
#: Azimuth sectors of the `HeightBound` elevation bound.
_SECTORS = 32
#: Cells per side of the `HeightBound` grid (the cell size is at least 1 m).
_BOUND_CELLS = 64
#: Angular margin (rad) added to the obstruction bound, far above float32 ray round-off.
_BOUND_MARGIN_RAD = 1e-3
#: The bound's cells are grown by this (m) on every side and in height, far above the float32
#: rounding of ray origins in the LOCAL frame.
_BOUND_SLACK_M = 1e-3

SKY_STATUSES = ("not checked", "ok", "raised", "low")


def fisheye_directions(resolution: int = 256) -> np.ndarray:
    """Unit ray directions (P, 3) of the pixels inside the image circle of an upward fisheye.

    Equidistant projection: a square image of resolution x resolution pixels, centre = zenith, image
    radius r (1 at the circle's edge) proportional to the zenith angle, r = theta / 90 deg, so the
    circle's edge is the horizon; the azimuth phi is the polar angle in the image. A pixel centre at
    (u, v) in [-1, 1]^2 with r = |(u, v)| <= 1 looks along (sin t cos p, sin t sin p, cos t) with
    t = r pi / 2, p = atan2(v, u).
    """
    if not isinstance(resolution, (int, np.integer)) or resolution < 2:
        raise InputError(f"resolution = {resolution!r}: the fisheye needs an integer >= 2 pixels per side")
    c = (np.arange(resolution) + 0.5) / resolution * 2.0 - 1.0
    u, v = np.meshgrid(c, c, indexing="ij")
    r = np.hypot(u, v)
    keep = r <= 1.0
    theta = r[keep] * (np.pi / 2)
    phi = np.arctan2(v[keep], u[keep])
    return np.column_stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)])


@dataclass(frozen=True)
class HeightBound:
    """Upper bound of a mesh's height over a coarse grid, to skip fisheye rays that cannot hit.

    top: (m, n) float64, in each cell the highest z of any face whose XY bounding box overlaps the
    cell (-inf where none does), so every mesh point in the cell is at or below it; cell_size (m);
    origin_xy (2,) (m, LOCAL).
    """

    top: np.ndarray
    cell_size: float
    origin_xy: np.ndarray

    @classmethod
    def from_mesh(cls, vertices, faces, cell_size: float | None = None) -> "HeightBound":
        """Bound grid of a mesh (vertices (V, 3) m, faces (F, 3)); default cell: extent / 64, >= 1 m."""
        tri = np.asarray(vertices, dtype=np.float64)[np.asarray(faces)]
        lo, hi = tri.min(axis=1), tri.max(axis=1)
        origin = lo[:, :2].min(axis=0)
        extent = hi[:, :2].max(axis=0) - origin
        if cell_size is None:
            cell_size = max(float(extent.max()) / _BOUND_CELLS, 1.0)
        shape = np.maximum(np.ceil(extent / cell_size).astype(np.int64), 1)
        i0 = np.clip(np.floor((lo[:, :2] - origin) / cell_size).astype(np.int64), 0, shape - 1)
        i1 = np.clip(np.floor((hi[:, :2] - origin) / cell_size).astype(np.int64), 0, shape - 1)
        span = i1 - i0 + 1
        count = span[:, 0] * span[:, 1]
        face = np.repeat(np.arange(len(tri)), count)
        rank = np.arange(face.size) - np.repeat(np.cumsum(count) - count, count)
        ii = i0[face, 0] + rank // span[face, 1]
        jj = i0[face, 1] + rank % span[face, 1]
        top = np.full(tuple(shape), -np.inf)
        np.maximum.at(top, (ii, jj), hi[face, 2])
        return cls(top=top, cell_size=float(cell_size), origin_xy=origin)

    def sector_elevation(self, positions, n_sectors: int = _SECTORS) -> np.ndarray:
        """(N, n_sectors) rad: from positions (N, 3), no mesh point whose azimuth lies in sector s
        ([s, s + 1) x 2 pi / n_sectors from +x, counter-clockwise) is seen above elevation [:, s].

        A cell whose top is U, at horizontal gap g from the position, bounds the elevation of its points
        by atan2(U - z, g) over the azimuths its rectangle subtends; a sector's bound is the max over
        the cells that reach into it (pi/2 in every sector from a cell the position is inside, 0 where
        no cell rises above z). Cells are grown by `_BOUND_SLACK_M` and the angles by
        `_BOUND_MARGIN_RAD`, which covers float32 ray origins and directions.
        """
        positions = np.ascontiguousarray(positions, dtype=np.float64).reshape(-1, 3)
        occ = np.isfinite(self.top)
        ci, cj = np.nonzero(occ)
        return _sector_bounds(positions, self.origin_xy[0] + ci * self.cell_size,
                              self.origin_xy[1] + cj * self.cell_size, self.top[occ], self.cell_size,
                              int(n_sectors), _BOUND_SLACK_M, _BOUND_MARGIN_RAD)


@numba.njit(cache=True)
def _sector_bounds(pos, x0, y0, top, cell, n_sectors, slack, margin):
    """Kernel of `HeightBound.sector_elevation`: pos (N, 3); cells with lower corners (x0, y0) (C,),
    side `cell` and tops (C,)."""
    out = np.zeros((len(pos), n_sectors))
    width = 2.0 * np.pi / n_sectors
    for i in range(len(pos)):
        px, py, pz = pos[i, 0], pos[i, 1], pos[i, 2]
        for c in range(len(top)):
            rise = top[c] - pz + slack
            if rise <= 0.0:
                continue
            ax, bx = x0[c] - slack, x0[c] + cell + slack
            ay, by = y0[c] - slack, y0[c] + cell + slack
            gx = max(ax - px, px - bx, 0.0)
            gy = max(ay - py, py - by, 0.0)
            elevation = np.arctan2(rise, np.hypot(gx, gy)) + margin
            if gx == 0.0 and gy == 0.0:
                for s in range(n_sectors):
                    out[i, s] = max(out[i, s], elevation)
                continue
            # The rectangle does not hold the position: its corners span < pi around their centre's azimuth.
            mid = np.arctan2(0.5 * (ay + by) - py, 0.5 * (ax + bx) - px)
            lo, hi = 0.0, 0.0
            for cx, cy in ((ax, ay), (ax, by), (bx, ay), (bx, by)):
                d = np.arctan2(cy - py, cx - px) - mid
                d = (d + np.pi) % (2.0 * np.pi) - np.pi
                lo, hi = min(lo, d), max(hi, d)
            s0 = int(np.floor((mid + lo - margin) / width))
            s1 = int(np.floor((mid + hi + margin) / width))
            for s in range(s0, min(s1, s0 + n_sectors - 1) + 1):
                k = s % n_sectors
                out[i, k] = max(out[i, k], elevation)
    return out


def sky_view_ratio(raycaster, positions, resolution: int = 256, height_bound: HeightBound | None = None
                   ) -> np.ndarray:
    """Visible-sky fraction (N,) in [0, 1] of an upward equidistant fisheye at positions (N, 3) (m, LOCAL).

    raycaster: `MeshRaycaster` of the proxy mesh (its open3d scene answers any-hit queries, cheaper
    than first hits; an object with only `first_hit_distance` works too). Each pixel inside the image
    circle (see `fisheye_directions`) casts a ray from the position; the ratio is the fraction of those
    rays that hit nothing. All views x pixels are cast in chunks of ~0.5 M rays.
    height_bound: optional `HeightBound.from_mesh` of the same mesh; pixels above a view's bound on the
    obstruction elevation in their azimuth sector (`HeightBound.sector_elevation`) cannot hit anything
    and are counted as sky without casting (same result, far fewer rays for views in the open or
    beside one facade).
    """
    positions = np.asarray(positions, dtype=np.float64)
    if positions.ndim != 2 or positions.shape[1] != 3 or not np.all(np.isfinite(positions)):
        raise InputError(f"positions: expected a finite (N, 3) array in metres, got shape {positions.shape}")
    dirs = fisheye_directions(resolution)
    n_pix = len(dirs)
    n_sectors = _SECTORS if height_bound is not None else 1
    sector = np.floor(np.arctan2(dirs[:, 1], dirs[:, 0]) / (2.0 * np.pi / n_sectors)).astype(np.int64) % n_sectors
    # Pixels by sector, lowest first within each: a view casts a prefix of every sector's block.
    order = np.lexsort((dirs[:, 2], sector))
    dirs32 = dirs[order].astype(np.float32)
    block = np.searchsorted(sector[order], np.arange(n_sectors + 1))
    if height_bound is None:
        n_cast = np.full((len(positions), 1), n_pix)
    else:
        limit = np.sin(np.minimum(height_bound.sector_elevation(positions, n_sectors), np.pi / 2))
        z = dirs32[:, 2].astype(np.float64)
        n_cast = np.stack([np.searchsorted(z[block[s]:block[s + 1]], limit[:, s], side="right")
                           for s in range(n_sectors)], axis=1)
        n_cast[limit >= 1.0] = np.diff(block)[np.nonzero(limit >= 1.0)[1]]
    scene = getattr(raycaster, "scene", None)
    pos32 = positions.astype(np.float32)
    hits = np.zeros(len(positions), dtype=np.int64)
    per_view = n_cast.sum(axis=1)
    ends = np.cumsum(per_view)
    start = 0
    while start < len(positions):
        # Views [start, stop) with together about _RAY_CHUNK rays (at least one view).
        stop = max(int(np.searchsorted(ends, ends[start] - per_view[start] + _RAY_CHUNK, side="right")), start + 1)
        count = n_cast[start:stop].ravel()
        first = np.tile(block[:-1], stop - start)
        rays = np.empty((int(count.sum()), 6), dtype=np.float32)
        rays[:, :3] = np.repeat(pos32[start:stop], per_view[start:stop], axis=0)
        rays[:, 3:] = dirs32[np.arange(len(rays)) - np.repeat(np.cumsum(count) - count - first, count)]
        if isinstance(scene, o3d.t.geometry.RaycastingScene):
            hit = scene.test_occlusions(o3d.core.Tensor.from_numpy(rays)).numpy()
        else:
            hit = np.isfinite(raycaster.first_hit_distance(rays[:, :3].astype(np.float64),
                                                           rays[:, 3:].astype(np.float64)))
        # Hits per view: differences of the running hit count at the views' last rays.
        total = np.r_[0, np.cumsum(hit, dtype=np.int64)]
        hits[start:stop] = np.diff(total[np.r_[0, np.cumsum(per_view[start:stop])]])
        start = stop
    return 1.0 - hits / n_pix


def _heights_table(building_heights) -> dict[int, tuple[float, float]]:
    if isinstance(building_heights, pd.DataFrame):
        if not {"building_id", "base_z", "top_z"} <= set(building_heights.columns):
            raise InputError("building_heights: a DataFrame needs columns building_id, base_z, top_z")
        return {int(b): (float(lo), float(hi)) for b, lo, hi in
                building_heights[["building_id", "base_z", "top_z"]].itertuples(index=False)}
    return {int(k): (float(v[0]), float(v[1])) for k, v in dict(building_heights).items()}


def raise_low_views(views: pd.DataFrame, building_heights, raycaster, collider: ShellCollider,
                    params: SkyViewParams = SkyViewParams(), safety: SafetyParams = SafetyParams(),
                    height_bound: HeightBound | None = None) -> pd.DataFrame:
    """Sky-view check and raising of low building views (§3.5.2).

    views: viewpoint table after `shell.adjust_viewpoints` (x, y, z, pitch_deg, yaw_deg, target_x/y/z,
    target_nx/ny/nz, building_id; rows with safety_status "dropped" are skipped).
    building_heights: building_id -> (base_z, top_z) in m (dict, Series of pairs, or a DataFrame with
    columns building_id, base_z, top_z). raycaster: `MeshRaycaster` of the proxy; collider: the shell;
    height_bound: optional `HeightBound` of the proxy, passed to `sky_view_ratio` (speed only).

    A building view is checked when its height above its building's base is below height_fraction x
    the building's height. If its sky-view ratio is below min_ratio it is raised vertically in
    raise_step_m steps, still aimed at its sample (pitch recomputed, x, y and heading kept). A raised
    pose counts only if its viewing angle (between the sample->view direction and the target normal)
    is <= max_view_angle_deg and it passes the safety shell (view box of side 2 d_safe, line of sight);
    raising stops at the first counted pose with ratio >= min_ratio ("raised"), or when the angle
    limit is passed or the view would rise above its building's top. A view that never passes keeps
    the counted pose with the best ratio (the original pose if none is better) and is flagged "low".

    Returns a copy with the final poses and columns sky_ratio_before, sky_ratio_after (NaN when not
    checked), raise_m (m) and sky_status ("not checked" | "ok" | "raised" | "low"); a clearance_m
    column (from `adjust_viewpoints`) is updated for raised views.
    """
    required = ["x", "y", "z", "pitch_deg", "yaw_deg", "target_x", "target_y", "target_z",
                "target_nx", "target_ny", "target_nz", "building_id"]
    missing = [c for c in required if c not in views.columns]
    if missing:
        raise InputError(f"views: missing columns {missing}; expected the internal viewpoint table")
    heights = _heights_table(building_heights)
    out = views.copy()
    n = len(out)
    before = np.full(n, np.nan)
    after = np.full(n, np.nan)
    raise_m = np.zeros(n)
    status = np.full(n, "not checked", dtype=object)
    bid = out["building_id"].to_numpy(dtype=np.int64)
    kept = (out["safety_status"].to_numpy() != "dropped") if "safety_status" in out.columns else np.ones(n, bool)
    is_building = bid >= 0
    if "class" in out.columns:
        is_building &= out["class"].to_numpy() == "building"
    unknown = sorted({int(b) for b in bid[is_building & kept]} - heights.keys())
    if unknown:
        raise InputError(f"building_heights: no (base_z, top_z) for building ids {unknown[:10]}")
    ids = pd.Series(bid)
    base = ids.map({k: v[0] for k, v in heights.items()}).to_numpy(dtype=np.float64)
    top = ids.map({k: v[1] for k, v in heights.items()}).to_numpy(dtype=np.float64)
    pos = out[["x", "y", "z"]].to_numpy(dtype=np.float64)
    sample = out[["target_x", "target_y", "target_z"]].to_numpy(dtype=np.float64)
    normal = out[["target_nx", "target_ny", "target_nz"]].to_numpy(dtype=np.float64)
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    checked = np.flatnonzero(is_building & kept & (pos[:, 2] - base < params.height_fraction * (top - base)))
    if checked.size:
        before[checked] = sky_view_ratio(raycaster, pos[checked], params.resolution_px, height_bound)
    after[checked] = before[checked]
    status[checked] = "ok"
    pending = checked[before[checked] < params.min_ratio]
    status[pending] = "low"
    cos_max = np.cos(np.radians(params.max_view_angle_deg))
    k = 0
    while pending.size:
        k += 1
        cand = pos[pending].copy()
        cand[:, 2] += k * params.raise_step_m
        ray = cand - sample[pending]
        cos_angle = np.einsum("ij,ij->i", ray, normal[pending]) / np.linalg.norm(ray, axis=1)
        alive = (cos_angle >= cos_max) & (cand[:, 2] <= top[pending])
        pending, cand = pending[alive], cand[alive]
        if not pending.size:
            break
        safe = ~collider.boxes_collide(cand, safety.d_safe)
        safe[safe] = ~sight_lines_blocked(collider, cand[safe], sample[pending[safe]])
        ratio = np.full(len(pending), -np.inf)
        if np.any(safe):
            ratio[safe] = sky_view_ratio(raycaster, cand[safe], params.resolution_px, height_bound)
        better = safe & (ratio > after[pending])
        after[pending[better]] = ratio[better]
        raise_m[pending[better]] = k * params.raise_step_m
        passed = better & (ratio >= params.min_ratio)
        status[pending[passed]] = "raised"
        pending = pending[~passed]
    moved = raise_m > 0
    if np.any(moved):
        new_pos = pos[moved].copy()
        new_pos[:, 2] += raise_m[moved]
        pitch, yaw = pitch_yaw_from_direction(sample[moved] - new_pos,
                                              out["yaw_deg"].to_numpy(dtype=np.float64)[moved])
        out.loc[moved, "z"] = new_pos[:, 2]
        out.loc[moved, "pitch_deg"] = pitch
        out.loc[moved, "yaw_deg"] = yaw
        if "clearance_m" in out.columns:
            out.loc[moved, "clearance_m"] = collider.clearance(new_pos)
    out["sky_ratio_before"] = before
    out["sky_ratio_after"] = after
    out["raise_m"] = raise_m
    out["sky_status"] = pd.Series(status, index=out.index, dtype=object).astype(str)
    return out


def safety_summary(views: pd.DataFrame, bins: int = 10) -> dict:
    """Metadata of §3.5 for a table after `adjust_viewpoints` (and optionally `raise_low_views`).

    Returns a JSON-able dict: n_views, counts per safety_status, n_raised / n_low (sky statuses),
    min_clearance_m over the kept (not dropped) views, and sky_histogram {"edges": bins + 1 values in
    [0, 1], "before": counts, "after": counts} of the checked views' ratios.
    """
    out: dict = {"n_views": int(len(views))}
    if "safety_status" in views.columns:
        counts = views["safety_status"].value_counts()
        out.update({f"n_{k}": int(counts.get(k, 0)) for k in SAFETY_STATUSES})
        kept = views["safety_status"] != "dropped"
        if "clearance_m" in views.columns and kept.any():
            out["min_clearance_m"] = float(views.loc[kept, "clearance_m"].min())
    if "sky_status" in views.columns:
        counts = views["sky_status"].value_counts()
        out.update({f"n_sky_{k.replace(' ', '_')}": int(counts.get(k, 0)) for k in SKY_STATUSES})
        edges = np.linspace(0.0, 1.0, bins + 1)
        checked = views["sky_status"] != "not checked"
        out["sky_histogram"] = {
            "edges": edges.tolist(),
            "before": np.histogram(views.loc[checked, "sky_ratio_before"], edges)[0].tolist(),
            "after": np.histogram(views.loc[checked, "sky_ratio_after"], edges)[0].tolist()}
    return out
