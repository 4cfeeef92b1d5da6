"""Deterministic synthetic proxy meshes that look like a photogrammetric mesh of a 70 m nadir flight.

A scene is one draped 2.5D triangle surface in the LOCAL frame (x east, y north, z up, metres), centred
on (0, 0): gentle terrain; buildings (box, L, U, gable, hipped, tower) with vertical facades stitched
to the ground and flat / gabled / hipped roofs; tree canopies as noisy blobs draped down to the ground
(no overhang); flat water bodies slightly below the ground; roads (grey strips on the ground) and cars
(small boxes, labelled ground since SUM's vehicle folds into ground). Edges are ~0.5-1.5 x `edge_m`,
vertices carry Gaussian noise of `noise_m`, faces carry colour noise of `color_noise`, and every face a
ground-truth SUM label. Every random draw comes from one `numpy.random.Generator(seed)`, so a seed gives
identical arrays on every run.

Construction: a jittered ground grid plus the sampled outline of every footprint is Delaunay-triangulated;
grid points closer than 0.6 sample spacings to an outline are removed first, so each outline segment is a
Gabriel edge and therefore an edge of the triangulation (the ground is stitched to the wall bottoms without
a constrained triangulator). Roofs are triangulated the same way with their ridge and hip lines as
sampled creases, so every roof triangle lies on one roof plane.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import mapbox_earcut
import numpy as np
import shapely
import trimesh
from scipy.spatial import Delaunay
from shapely.geometry import LineString, Point, Polygon, box

from semplan_ops.core.labels import BUILDING, GROUND, VEGETATION, WATER
from semplan_ops.core.mesh_io import write_labelled_ply, write_site_toml
from semplan_ops.core.params import SynthParams

#: Building kinds understood by `building_scene` and placed by `generate_site`.
BUILDING_KINDS: tuple[str, ...] = ("box", "L", "U", "gable", "hipped", "tower")

#: Roof type of each kind.
ROOF_OF_KIND: dict[str, str] = {
    "box": "flat", "L": "flat", "U": "flat", "gable": "gable", "hipped": "hipped", "tower": "flat",
}

# Grid points closer than this many sample spacings to an outline or crease are removed, which makes
# every outline segment (length <= spacing) a Gabriel edge of the Delaunay triangulation.
_CLEAR = 0.6
# Grid jitter as a fraction of the spacing: irregular like a photogrammetric mesh, and no co-circular points.
_JITTER = 0.2
# A ground vertex raised more than this by a canopy makes its faces vegetation, m.
_CANOPY_LABEL_M = 0.5

# Direction towards the sun (azimuth 135 deg, elevation 50 deg): baked shading as in photo textures.
_SUN = np.array([0.4545, -0.4545, 0.7660])
_ROOF_COLORS = np.array([
    [0.60, 0.26, 0.20],  # red tile
    [0.46, 0.32, 0.24],  # brown tile
    [0.52, 0.52, 0.53],  # grey concrete
    [0.22, 0.22, 0.25],  # dark bitumen / slate
    [0.70, 0.70, 0.68],  # light membrane
])
_PITCHED_ROOFS = (0, 1, 2, 3)  # tiles, sheet metal, slate
_FLAT_ROOFS = (2, 3, 4)  # concrete, bitumen, membrane
_FACADE_COLORS = np.array([  # lighter than the roofs
    [0.82, 0.78, 0.70], [0.76, 0.74, 0.72], [0.86, 0.82, 0.74], [0.74, 0.66, 0.58], [0.80, 0.80, 0.82],
])
_SOIL = np.array([0.50, 0.43, 0.33])
_GREY_GREEN = np.array([0.45, 0.47, 0.38])
_GRASS = np.array([0.34, 0.47, 0.22])
_ASPHALT = np.array([0.40, 0.40, 0.42])
_WATER = np.array([0.25, 0.34, 0.40])
_TREE = np.array([0.20, 0.33, 0.14])
_CAR_COLORS = np.array([
    [0.85, 0.85, 0.86], [0.10, 0.10, 0.11], [0.55, 0.56, 0.58], [0.60, 0.10, 0.10], [0.15, 0.22, 0.45],
])

# Face parts, used for colouring only.
_P_GROUND, _P_WATER, _P_TREE, _P_WALL, _P_ROOF, _P_CAR = range(6)


@dataclass(frozen=True)
class BuildingTruth:
    """Ground truth of one synthetic building (LOCAL frame, metres).

    kind: one of BUILDING_KINDS; footprint: shapely Polygon (x, y); base_z: lowest terrain height on the
    outline; eave_height / ridge_height: heights ABOVE base_z of the eaves and of the roof top (equal for
    flat roofs); roof: "flat" | "gable" | "hipped"; surface: watertight noise-free trimesh (walls from
    base_z, roof, bottom cap)."""

    kind: str
    footprint: Polygon
    base_z: float
    eave_height: float
    ridge_height: float
    roof: str
    surface: trimesh.Trimesh

    @property
    def eave_z(self) -> float:
        """Absolute eave height, m."""
        return self.base_z + self.eave_height

    @property
    def ridge_z(self) -> float:
        """Absolute height of the roof top, m."""
        return self.base_z + self.ridge_height


@dataclass
class SyntheticSite:
    """A generated scene. vertices (V,3) float64 LOCAL metres; faces (F,3) int64 (CCW seen from outside);
    face_colors (F,3) float32 RGB in [0, 1]; labels (F,) int8 SUM codes (1 ground, 2 vegetation,
    3 building, 4 water); buildings: one BuildingTruth per building; face_building (F,) int64 index into
    `buildings` (-1 elsewhere); face_facet (F,) int64 id of the true planar facet (wall side or roof
    plane of a building or car) a face lies on, -1 for terrain, canopy and water; bounds (4,)
    xmin, ymin, xmax, ymax of the site, m; water_bodies / road_strips: true outlines (shapely Polygons)."""

    vertices: np.ndarray
    faces: np.ndarray
    face_colors: np.ndarray
    labels: np.ndarray
    buildings: list[BuildingTruth]
    face_building: np.ndarray
    face_facet: np.ndarray
    bounds: np.ndarray
    water_bodies: list[Polygon] = field(default_factory=list)
    road_strips: list[Polygon] = field(default_factory=list)
    seed: int = 0
    params: SynthParams = field(default_factory=SynthParams)


@dataclass(frozen=True)
class _Extrusion:
    """A footprint extruded to a roof (a building or a car), defined in its own frame: u along the long
    side, v across, origin at the footprint's bounding-box centre, rotated by `angle` (rad) about z."""

    kind: str
    roof: str
    center: tuple[float, float]
    angle: float
    local: np.ndarray  # (k, 2) CCW outline, not closed
    length: float
    width: float
    eave_h: float
    ridge_h: float
    label: int

    def to_world(self, uv: np.ndarray) -> np.ndarray:
        c, s = math.cos(self.angle), math.sin(self.angle)
        return np.column_stack([c * uv[:, 0] - s * uv[:, 1], s * uv[:, 0] + c * uv[:, 1]]) + self.center

    @property
    def footprint(self) -> Polygon:
        return Polygon(self.to_world(self.local))

    def roof_offset(self, uv: np.ndarray) -> np.ndarray:
        """Roof height above the eaves (N,) at local points (N,2): the lower envelope of the roof planes."""
        if self.roof == "flat":
            return np.zeros(len(uv))
        return self._roof_distances(uv).min(axis=1) * self._pitch()

    def roof_facet(self, uv: np.ndarray) -> np.ndarray:
        """Index (N,) of the roof plane that carries each local point (N,2)."""
        if self.roof == "flat":
            return np.zeros(len(uv), dtype=np.int64)
        return self._roof_distances(uv).argmin(axis=1).astype(np.int64)

    def _pitch(self) -> float:
        return (self.ridge_h - self.eave_h) / (self.width / 2.0)

    def _roof_distances(self, uv: np.ndarray) -> np.ndarray:
        hw, hl = self.width / 2.0, self.length / 2.0
        d = [hw - uv[:, 1], hw + uv[:, 1]]
        if self.roof == "hipped":
            d += [hl - uv[:, 0], hl + uv[:, 0]]
        return np.column_stack(d)

    def creases(self) -> list[np.ndarray]:
        """Ridge and hip lines, each (2,2) local endpoints."""
        hl, hw = self.length / 2.0, self.width / 2.0
        if self.roof == "gable":
            return [np.array([[-hl, 0.0], [hl, 0.0]])]
        if self.roof == "hipped":
            r = hl - hw
            lines = [np.array([[-r, 0.0], [r, 0.0]])]
            for su in (-1.0, 1.0):
                for sv in (-1.0, 1.0):
                    lines.append(np.array([[su * hl, sv * hw], [su * r, 0.0]]))
            return lines
        return []


