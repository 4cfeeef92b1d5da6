"""DSM safety shell (§3.5.1): a gridded top-surface model of the proxy mesh and collision queries on it.

The shell is an m x n grid of d x d cells laid on the XY plane at the proxy's lowest elevation
`base_z`. Cell (i, j) covers x in [ox + i d, ox + (i+1) d], y in [oy + j d, oy + (j+1) d] (i along x,
j along y) and becomes the axis-aligned box [base_z, elevation[i, j]] of that footprint; cells whose
top is base_z (no mesh above them) are empty. `ShellCollider` puts the boxes into one python-fcl
`DynamicAABBTreeCollisionManager` and answers the viewpoint queries of §3.5.1 (view box collision,
line of sight, clearance), vectorised on the grid; the grid queries are exact for the union of boxes
and agree with fcl (tests/test_shell.py checks both).

`adjust_viewpoints` applies the paper's rule: a view whose 2 d_safe box hits the shell, or whose
line of sight to its sample crosses the shell, is rotated about the sample in the vertical plane,
upwards, until free, or dropped past the rotation limit.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import fcl
import numba
import numpy as np
import pandas as pd
from scipy import ndimage

from semplan_ops.viewpoints.camera import pitch_yaw_from_direction
from semplan_ops.core.geometry import check_mesh_arrays
from semplan_ops.core.params import SafetyParams
from semplan_ops.core.errors import InputError

#: Bounds of the grid interval (m); the paper uses 0.5-1 m.
CELL_SIZE_RANGE_M = (0.1, 5.0)
#: Points per chunk in the vectorised grid queries (bounds temporary memory).
_CHUNK = 4096
#: Downward rays start this far (m) above the mesh top.
_RAY_START_ABOVE_M = 1.0


@dataclass(frozen=True)
class DSMShell:
    """Gridded DSM safety shell.

    elevation: (m, n) float64, top elevation (m, LOCAL z) of cell (i, j), i along x, j along y;
        cells with no mesh above them hold base_z.
    cell_size: grid interval d (m).
    origin_xy: (2,) float64, the (x, y) of the grid's lower-left corner (m, LOCAL).
    base_z: the proxy's lowest elevation (m), the bottom of every cell box.
    """

    elevation: np.ndarray
    cell_size: float
    origin_xy: np.ndarray
    base_z: float

    @property
    def shape(self) -> tuple[int, int]:
        return self.elevation.shape

    def cell_centers(self) -> np.ndarray:
        """(m, n, 2) float64 (x, y) of every cell centre (m)."""
        m, n = self.shape
        x = self.origin_xy[0] + (np.arange(m) + 0.5) * self.cell_size
        y = self.origin_xy[1] + (np.arange(n) + 0.5) * self.cell_size
        return np.stack(np.meshgrid(x, y, indexing="ij"), axis=-1)

    def occupied(self) -> np.ndarray:
        """(m, n) bool: cells whose box has positive height."""
        return self.elevation > self.base_z

    def cell_boxes(self) -> tuple[np.ndarray, np.ndarray]:
        """Boxes of the occupied cells: (lo (K, 3), hi (K, 3)) corners in metres, K = occupied cells."""
        occ = self.occupied()
        i, j = np.nonzero(occ)
        d = self.cell_size
        lo = np.column_stack([self.origin_xy[0] + i * d, self.origin_xy[1] + j * d,
                              np.full(i.size, self.base_z)])
        hi = np.column_stack([lo[:, 0] + d, lo[:, 1] + d, self.elevation[i, j]])
        return lo, hi


def dsm_footprint(radius_m: float, cell_size: float, slack_cells: int = 1,
                  reach_cells: int | None = None) -> np.ndarray:
    """Disc footprint (2r+1, 2r+1) bool of the DSM cells within radius_m of the centre cell, r = reach_cells
    (default ceil(radius_m / cell_size) + slack_cells).

    Cell (i, j) is in when the gap between it and the centre cell, measured (max(|i| - slack, 0) d,
    max(|j| - slack, 0) d), is at most radius_m: slack 1 = box-to-box distance (the cells a box of the
    centre cell comes within radius_m of), slack 2 = one more cell of margin, slack 0 = centre-to-centre."""
    d = float(cell_size)
    r = int(np.ceil(radius_m / d)) + slack_cells if reach_cells is None else int(reach_cells)
    gap = np.maximum(np.abs(np.arange(-r, r + 1)) - slack_cells, 0) * d
    return np.hypot(gap[:, None], gap[None, :]) <= radius_m


def grow_dsm(elevation: np.ndarray, footprint: np.ndarray, pad_cells: int = 0, edge: str = "empty") -> np.ndarray:
    """The one horizontal growth of a DSM top-elevation grid: every cell takes the max of the cells under
    `footprint` (`dsm_footprint`) centred on it (scipy grey dilation).

    elevation (m, n) float64 (m, LOCAL z), i along x like DSMShell; pad_cells: cells of -inf added on every
    side first (the result is (m + 2p, n + 2p), its origin p cells lower-left of the input's); edge:
    "empty" = nothing beyond the (padded) grid, "nearest" = the border cells continue outwards."""
    if edge not in ("empty", "nearest"):
        raise ValueError(f"grow_dsm: edge must be 'empty' or 'nearest', got {edge!r}")
    top = np.asarray(elevation, dtype=np.float64)
    if pad_cells > 0:
        top = np.pad(top, pad_cells, mode="constant", constant_values=-np.inf)
    if footprint.shape == (1, 1) and footprint.all():
        return top.copy()
    if edge == "nearest":
        return ndimage.maximum_filter(top, footprint=footprint, mode="nearest")
    return ndimage.maximum_filter(top, footprint=footprint, mode="constant", cval=-np.inf)


def _check_cell_size(cell_size: float) -> float:
    lo, hi = CELL_SIZE_RANGE_M
    if not np.isfinite(cell_size) or not lo <= cell_size <= hi:
        raise InputError(f"cell_size = {cell_size!r} m: the DSM grid interval must lie in [{lo}, {hi}] m "
                         f"(the paper uses 0.5-1 m); set [safety] cell_size_m accordingly")
    return float(cell_size)


def _first_hit_down(vertices, faces, origins, raycaster):
    """Distances (N,) from origins (N, 3) straight down to the mesh (inf where nothing is hit)."""
    directions = np.zeros_like(origins)
    directions[:, 2] = -1.0
    if raycaster is None:
        from semplan_ops.viewpoints.reconstructability import MeshRaycaster  # open3d: only when building a shell

        raycaster = MeshRaycaster(vertices, faces)
    return np.asarray(raycaster.first_hit_distance(origins, directions), dtype=np.float64)


def build_dsm_shell(vertices, faces, cell_size: float = 1.0, raycaster=None) -> DSMShell:
    """Build the DSM safety shell of a mesh by batched vertical ray casting.

    vertices (V, 3) float64 LOCAL metres, faces (F, 3) int; cell_size d in metres, [0.1, 5].
    raycaster: optional `semplan_ops.viewpoints.reconstructability.MeshRaycaster` of the same mesh (anything with
        `first_hit_distance(origins (N,3), directions (N,3)) -> (N,)`), reused if given, else built.

    The paper casts an upward ray from each grid point on the base plane and keeps the highest
    intersection; that is exactly the first hit of a downward ray cast from above the mesh top, so
    downward casts are used. A cell box must cover everything above its whole footprint, not just
    above its centre (a facade crossing a cell off-centre would otherwise stick out of the shell), so
    rays are cast on a half-cell lattice -- each cell's centre, corners and edge midpoints -- and a
    cell's top is the max of its 9 lattice hits and of the mesh vertices falling in the cell. A wall
    crossing the cell reaches the cell's edges, where lattice points sample the roof behind it; only
    detail narrower than half a cell that falls between lattice points and has no vertex in the cell
    can be under-estimated. Cells with no surface at all above them (holes of the proxy) take the
    elevation of the nearest observed cell: unknown space is not free space.
    """
    cell_size = _check_cell_size(cell_size)
    vertices, faces = check_mesh_arrays(vertices, faces, "build_dsm_shell", allow_empty=False)
    used = vertices[np.unique(faces)]
    lo, hi = used.min(axis=0), used.max(axis=0)
    extent = hi[:2] - lo[:2]
    if not np.all(extent > 0):
        raise InputError(f"mesh has no horizontal extent (x extent {extent[0]:g} m, y extent {extent[1]:g} m): "
                         "a DSM shell needs a mesh that covers an area in XY")
    m, n = np.maximum(np.ceil(extent / cell_size).astype(int), 1)
    shell_origin = lo[:2].copy()
    base_z = float(lo[2])
    lx = shell_origin[0] + np.arange(2 * m + 1) * (cell_size / 2)
    ly = shell_origin[1] + np.arange(2 * n + 1) * (cell_size / 2)
    lattice = np.stack(np.meshgrid(lx, ly, indexing="ij"), axis=-1).reshape(-1, 2)
    z_start = hi[2] + _RAY_START_ABOVE_M
    origins = np.column_stack([lattice, np.full(len(lattice), z_start)])
    t = _first_hit_down(vertices, faces, origins, raycaster)
    hits = np.where(np.isfinite(t), z_start - t, base_z).reshape(2 * m + 1, 2 * n + 1)
    # Cell (i, j) owns lattice points [2i, 2i+2] x [2j, 2j+2].
    elevation = np.lib.stride_tricks.sliding_window_view(hits, (3, 3))[::2, ::2].max(axis=(2, 3))
    # Vertices raise their cell's top so the box covers the whole footprint, not just the centre.
    ij = np.floor((used[:, :2] - shell_origin) / cell_size).astype(np.int64)
    ij[:, 0] = np.clip(ij[:, 0], 0, m - 1)
    ij[:, 1] = np.clip(ij[:, 1], 0, n - 1)
    np.maximum.at(elevation, (ij[:, 0], ij[:, 1]), used[:, 2])
    # Holes of the proxy (no surface above a cell: unreconstructed glass, water, tile gaps) are unknown
    # space, not free space down to base_z: they take the elevation of the nearest observed cell.
    observed = np.lib.stride_tricks.sliding_window_view(np.isfinite(t).reshape(hits.shape), (3, 3))[::2, ::2]
    observed = observed.any(axis=(2, 3))
    observed[ij[:, 0], ij[:, 1]] = True
    if not observed.all():
        nearest = ndimage.distance_transform_edt(~observed, return_distances=False, return_indices=True)
        elevation = elevation[nearest[0], nearest[1]]
    return DSMShell(elevation=np.maximum(elevation, base_z), cell_size=cell_size,
                    origin_xy=shell_origin, base_z=base_z)


def _as_points(name, a) -> np.ndarray:
    a = np.asarray(a, dtype=np.float64)
    if a.ndim == 1 and a.size == 3:
        a = a[None, :]
    if a.ndim != 2 or a.shape[1] != 3:
        raise InputError(f"{name}: expected an (N, 3) array of points in metres, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise InputError(f"{name}: contains NaN or infinite coordinates")
    return a


class ShellCollider:
    """Collision queries against a DSM shell.

    Holds the grid itself and, built on first use, one fcl.Box per occupied cell in a single
    `fcl.DynamicAABBTreeCollisionManager` (`.manager`); the public queries are vectorised on the grid
    and exact for the union of the cell boxes. `boxes_collide(..., backend="fcl")` answers the same
    question through fcl, and `clearance` asks it only for points far from every box.
    """

    def __init__(self, shell: DSMShell):
        self.shell = shell
        # Empty cells are -inf so max-over-cells ignores them; the box bottom is always base_z.
        self._top = np.where(shell.occupied(), shell.elevation, -np.inf)
        self._blocking_cache: dict[float, tuple[np.ndarray, np.ndarray]] = {}

    @functools.cached_property
    def manager(self) -> fcl.DynamicAABBTreeCollisionManager:
        """The fcl manager of the cell boxes, built on first use: ~800 bytes and ~5 us per box (a 650 m
        site at 1 m cells has ~420k), which most queries never need."""
        lo, hi = self.shell.cell_boxes()
        size = hi - lo
        centre = (lo + hi) / 2
        # python-fcl has no batch constructor: one object per occupied cell. The manager does not keep
        # the Python objects alive: they are held here.
        self._objects = [fcl.CollisionObject(fcl.Box(*s), fcl.Transform(c)) for s, c in zip(size, centre)]
        manager = fcl.DynamicAABBTreeCollisionManager()
        manager.registerObjects(self._objects)
        manager.setup()
        return manager

    @property
    def n_boxes(self) -> int:
        return int(np.count_nonzero(self.shell.occupied()))

    def _cell_index(self, xy):
        return np.floor((xy - self.shell.origin_xy) / self.shell.cell_size).astype(np.int64)

    def boxes_collide(self, centers, half_size: float, backend: str = "grid") -> np.ndarray:
        """Do axis-aligned cubes of side 2*half_size (m) centred at centers (N, 3) intersect the shell?

        Returns (N,) bool. backend "grid" (default): exact test on the grid, vectorised -- a cube hits
        the shell iff the highest occupied cell its footprint overlaps is above the cube's bottom and
        the cube's top is above base_z. backend "fcl": one fcl box-vs-manager query per cube (slow,
        the independent reference). Cubes that only touch a box face may differ between backends.
        """
        centers = _as_points("centers", centers)
        if not np.isfinite(half_size) or half_size <= 0:
            raise InputError(f"half_size = {half_size!r} m: the view box half side (d_safe) must be > 0")
        if backend == "fcl":
            return self._boxes_collide_fcl(centers, float(half_size))
        if backend != "grid":
            raise InputError(f"backend = {backend!r}: use 'grid' or 'fcl'")
        out = np.zeros(len(centers), dtype=bool)
        for s in range(0, len(centers), _CHUNK):
            c = centers[s:s + _CHUNK]
            top = self._max_top_over_boxes(c[:, :2] - half_size, c[:, :2] + half_size)
            out[s:s + _CHUNK] = (top > c[:, 2] - half_size) & (c[:, 2] + half_size > self.shell.base_z)
        return out

    def _max_top_over_boxes(self, lo_xy, hi_xy) -> np.ndarray:
        """Highest occupied-cell top (-inf if none) over the cells overlapping each rectangle (N, 2)x2."""
        m, n = self.shell.shape
        d = self.shell.cell_size
        i0 = np.floor((lo_xy - self.shell.origin_xy) / d).astype(np.int64)
        i1 = np.ceil((hi_xy - self.shell.origin_xy) / d).astype(np.int64) - 1
        i0 = np.maximum(i0, 0)
        i1 = np.minimum(i1, [m - 1, n - 1])
        valid = np.all(i1 >= i0, axis=1)
        wx = int(max((i1[:, 0] - i0[:, 0]).max(initial=0), 0)) + 1
        wy = int(max((i1[:, 1] - i0[:, 1]).max(initial=0), 0)) + 1
        # Gather a fixed window per rectangle; offsets past a rectangle's last cell repeat that cell.
        ii = np.minimum(i0[:, 0, None] + np.arange(wx), i1[:, 0, None]).clip(0, m - 1)
        jj = np.minimum(i0[:, 1, None] + np.arange(wy), i1[:, 1, None]).clip(0, n - 1)
        window = self._top[ii[:, :, None], jj[:, None, :]]
        return np.where(valid, window.max(axis=(1, 2)), -np.inf)

    def _boxes_collide_fcl(self, centers, half_size) -> np.ndarray:
        box = fcl.CollisionObject(fcl.Box(2 * half_size, 2 * half_size, 2 * half_size), fcl.Transform())
        request = fcl.CollisionRequest(num_max_contacts=1)
        out = np.zeros(len(centers), dtype=bool)
        for k, c in enumerate(centers):
            box.setTransform(fcl.Transform(c))
            data = fcl.CollisionData(request=request)
            self.manager.collide(box, data, fcl.defaultCollisionCallback)
            out[k] = data.result.is_collision
        return out

    def point_inside(self, points) -> np.ndarray:
        """(N,) bool: points (N, 3) inside (or on) a shell box."""
        points = _as_points("points", points)
        m, n = self.shell.shape
        ij = self._cell_index(points[:, :2])
        inside_grid = (ij[:, 0] >= 0) & (ij[:, 0] < m) & (ij[:, 1] >= 0) & (ij[:, 1] < n)
        top = np.full(len(points), -np.inf)
        top[inside_grid] = self._top[ij[inside_grid, 0], ij[inside_grid, 1]]
        return (points[:, 2] <= top) & (points[:, 2] >= self.shell.base_z)

    def _blocking_grid(self, clearance: float) -> tuple[np.ndarray, np.ndarray]:
        """(grid (m+2p, n+2p), origin (2,)): top of the shell grown by `clearance`, for segment tests.

        Horizontal growth: each cell takes the max over the cells whose footprint lies within
        `clearance` of its own (a disc footprint in cell units, scipy maximum_filter); vertical growth:
        + clearance. This contains the true clearance-neighbourhood of the boxes (conservative by at
        most one cell). Empty cells are treated as ground at base_z: nothing may pass below the
        proxy's lowest point.
        """
        key = float(clearance)
        if key in self._blocking_cache:
            return self._blocking_cache[key]
        d = self.shell.cell_size
        p = int(np.ceil(clearance / d))
        top = grow_dsm(self.shell.elevation, dsm_footprint(clearance, d, reach_cells=p), pad_cells=p)
        grown = (top + clearance, self.shell.origin_xy - p * d)
        self._blocking_cache[key] = grown
        return grown

    def segments_blocked(self, a, b, clearance: float = 0.0) -> np.ndarray:
        """(N,) bool: does segment a[k] -> b[k] ((N, 3) each, m) come within `clearance` m of the shell?

        Exact walk over the grid cells each segment crosses (all segments at once): the segment is split
        at every grid line, and a piece is blocked when its lowest point is below the (clearance-grown,
        see `_blocking_grid`) top of its cell. With clearance 0 this is exactly "the segment enters a
        shell box"; space below base_z counts as blocked.
        """
        a = _as_points("a", a)
        b = _as_points("b", b)
        if a.shape != b.shape:
            raise InputError(f"a and b must have the same shape, got {a.shape} and {b.shape}")
        if not np.isfinite(clearance) or clearance < 0:
            raise InputError(f"clearance = {clearance!r} m: must be >= 0")
        grid, origin = self._blocking_grid(float(clearance))
        out = np.zeros(len(a), dtype=bool)
        for s in range(0, len(a), _CHUNK):
            out[s:s + _CHUNK] = _segments_vs_grid(a[s:s + _CHUNK], b[s:s + _CHUNK], grid, origin,
                                                  self.shell.cell_size, self.shell.base_z)
        return out

    def clearance(self, points, window_m: float = 10.0) -> np.ndarray:
        """(N,) distance (m) from points (N, 3) to the union of shell boxes; 0 inside a box.

        Exact: the distance to every box within `window_m` of the point's cell is computed on the grid
        (vectorised); a point with no box that close gets its distance from fcl's distance query.
        """
        points = _as_points("points", points)
        out, far = self._window_clearance(points, window_m)
        if np.any(far):
            out[far] = self._distance_fcl(points[far])
        return out

    def min_clearance(self, points, window_m: float = 10.0) -> tuple[float, int]:
        """(smallest `clearance` of points (N >= 1, 3), m; index of that point). Exact, like `clearance`,
        but fcl's per-point query runs only when no point has a box within `window_m` (a far point
        cannot be the nearest then): a route's thousands of leg samples above the roofs cost nothing."""
        points = _as_points("points", points)
        if len(points) == 0:
            raise InputError("min_clearance: no points")
        out, far = self._window_clearance(points, window_m)
        if far.all():
            out = self._distance_fcl(points)
        else:
            out[far] = np.inf
        k = int(np.argmin(out))
        return float(out[k]), k

    def _window_clearance(self, points, window_m: float) -> tuple[np.ndarray, np.ndarray]:
        """(distance (N,) to the nearest box within window_m of each point's cell, m; far (N,) bool: no box
        that close, the distance there is only a lower bound)."""
        d = self.shell.cell_size
        r = max(int(np.ceil(window_m / d)), 1)
        m, n = self.shell.shape
        off = np.arange(-r, r + 1)
        out = np.empty(len(points))
        for s in range(0, len(points), _CHUNK // 4):
            p = points[s:s + _CHUNK // 4]
            ij = self._cell_index(p[:, :2])
            ii = ij[:, 0, None] + off
            jj = ij[:, 1, None] + off
            x0 = self.shell.origin_xy[0] + ii * d
            y0 = self.shell.origin_xy[1] + jj * d
            dx = np.maximum(np.maximum(x0 - p[:, :1], p[:, :1] - (x0 + d)), 0.0)
            dy = np.maximum(np.maximum(y0 - p[:, 1:2], p[:, 1:2] - (y0 + d)), 0.0)
            inside = (ii[:, :, None] >= 0) & (ii[:, :, None] < m) & (jj[:, None, :] >= 0) & (jj[:, None, :] < n)
            top = np.where(inside, self._top[ii.clip(0, m - 1)[:, :, None], jj.clip(0, n - 1)[:, None, :]],
                           -np.inf)
            z = p[:, 2, None, None]
            dz = np.maximum(np.maximum(self.shell.base_z - z, z - top), 0.0)
            dist = np.sqrt(dx[:, :, None] ** 2 + dy[:, None, :] ** 2 + dz ** 2).min(axis=(1, 2))
            out[s:s + len(p)] = dist
        return out, out > r * d

    def _distance_fcl(self, points) -> np.ndarray:
        if self.n_boxes == 0:
            return np.full(len(points), np.inf)
        probe = fcl.CollisionObject(fcl.Sphere(1e-9), fcl.Transform())
        out = np.empty(len(points))
        for k, p in enumerate(points):
            probe.setTransform(fcl.Transform(p))
            data = fcl.DistanceData()
            self.manager.distance(probe, data, fcl.defaultDistanceCallback)
            out[k] = max(data.result.min_distance, 0.0)
        return out


@numba.njit(cache=True)
def _piece_blocked(ax, ay, az, bx, by, bz, t0, t1, grid, ox, oy, d, base_z) -> bool:
    """Is the piece t0..t1 of segment a -> b (inside one grid cell) below the top of its cell or base_z?"""
    tm = (t0 + t1) / 2
    i = math.floor((ax + tm * (bx - ax) - ox) / d)
    j = math.floor((ay + tm * (by - ay) - oy) / d)
    zmin = min(az + t0 * (bz - az), az + t1 * (bz - az))
    if zmin < base_z:
        return True
    return 0 <= i < grid.shape[0] and 0 <= j < grid.shape[1] and zmin < grid[i, j]


@numba.njit(cache=True)
def _line_t(k, f, u0, u1):
    """Parameter t of the k-th grid line a segment from u0 to u1 (grid units, f = floor(u0)) crosses."""
    line = f + 1 + k if u1 > u0 else f - k
    return (line - u0) / (u1 - u0)


@numba.njit(cache=True)
def _segments_vs_grid(a, b, grid, origin, d, base_z) -> np.ndarray:
    """Exact segment-vs-height-grid test (see `ShellCollider.segments_blocked`): each segment is walked
    cell by cell, split at the grid lines it crosses in x and in y (two increasing sequences of t merged),
    and stops at its first blocked piece."""
    out = np.zeros(a.shape[0], dtype=np.bool_)
    ox, oy = origin[0], origin[1]
    for s in range(a.shape[0]):
        ax, ay, az, bx, by, bz = a[s, 0], a[s, 1], a[s, 2], b[s, 0], b[s, 1], b[s, 2]
        ux0, uy0, ux1, uy1 = (ax - ox) / d, (ay - oy) / d, (bx - ox) / d, (by - oy) / d
        fx, fy = math.floor(ux0), math.floor(uy0)
        nx, ny = abs(math.floor(ux1) - fx), abs(math.floor(uy1) - fy)
        kx = ky = 0
        prev = 0.0
        last = False
        while not last:
            if kx < nx and (ky >= ny or _line_t(kx, fx, ux0, ux1) <= _line_t(ky, fy, uy0, uy1)):
                t = _line_t(kx, fx, ux0, ux1)
                kx += 1
            elif ky < ny:
                t = _line_t(ky, fy, uy0, uy1)
                ky += 1
            else:
                t, last = 1.0, True
            if _piece_blocked(ax, ay, az, bx, by, bz, prev, t, grid, ox, oy, d, base_z):
                out[s] = True
                break
            prev = t
    return out


#: Safety statuses and reasons written by `adjust_viewpoints`.
SAFETY_STATUSES = ("unchanged", "moved", "dropped")
REASON_BOX = "box collides"
REASON_SIGHT = "line of sight blocked"


def sight_margin_m(cell_size: float) -> float:
    """Length (m) of the sight line next to its sample that is not tested against the shell.

    A sample lies on the mesh surface, and the DSM cell holding a facade sample is raised to the
    roof top over its whole footprint, which reaches up to one cell diagonal (sqrt(2) d) out from the
    facade. Stopping the sight line 2 sqrt(2) d short of the sample clears that cell for every view
    within 60 deg of the facade normal (cos 60 deg = 1/2).
    """
    return 2.0 * np.sqrt(2.0) * cell_size


def sight_lines_blocked(collider: ShellCollider, positions, samples) -> np.ndarray:
    """(N,) bool: is the line of sight from positions (N, 3) to samples (N, 3) (m) crossed by the shell?

    The last `sight_margin_m(cell_size)` metres next to the sample are not tested (see there); a view
    closer to its sample than twice that margin is tested over its first half.
    """
    positions = _as_points("positions", positions)
    samples = _as_points("samples", samples)
    ray = positions - samples
    length = np.linalg.norm(ray, axis=1)
    margin = np.minimum(sight_margin_m(collider.shell.cell_size), length / 2)
    end = samples + ray * (margin / np.where(length > 0, length, 1.0))[:, None]
    return collider.segments_blocked(positions, end)


def _rotate_up(offset, angle_deg):
    """Rotate view offsets (N, 3) (view - sample) upward by angle_deg (N,) in their vertical plane.

    The elevation angle is capped at 90 deg (straight above the sample); offsets with no horizontal
    component stay as they are.
    """
    length = np.linalg.norm(offset, axis=1)
    horizontal = np.hypot(offset[:, 0], offset[:, 1])
    elev = np.arctan2(offset[:, 2], horizontal)
    new_elev = np.minimum(elev + np.radians(angle_deg), np.pi / 2)
    u = offset[:, :2] / np.where(horizontal > 0, horizontal, 1.0)[:, None]
    out = np.column_stack([u * (length * np.cos(new_elev))[:, None], length * np.sin(new_elev)])
    return np.where((horizontal > 0)[:, None], out, offset)


def adjust_viewpoints(views: pd.DataFrame, collider: ShellCollider, params: SafetyParams = SafetyParams()
                      ) -> pd.DataFrame:
    """Obstacle-avoidance adjustment of viewpoints against the DSM safety shell (§3.5.1).

    views: internal viewpoint table (x, y, z, pitch_deg, yaw_deg, target_x/y/z, ... LOCAL metres).
    A view is unsafe when its cube of side 2 d_safe hits the shell or its line of sight to its sample
    is blocked (`sight_lines_blocked`). An unsafe view is rotated about its sample in the vertical
    plane containing its view direction, upwards (towards straight above the sample), in
    rotation_step_deg steps; the first step at which both tests pass gives its new pose ("moved"),
    else the same sweep (from 0 deg) is tried at each of params.closer_distance_factors x the distance,
    and past all of them the view is "dropped" (its row keeps the original pose). All views still unsafe
    at step k are evaluated together. Moved views aim at the sample (pitch/yaw recomputed by
    camera.pitch_yaw_from_direction) and keep their distance unless a closer sweep found them.

    Returns a copy with all rows and the added columns safety_status ("unchanged" | "moved" |
    "dropped"), rotation_deg (0 unchanged, the rotation for moved, NaN dropped), safety_reason
    ("", "box collides", "line of sight blocked", or "no free pose within <max> deg" for dropped),
    distance_factor (final / planned photography distance: 1, or one of closer_distance_factors when
    the sweep only found a free pose closer in) and clearance_m (distance of the final pose to the
    shell, m).
    """
    required = ["x", "y", "z", "pitch_deg", "yaw_deg", "target_x", "target_y", "target_z"]
    missing = [c for c in required if c not in views.columns]
    if missing:
        raise InputError(f"views: missing columns {missing}; expected the internal viewpoint table")
    out = views.copy()
    pos = out[["x", "y", "z"]].to_numpy(dtype=np.float64)
    sample = out[["target_x", "target_y", "target_z"]].to_numpy(dtype=np.float64)
    half = params.d_safe
    box_hit = collider.boxes_collide(pos, half) if len(out) else np.zeros(0, bool)
    sight_hit = sight_lines_blocked(collider, pos, sample) if len(out) else np.zeros(0, bool)
    unsafe = box_hit | sight_hit
    reason = np.where(box_hit, REASON_BOX, np.where(sight_hit, REASON_SIGHT, "")).astype(object)
    rotation = np.where(unsafe, np.nan, 0.0)
    distance_factor = np.ones(len(out))
    new_pos = pos.copy()
    pending = np.flatnonzero(unsafe)
    offset = pos - sample
    # Rotation stops at straight above the sample, so the applied angle may be less than k steps.
    headroom = 90.0 - np.degrees(np.arctan2(offset[:, 2], np.hypot(offset[:, 0], offset[:, 1])))
    n_steps = int(np.floor(params.max_rotation_deg / params.rotation_step_deg + 1e-9))
    # The paper's sweep at the planned distance first; then (beyond the paper) the same sweep closer in,
    # for walls whose view space is narrower than the distance (courtyards, narrow streets).
    for factor in (1.0, *params.closer_distance_factors):
        if pending.size == 0:
            break
        if factor * np.linalg.norm(offset[pending], axis=1).max(initial=0.0) <= half:
            continue
        for k in range(0 if factor < 1.0 else 1, n_steps + 1):
            if pending.size == 0:
                break
            angle = k * params.rotation_step_deg
            cand = sample[pending] + factor * _rotate_up(offset[pending], np.full(pending.size, angle))
            free = ~collider.boxes_collide(cand, half)
            free[free] = ~sight_lines_blocked(collider, cand[free], sample[pending[free]])
            done = pending[free]
            new_pos[done] = cand[free]
            rotation[done] = np.minimum(angle, headroom[done])
            distance_factor[done] = factor
            pending = pending[~free]
    status = np.where(~unsafe, "unchanged", "moved").astype(object)
    status[pending] = "dropped"
    reason[pending] = f"no free pose within {params.max_rotation_deg:g} deg"
    moved = status == "moved"
    if np.any(moved):
        pitch, yaw = pitch_yaw_from_direction(sample[moved] - new_pos[moved],
                                              out["yaw_deg"].to_numpy(dtype=np.float64)[moved])
        out.loc[moved, ["x", "y", "z"]] = new_pos[moved]
        out.loc[moved, "pitch_deg"] = pitch
        out.loc[moved, "yaw_deg"] = yaw
    out["safety_status"] = pd.Series(status, index=out.index, dtype=object).astype(str)
    out["rotation_deg"] = rotation
    out["distance_factor"] = distance_factor
    out["safety_reason"] = pd.Series(reason, index=out.index, dtype=object).astype(str)
    out["clearance_m"] = collider.clearance(out[["x", "y", "z"]].to_numpy(dtype=np.float64)) if len(out) \
        else np.zeros(0)
    return out