# --------------------------------------------------------------------------------------------------
# Footprints and layout


def _footprint_ring(kind: str, rng: np.random.Generator, scale: float = 1.0):
    """Local CCW outline (k,2), length, width, eave and ridge heights (m) of a building of `kind`;
    `scale` shrinks the plan dimensions (not the heights) when a small site has no room."""
    if kind == "tower":
        length, width = rng.uniform(14, 20), rng.uniform(12, 16)
        eave = rng.uniform(32, 42)
    elif kind in ("box", "gable", "hipped"):
        length, width = rng.uniform(14, 26), rng.uniform(9, 13)
        eave = rng.uniform(5, 9) if kind != "box" else rng.uniform(7, 14)
    else:
        length, width = rng.uniform(24, 34), rng.uniform(18, 24)
        eave = rng.uniform(8, 15)
    length, width = length * scale, width * scale
    hl, hw = length / 2, width / 2
    if kind == "L":
        a, b = rng.uniform(9, 11) * scale, rng.uniform(9, 11) * scale
        ring = [(-hl, -hw), (hl, -hw), (hl, -hw + b), (-hl + a, -hw + b), (-hl + a, hw), (-hl, hw)]
    elif kind == "U":
        a, b = rng.uniform(8, 10) * scale, rng.uniform(8, 10) * scale
        ring = [(-hl, -hw), (hl, -hw), (hl, hw), (hl - a, hw), (hl - a, -hw + b), (-hl + a, -hw + b),
                (-hl + a, hw), (-hl, hw)]
    else:
        ring = [(-hl, -hw), (hl, -hw), (hl, hw), (-hl, hw)]
    ridge = eave + (rng.uniform(3.0, 5.0) if kind in ("gable", "hipped") else 0.0)
    return np.array(ring, dtype=np.float64), length, width, eave, ridge


def _make_building(kind: str, rng: np.random.Generator, center, angle, scale: float = 1.0) -> _Extrusion:
    ring, length, width, eave, ridge = _footprint_ring(kind, rng, scale)
    return _Extrusion(kind, ROOF_OF_KIND[kind], (float(center[0]), float(center[1])), float(angle), ring,
                      length, width, eave, ridge, BUILDING)


def _site_kinds(params: SynthParams) -> list[str]:
    order = ["L", "U", "gable", "hipped", "box"]
    kinds = (["tower"] if params.include_tower and params.n_buildings > 0 else [])
    while len(kinds) < params.n_buildings:
        kinds.append(order[(len(kinds) - (1 if params.include_tower else 0)) % len(order)])
    # Large footprints first: rejection sampling then still finds room for the small ones.
    rank = {"U": 0, "L": 1, "tower": 2, "box": 3, "gable": 4, "hipped": 5}
    return sorted(kinds, key=rank.__getitem__)


def _place_buildings(rng, params: SynthParams, half: float) -> list[_Extrusion]:
    """Rejection-sample building poses keeping `building_gap_m` to each other and to the site border.
    When a building finds no room, the whole layout restarts with plans 15 % smaller (down to 38 %),
    so small sites still get every building."""
    inner = box(-half, -half, half, half).buffer(-params.building_gap_m)
    kinds = _site_kinds(params)
    for scale in 0.85 ** np.arange(7):
        placed: list[_Extrusion] = []
        for kind in kinds:
            for _ in range(200):
                angle = rng.uniform(0.0, math.pi)
                b = _make_building(kind, rng, rng.uniform(-half, half, 2), angle, float(scale))
                fp = b.footprint
                if inner.contains(fp) and all(fp.distance(o.footprint) >= params.building_gap_m for o in placed):
                    placed.append(b)
                    break
            else:
                break
        if len(placed) == len(kinds):
            return placed
    raise ValueError(
        f"synthetic site: could not place {len(kinds)} buildings ({', '.join(kinds)}) with "
        f"{params.building_gap_m} m gaps on a {params.size_m} m site, even at 38 % of their size; lower [synth] "
        "n_buildings or building_gap_m, or raise size_m")


def _blob(rng, center, radius, n=48) -> Polygon:
    """A smooth random star-shaped blob (radius varies by up to ~30 %)."""
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    r = radius * (1 + 0.18 * np.cos(t - rng.uniform(0, 6.3)) + 0.10 * np.cos(2 * t - rng.uniform(0, 6.3))
                  + 0.05 * np.cos(3 * t - rng.uniform(0, 6.3)))
    return Polygon(np.column_stack([center[0] + r * np.cos(t), center[1] + r * np.sin(t)]))


def _place_water(rng, params, half, buildings) -> list[Polygon]:
    site_inner = box(-half, -half, half, half).buffer(-5.0)
    fps = [b.footprint for b in buildings]
    waters: list[Polygon] = []
    for _ in range(params.n_water):
        for _ in range(300):
            w = _blob(rng, rng.uniform(-half, half, 2), rng.uniform(9, 16))
            if site_inner.contains(w) and all(w.distance(f) > 6.0 for f in fps) and \
                    all(w.distance(o) > 4.0 for o in waters):
                waters.append(w)
                break
    return waters


def _place_roads(rng, params, half, buildings, waters) -> list[tuple[LineString, float]]:
    """Straight roads across the site, clear of buildings (2 m) and water (2 m): (centre line, width)."""
    site = box(-half, -half, half, half)
    obstacles = [b.footprint for b in buildings] + waters
    roads = []
    for _ in range(params.n_roads):
        for _ in range(300):
            p = rng.uniform(-half, half, 2)
            a = rng.uniform(0, math.pi)
            d = np.array([math.cos(a), math.sin(a)]) * 3 * half
            line = LineString([p - d, p + d]).intersection(site)
            width = rng.uniform(6.0, 7.5)
            if line.is_empty or line.length < half:
                continue
            strip = line.buffer(width / 2, cap_style="flat")
            if all(strip.distance(o) > 2.0 for o in obstacles):
                roads.append((line, width))
                break
    return roads


def _place_cars(rng, params, roads, buildings) -> list[_Extrusion]:
    """Cars on the roads, aligned with them, 1 m apart."""
    cars: list[_Extrusion] = []
    if not roads:
        return cars
    fps = [b.footprint for b in buildings]
    for _ in range(params.n_cars):
        for _ in range(100):
            line, width = roads[rng.integers(len(roads))]
            (x0, y0), (x1, y1) = line.coords[0], line.coords[-1]
            heading = math.atan2(y1 - y0, x1 - x0)
            p = np.array(line.interpolate(rng.uniform(0.05, 0.95), normalized=True).coords[0])
            p += np.array([-math.sin(heading), math.cos(heading)]) * rng.choice([-1, 1]) * width / 4
            length, w = rng.uniform(4.0, 4.8), rng.uniform(1.7, 1.9)
            h = rng.uniform(1.4, 1.6)
            ring = np.array([(-length / 2, -w / 2), (length / 2, -w / 2), (length / 2, w / 2), (-length / 2, w / 2)])
            car = _Extrusion("car", "flat", (float(p[0]), float(p[1])), heading, ring, length, w, h, h, GROUND)
            fp = car.footprint
            road = line.buffer(width / 2, cap_style="flat")
            if road.contains(fp) and all(fp.distance(o.footprint) > 1.0 for o in cars) and \
                    all(fp.distance(f) > 3.0 for f in fps):
                cars.append(car)
                break
    return cars


@dataclass(frozen=True)
class _Tree:
    center: tuple[float, float]
    radius: float
    height: float
    phases: tuple[float, float, float]
    tint: tuple[float, float, float]


def _place_trees(rng, params, half, buildings, waters, roads, cars) -> list[_Tree]:
    """Trees in clusters and a few singles; crowns keep 3 m from buildings, 2 m from water, 1 m from roads."""
    fps = [b.footprint for b in buildings]
    others = waters + [line.buffer(w / 2, cap_style="flat") for line, w in roads] + [c.footprint for c in cars]
    clear = [2.0] * len(waters) + [1.0] * (len(roads) + len(cars))
    site_inner = box(-half, -half, half, half).buffer(-2.0)
    n_clusters = max(1, params.n_trees // 8)
    clusters = rng.uniform(-half * 0.8, half * 0.8, (n_clusters, 2))
    trees: list[_Tree] = []
    for i in range(params.n_trees):
        for _ in range(60):
            single = rng.uniform() < 0.25
            c = rng.uniform(-half, half, 2) if single else clusters[i % n_clusters] + rng.normal(0, 9.0, 2)
            radius, height = rng.uniform(2.5, 6.0), rng.uniform(6.0, 16.0)
            crown = Point(c).buffer(radius * 1.35)
            if site_inner.contains(crown) and all(crown.distance(f) > 3.0 for f in fps) and \
                    all(crown.distance(o) > m for o, m in zip(others, clear)):
                tint = tuple(_TREE + rng.normal(0, 0.035, 3))
                trees.append(_Tree((float(c[0]), float(c[1])), radius, height,
                                   tuple(rng.uniform(0, 2 * np.pi, 3)), tint))
                break
    return trees


class _Terrain:
    """Gentle terrain: a tilt plus three long waves, total range about `amplitude` metres."""

    def __init__(self, rng, amplitude: float, half: float):
        self.amplitude, self.half = amplitude, half
        self.tilt = rng.normal(0, 1, 2)
        self.tilt *= 0.35 / max(np.linalg.norm(self.tilt), 1e-9)
        self.k = rng.uniform(2 * np.pi / 250, 2 * np.pi / 80, (3, 1)) * \
            np.stack([np.cos(a := rng.uniform(0, np.pi, 3)), np.sin(a)], axis=1)
        self.phase = rng.uniform(0, 2 * np.pi, 3)

    def __call__(self, xy: np.ndarray) -> np.ndarray:
        waves = np.sin(xy @ self.k.T + self.phase).sum(axis=1) / 3.0
        return self.amplitude * 0.5 * (xy @ self.tilt / self.half + 0.65 * waves)


# --------------------------------------------------------------------------------------------------
# Triangulation helpers


def _sample_ring(ext: _Extrusion, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """Outline samples (m,2) local, spacing <= `spacing`, and the outline edge index (m,) of each sample's
    outgoing segment. Gable end walls get an even count so the ridge end is a sample."""
    ring = ext.local
    nxt = np.roll(ring, -1, axis=0)
    pts, edge = [], []
    for i, (a, b) in enumerate(zip(ring, nxt)):
        n = max(1, math.ceil(np.linalg.norm(b - a) / spacing - 1e-9))
        if ext.roof == "gable" and abs(abs(a[0]) - ext.length / 2) < 1e-9 and abs(a[0] - b[0]) < 1e-9:
            n += n % 2
        t = np.arange(n)[:, None] / n
        pts.append(a + t * (b - a))
        edge.append(np.full(n, i))
    return np.concatenate(pts), np.concatenate(edge)


def _sample_segment_interior(seg: np.ndarray, spacing: float, include_start=False, include_end=False):
    n = max(1, math.ceil(np.linalg.norm(seg[1] - seg[0]) / spacing - 1e-9))
    t = np.arange(0 if include_start else 1, n + 1 if include_end else n) / n
    return seg[0] + t[:, None] * (seg[1] - seg[0])


def _jittered_grid(rng, x0, y0, x1, y1, spacing, jitter_border=True) -> np.ndarray:
    nx = max(2, math.ceil((x1 - x0) / spacing - 1e-9) + 1)
    ny = max(2, math.ceil((y1 - y0) / spacing - 1e-9) + 1)
    gx, gy = np.meshgrid(np.linspace(x0, x1, nx), np.linspace(y0, y1, ny), indexing="xy")
    pts = np.column_stack([gx.ravel(), gy.ravel()])
    jit = rng.uniform(-_JITTER, _JITTER, pts.shape) * spacing
    if not jitter_border:
        # Border points move only along the border so the site stays a rectangle.
        jit[np.isclose(pts[:, 0], x0) | np.isclose(pts[:, 0], x1), 0] = 0.0
        jit[np.isclose(pts[:, 1], y0) | np.isclose(pts[:, 1], y1), 1] = 0.0
    return pts + jit


def _delaunay_ccw(pts: np.ndarray) -> np.ndarray:
    """Delaunay triangles (T,3) int64 of 2D points, counter-clockwise."""
    tri = Delaunay(pts).simplices.astype(np.int64)
    a, b, c = pts[tri[:, 0]], pts[tri[:, 1]], pts[tri[:, 2]]
    cross = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    tri[cross < 0] = tri[cross < 0][:, [0, 2, 1]]
    return tri[np.abs(cross) > 1e-12]


def _roof_triangulation(rng, ext: _Extrusion, ring_uv: np.ndarray, spacing: float):
    """Roof points (R,2) local (the outline samples first) and CCW triangles (T,3) inside the footprint."""
    crease_pts = []
    for j, seg in enumerate(ext.creases()):
        if ext.roof == "hipped" and j == 0:
            crease_pts.append(_sample_segment_interior(seg, spacing, True, True))
        else:
            crease_pts.append(_sample_segment_interior(seg, spacing))
    poly = Polygon(ext.local)
    lo, hi = ext.local.min(axis=0), ext.local.max(axis=0)
    grid = _jittered_grid(rng, lo[0], lo[1], hi[0], hi[1], spacing)
    keep = shapely.contains_xy(poly.buffer(-_CLEAR * spacing), grid[:, 0], grid[:, 1])
    if ext.creases():
        lines = shapely.MultiLineString([c for c in ext.creases()])
        keep &= shapely.distance(lines, shapely.points(grid)) > _CLEAR * spacing
    pts = np.concatenate([ring_uv] + crease_pts + [grid[keep]])
    tri = _delaunay_ccw(pts)
    cen = pts[tri].mean(axis=1)
    return pts, tri[shapely.contains_xy(poly, cen[:, 0], cen[:, 1])]


# --------------------------------------------------------------------------------------------------
# Scene assembly


class _Builder:
    """Accumulates vertex blocks and face blocks with their per-face attributes."""

    def __init__(self):
        self.vertices: list[np.ndarray] = []
        self.n_vertices = 0
        self.faces, self.label, self.part, self.building, self.facet, self.color = [], [], [], [], [], []

    def add_vertices(self, xyz: np.ndarray) -> int:
        base = self.n_vertices
        self.vertices.append(np.asarray(xyz, dtype=np.float64))
        self.n_vertices += len(xyz)
        return base

    def add_faces(self, faces, label, part, building=-1, facet=None, color=None):
        n = len(faces)
        self.faces.append(np.asarray(faces, dtype=np.int64))
        self.label.append(np.broadcast_to(np.asarray(label, dtype=np.int8), (n,)))
        self.part.append(np.broadcast_to(np.asarray(part, dtype=np.int8), (n,)))
        self.building.append(np.full(n, building, dtype=np.int64))
        self.facet.append(np.full(n, -1, dtype=np.int64) if facet is None else np.asarray(facet, dtype=np.int64))
        self.color.append(np.broadcast_to(np.asarray(color, dtype=np.float64), (n, 3)))


def _canopy(trees: list[_Tree], xy: np.ndarray, rng) -> tuple[np.ndarray, np.ndarray]:
    """Canopy height above the terrain (N,) and the index of the tallest covering tree (N,), -1 none."""
    height = np.zeros(len(xy))
    owner = np.full(len(xy), -1, dtype=np.int64)
    for i, t in enumerate(trees):
        r_max = t.radius * 1.35
        near = np.flatnonzero((np.abs(xy[:, 0] - t.center[0]) < r_max) & (np.abs(xy[:, 1] - t.center[1]) < r_max))
        d = xy[near] - t.center
        theta = np.arctan2(d[:, 1], d[:, 0])
        p = t.phases
        r_theta = t.radius * (1 + 0.15 * np.cos(theta - p[0]) + 0.10 * np.cos(2 * theta - p[1])
                              + 0.06 * np.cos(3 * theta - p[2]))
        q = np.hypot(d[:, 0], d[:, 1]) / r_theta
        # A dome on a skirt: photogrammetry sees the crown top from above and drapes its rim to the ground.
        h = np.where(q < 1.0, t.height * (0.5 + 0.5 * np.sqrt(np.clip(1 - q * q, 0, None))), 0.0)
        better = h > height[near]
        height[near[better]] = h[better]
        owner[near[better]] = i
    # Leaf clumps: crowns are lumpy at the decimetre-to-metre scale.
    lumps = rng.normal(0, 0.35, len(xy))
    height = np.where(height > 0, np.maximum(height + lumps * np.minimum(height, 1.0), 0.0), 0.0)
    return height, owner


def _assemble(rng, params: SynthParams, half: float, terrain: _Terrain, buildings: list[_Extrusion],
              cars: list[_Extrusion], waters: list[Polygon], roads, trees: list[_Tree], seed: int) -> SyntheticSite:
    s = params.edge_m
    extrusions = buildings + cars
    rings = [_sample_ring(e, s) for e in extrusions]
    ring_world = [e.to_world(uv) for e, (uv, _) in zip(extrusions, rings)]

    # Ground: jittered grid without points near footprints + footprint outlines, Delaunay.
    grid = _jittered_grid(rng, -half, -half, half, half, s, jitter_border=False)
    if extrusions:
        fp_union = shapely.union_all([e.footprint for e in extrusions])
        grid = grid[~shapely.contains_xy(fp_union.buffer(_CLEAR * s), grid[:, 0], grid[:, 1])]
    g_xy = np.concatenate([grid] + ring_world) if extrusions else grid
    ring_start = np.cumsum([len(grid)] + [len(r) for r in ring_world])[:-1]
    g_tri = _delaunay_ccw(g_xy)
    if extrusions:
        cen = g_xy[g_tri].mean(axis=1)
        g_tri = g_tri[~shapely.contains_xy(fp_union, cen[:, 0], cen[:, 1])]

    g_z = terrain(g_xy)
    canopy, owner = _canopy(trees, g_xy, rng)
    canopy[len(grid):] = 0.0  # outlines stay on the terrain (trees keep clear of footprints)
    in_water = np.zeros(len(g_xy), dtype=bool)
    for w in waters:
        inside = shapely.contains_xy(w, g_xy[:, 0], g_xy[:, 1])
        edge_pts = np.asarray(w.exterior.coords)
        level = terrain(edge_pts).min() - rng.uniform(0.3, 0.5)
        g_z[inside] = level
        canopy[inside] = 0.0
        in_water |= inside
    g_z = g_z + canopy

    bld = _Builder()
    bld.add_vertices(np.column_stack([g_xy, g_z]))
    # Ground faces: water when all three vertices are in water, vegetation when a vertex is on a crown.
    veg = (canopy[g_tri] > _CANOPY_LABEL_M).any(axis=1)
    wet = in_water[g_tri].all(axis=1)
    g_label = np.where(wet, WATER, np.where(veg, VEGETATION, GROUND))
    g_part = np.where(wet, _P_WATER, np.where(veg, _P_TREE, _P_GROUND))
    face_owner = owner[g_tri][np.arange(len(g_tri)), canopy[g_tri].argmax(axis=1)]
    tints = np.array([t.tint for t in trees] + [tuple(_TREE)], dtype=np.float64)
    bld.add_faces(g_tri, g_label, g_part, color=tints[face_owner])

    truths: list[BuildingTruth] = []
    facet_base = 0
    for k, (ext, (uv, edge), xy) in enumerate(zip(extrusions, rings, ring_world)):
        is_building = ext.label == BUILDING
        m = len(uv)
        bottom = g_z[ring_start[k]:ring_start[k] + m]
        base_z = float(bottom.min())
        top = base_z + ext.eave_h + ext.roof_offset(uv)
        n_rows = max(1, math.ceil((top.max() - bottom.min()) / s - 1e-9))
        frac = np.arange(1, n_rows)[:, None] / n_rows
        mid_z = bottom + frac * (top - bottom)
        mid_base = bld.add_vertices(np.column_stack([np.tile(xy, (n_rows - 1, 1)), mid_z.ravel()]))
        r_uv, r_tri = _roof_triangulation(rng, ext, uv, s)
        r_xyz = np.column_stack([ext.to_world(r_uv), base_z + ext.eave_h + ext.roof_offset(r_uv)])
        roof_base = bld.add_vertices(r_xyz)

        idx = np.empty((n_rows + 1, m), dtype=np.int64)
        idx[0] = ring_start[k] + np.arange(m)
        idx[1:n_rows] = mid_base + np.arange((n_rows - 1) * m).reshape(n_rows - 1, m)
        idx[n_rows] = roof_base + np.arange(m)
        a, b = idx[:-1], np.roll(idx[:-1], -1, axis=1)
        c, d = np.roll(idx[1:], -1, axis=1), idx[1:]
        walls = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
        wall_facet = facet_base + np.tile(edge, 2 * n_rows)
        n_edges = len(ext.local)
        cen = r_uv[r_tri].mean(axis=1)
        roof_facet = facet_base + n_edges + ext.roof_facet(cen)
        facet_base += n_edges + (1 if ext.roof == "flat" else 2 if ext.roof == "gable" else 4)
        b_id = len(truths) if is_building else -1
        if is_building:
            facade = _FACADE_COLORS[rng.integers(len(_FACADE_COLORS))]
            palette = _FLAT_ROOFS if ext.roof == "flat" else _PITCHED_ROOFS
            roof_col = _ROOF_COLORS[palette[rng.integers(len(palette))]] + rng.normal(0, 0.02, 3)
            bld.add_faces(walls, BUILDING, _P_WALL, b_id, wall_facet, facade)
            bld.add_faces(roof_base + r_tri, BUILDING, _P_ROOF, b_id, roof_facet, roof_col)
            truths.append(_truth(ext, xy, base_z, top, r_xyz, r_tri))
        else:
            car_col = _CAR_COLORS[rng.integers(len(_CAR_COLORS))]
            bld.add_faces(walls, ext.label, _P_CAR, -1, wall_facet, car_col)
            bld.add_faces(roof_base + r_tri, ext.label, _P_CAR, -1, roof_facet, car_col)

    vertices = np.concatenate(bld.vertices)
    faces = np.concatenate(bld.faces)
    part = np.concatenate(bld.part)
    clean_normals = trimesh.triangles.normals(vertices[faces])[0]
    noise = rng.normal(0, params.noise_m, vertices.shape)
    water_v = np.zeros(len(vertices), dtype=bool)
    water_v[:len(g_xy)] = in_water
    noise[water_v, 2] = 0.0  # water is smooth and flat
    vertices = vertices + noise

    colors = _face_colors(rng, params, vertices, faces, part, np.concatenate(bld.color), clean_normals, roads)
    return SyntheticSite(
        vertices=vertices, faces=faces, face_colors=colors, labels=np.concatenate(bld.label).astype(np.int8),
        buildings=truths, face_building=np.concatenate(bld.building), face_facet=np.concatenate(bld.facet),
        bounds=np.array([-half, -half, half, half]), water_bodies=list(waters),
        road_strips=[line.buffer(w / 2, cap_style="flat") for line, w in roads], seed=seed, params=params)


def _truth(ext: _Extrusion, ring_xy, base_z, top, r_xyz, r_tri) -> BuildingTruth:
    """Watertight noise-free surface: walls from base_z to the roof outline, the roof, a bottom cap."""
    m = len(ring_xy)
    verts = np.concatenate([np.column_stack([ring_xy, np.full(m, base_z)]), r_xyz])
    i = np.arange(m)
    j = (i + 1) % m
    walls = np.concatenate([np.column_stack([i, j, m + j]), np.column_stack([i, m + j, m + i])])
    cap = mapbox_earcut.triangulate_float64(ring_xy, np.array([m], dtype=np.uint32)).reshape(-1, 3)
    faces = np.concatenate([walls, m + r_tri, cap[:, ::-1]]).astype(np.int64)
    surface = trimesh.Trimesh(verts, faces, process=False)
    surface.fix_normals()
    return BuildingTruth(ext.kind, ext.footprint, base_z, float(ext.eave_h), float(ext.ridge_h), ext.roof,
                         surface)


def _smooth_field(rng, xy: np.ndarray, wavelength: float) -> np.ndarray:
    """A smooth random field in [0, 1] with features of about `wavelength` metres."""
    k = 2 * np.pi / wavelength * rng.uniform(0.6, 1.4, (4, 1)) * \
        np.stack([np.cos(a := rng.uniform(0, np.pi, 4)), np.sin(a)], axis=1)
    v = np.sin(xy @ k.T + rng.uniform(0, 2 * np.pi, 4)).sum(axis=1) / 4.0
    return 0.5 + 0.5 * v


def _face_colors(rng, params, vertices, faces, part, base, normals, roads):
    """Per-face RGB (F,3) float32: class colours with low-frequency texture, baked sun shading and noise."""
    cen = vertices[faces].mean(axis=1)
    xy = cen[:, :2]
    col = base.copy()
    ground = part == _P_GROUND
    soil_mix = _smooth_field(rng, xy, 60.0)[:, None]
    grass = np.clip((_smooth_field(rng, xy, 45.0) - 0.5) * 4.0, 0, 1)[:, None]
    ground_col = (_SOIL * (1 - soil_mix) + _GREY_GREEN * soil_mix) * (1 - grass) + _GRASS * grass
    col[ground] = ground_col[ground]
    if roads:
        strips = shapely.union_all([line.buffer(w / 2, cap_style="flat") for line, w in roads])
        on_road = ground & shapely.contains_xy(strips, xy[:, 0], xy[:, 1])
        col[on_road] = _ASPHALT
    water = part == _P_WATER
    col[water] = _WATER + 0.03 * (_smooth_field(rng, xy, 30.0)[water, None] - 0.5)
    tree = part == _P_TREE
    col[tree] *= 0.85 + 0.3 * _smooth_field(rng, xy, 3.0)[tree, None]
    shade = 0.65 + 0.35 * np.clip(normals @ _SUN, 0, None)
    shade /= 0.65 + 0.35 * _SUN[2]
    # color_noise is the RMS length of the per-face RGB offset: per channel sigma = color_noise / sqrt(3),
    # so planar surfaces stay mostly within the paper's 30/255 L1 colour tolerance of their mean.
    sigma = np.where(water, 0.25, np.where(tree, 1.5, 1.0))[:, None] * params.color_noise / np.sqrt(3.0)
    col = col * shade[:, None] + sigma * rng.normal(0, 1, col.shape)
    return np.clip(col, 0, 1).astype(np.float32)


# --------------------------------------------------------------------------------------------------
# Public API


def generate_site(seed: int, params: SynthParams = SynthParams()) -> SyntheticSite:
    """Generate a synthetic site of `params.size_m` x `params.size_m` metres centred on (0, 0).

    The same seed and params give identical arrays. Raises ValueError when the buildings do not fit
    with `building_gap_m` clearance. Water bodies, roads, cars and trees are placed as far as they fit.
    """
    rng = np.random.default_rng(seed)
    half = params.size_m / 2.0
    terrain = _Terrain(rng, params.terrain_amplitude_m, half)
    buildings = _place_buildings(rng, params, half)
    waters = _place_water(rng, params, half, buildings)
    roads = _place_roads(rng, params, half, buildings, waters)
    cars = _place_cars(rng, params, roads, buildings)
    trees = _place_trees(rng, params, half, buildings, waters, roads, cars)
    return _assemble(rng, params, half, terrain, buildings, cars, waters, roads, trees, seed)


def building_scene(kind: str, seed: int = 0, params: SynthParams | None = None) -> SyntheticSite:
    """One axis-aligned building of `kind` (box | L | U | gable | hipped | tower) centred on (0, 0) of a
    60 m x 60 m ground patch (terrain range 0.5 m), same noise model as `generate_site`. The building's
    long side runs along x; its true surface is `site.buildings[0].surface`."""
    if kind not in BUILDING_KINDS:
        raise ValueError(f"building_scene: unknown kind {kind!r}; choose one of {list(BUILDING_KINDS)}")
    params = params or SynthParams(size_m=60.0, n_buildings=1, n_trees=0, n_water=0, n_roads=0, n_cars=0,
                                   terrain_amplitude_m=0.5)
    rng = np.random.default_rng(seed)
    half = params.size_m / 2.0
    terrain = _Terrain(rng, params.terrain_amplitude_m, half)
    building = _make_building(kind, rng, (0.0, 0.0), 0.0)
    return _assemble(rng, params, half, terrain, [building], [], [], [], [], seed)


def write_site(site: SyntheticSite, out_dir: str | Path, name: str, origin_lat: float = 60.1699,
               origin_lon: float = 24.9384, origin_alt: float = 10.0) -> Path:
    """Write `out_dir/mesh.ply` (binary SUM-style PLY: double x, y, z; per-face colour and SUM `label`)
    and `out_dir/site.toml` ([site] name and the geo-reference of the local origin, WGS84 degrees and
    metres). Returns out_dir."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    write_labelled_ply(out / "mesh.ply", site.vertices, site.faces, site.face_colors, site.labels)
    write_site_toml(out / "site.toml", {"name": name, "origin_lat": float(origin_lat),
                                        "origin_lon": float(origin_lon), "origin_alt": float(origin_alt)},
                    comment=f"Synthetic site: semplan synth --seed {site.seed} (size {site.params.size_m} m)")
    return out


def synth_site_dir(seed: int, out_dir: str | Path, params: SynthParams = SynthParams(), name: str = "",
                   origin_lat: float = 60.1699, origin_lon: float = 24.9384, origin_alt: float = 10.0) -> Path:
    """Generate a site from `seed` and write it to `out_dir` (mesh.ply + site.toml); the site name
    defaults to the folder name. Entry point of `semplan synth --seed N --out DIR`."""
    out = Path(out_dir)
    return write_site(generate_site(seed, params), out, name or out.name, origin_lat, origin_lon, origin_alt)
