"""Mesh assembly of the synthetic generator: a `Layout` -> one draped 2.5D triangle sheet (`SyntheticSite`).

Construction: a jittered ground grid plus the sampled outline of every footprint (outer ring and yard)
is Delaunay-triangulated; grid points closer than 0.6 sample spacings to an outline are removed first,
so each outline segment is a Gabriel edge and therefore an edge of the triangulation (the ground is
stitched to the wall bottoms without a constrained triangulator). Roofs are triangulated the same way
with their ridge, hip and valley lines (and a dome's base circle) as sampled creases, so every roof
triangle lies on one roof facet. Walls are vertical strips of rows about `edge_m` high from the ground
to the roof outline. Tree crowns are height fields added to the ground and, where a crown reaches over
a building, to its roof: a wall column under a crown higher than the roof collapses into the crown (what
a nadir flight sees), so the sheet stays single-valued with vertical walls and no overhang.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import shapely
import trimesh
from scipy.spatial import Delaunay
from shapely.geometry import LineString, Polygon

from semplan_ops.core.labels import BUILDING, GROUND, VEGETATION, WATER
from semplan_ops.core.params import SynthParams
from semplan_ops.synthetic.buildings import Extrusion
from semplan_ops.synthetic.colour import (P_CAR, P_GROUND, P_ROOF, P_TREE, P_WALL, P_WATER, Palette,
                                          cast_shadows, face_colors)
from semplan_ops.synthetic.vegetation import TREE_COLOR, Tree, canopy as tree_canopy, crown_height
from semplan_ops.synthetic.water import WATER_COLORS, WaterBody

# Grid points closer than this many sample spacings to an outline or crease are removed, which makes
# every outline segment (length <= spacing) a Gabriel edge of the Delaunay triangulation.
_CLEAR = 0.6
# Grid jitter as a fraction of the spacing: irregular like a photogrammetric mesh, and no co-circular points.
_JITTER = 0.2
# A vertex raised more than this by a canopy makes its faces vegetation, m.
CANOPY_LABEL_M = 0.5


@dataclass(frozen=True)
class BuildingTruth:
    """Ground truth of one synthetic building (LOCAL frame, metres).

    kind: one of BUILDING_KINDS; footprint: shapely Polygon (x, y), with a hole for a yard; base_z: lowest
    terrain height on the outline; eave_height / ridge_height: heights ABOVE base_z of the eaves and of the
    roof top (equal for flat roofs); roof: "flat" | "gable" | "hipped" | "mono-pitch" | "dome"; surface:
    watertight noise-free trimesh (walls from base_z, roof, bottom cap)."""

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
class Layout:
    """What a site style places, before meshing (LOCAL metres). half: half the site side; terrain: a
    callable z(xy (N,2)) -> (N,); buildings / cars: Extrusions; waters: WaterBody; roads: (centre line,
    width); paved: (polygon, material) ground areas; trees; dropped: what did not fit, by name."""

    half: float
    terrain: object
    buildings: list[Extrusion]
    waters: list[WaterBody] = field(default_factory=list)
    roads: list[tuple[LineString, float]] = field(default_factory=list)
    cars: list[Extrusion] = field(default_factory=list)
    trees: list[Tree] = field(default_factory=list)
    paved: list[tuple[Polygon, str]] = field(default_factory=list)
    dropped: dict[str, int] = field(default_factory=dict)


@dataclass
class SyntheticSite:
    """A generated scene. vertices (V,3) float64 LOCAL metres; faces (F,3) int64 (CCW seen from outside);
    face_colors (F,3) float32 RGB in [0, 1]; labels (F,) int8 SUM codes (1 ground, 2 vegetation,
    3 building, 4 water); buildings: one BuildingTruth per building (its index is the building id);
    face_building (F,) int64 index into `buildings` of building-labelled faces (-1 elsewhere, also where a
    crown covers a roof); face_facet (F,) int64 id of the true facet (wall side or roof plane of a building
    or car; a dome's cap is one curved facet) a face lies on, -1 for terrain, canopy and water; bounds (4,)
    xmin, ymin, xmax, ymax of the site, m; water_bodies / road_strips: true outlines (shapely Polygons);
    waters: the WaterBody records (kind, colour) of water_bodies; trees: the Tree records; style: the
    layout's name; dropped: what the style could not fit (name -> count), e.g. {"trees": 3}."""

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
    waters: list[WaterBody] = field(default_factory=list)
    trees: list[Tree] = field(default_factory=list)
    style: str = "suburb"
    dropped: dict[str, int] = field(default_factory=dict)


# --------------------------------------------------------------------------------------------------
# Triangulation helpers


def _sample_ring(ext: Extrusion, ring: np.ndarray, spacing: float) -> np.ndarray:
    """Outline samples (m,2) local of one ring, spacing <= `spacing`, with the ring's edge index (m,) of
    each sample's outgoing segment. Gable end walls get an even count so the ridge end is a sample."""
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


def jittered_grid(rng, x0, y0, x1, y1, spacing, jitter_border=True) -> np.ndarray:
    """Grid points (N,2) over the rectangle at `spacing`, jittered by +-20 % of it."""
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


def _crease_points(ext: Extrusion, spacing: float) -> list[np.ndarray]:
    """Samples of the roof's crease lines: interior points of each line, plus the ridge ends of a hipped
    roof and the corners of a ring roof's ridge loop; every point of a dome's base circle and its apex."""
    out = []
    for j, line in enumerate(ext.creases()):
        if ext.roof == "dome":
            segs = np.stack([line[:-1], line[1:]], axis=1)
            out += [_sample_segment_interior(s, spacing, include_start=True) for s in segs] + [np.zeros((1, 2))]
        elif ext.roof == "hipped" and (j == 0 and not ext.holes or ext.holes and j < 4):
            out.append(_sample_segment_interior(line, spacing, True, not ext.holes))
        else:
            out.append(_sample_segment_interior(line, spacing))
    return out


def _roof_triangulation(rng, ext: Extrusion, ring_uv: np.ndarray, spacing: float):
    """Roof points (R,2) local (the outline samples first) and CCW triangles (T,3) inside the footprint."""
    crease_pts = _crease_points(ext, spacing)
    poly = ext.local_polygon
    lo, hi = ext.local.min(axis=0), ext.local.max(axis=0)
    grid = jittered_grid(rng, lo[0], lo[1], hi[0], hi[1], spacing)
    keep = shapely.contains_xy(poly.buffer(-_CLEAR * spacing), grid[:, 0], grid[:, 1])
    if ext.creases():
        lines = shapely.MultiLineString([c for c in ext.creases()])
        keep &= shapely.distance(lines, shapely.points(grid)) > _CLEAR * spacing
    if ext.roof == "dome":
        keep &= np.hypot(grid[:, 0], grid[:, 1]) > _CLEAR * spacing
    pts = np.concatenate([ring_uv] + crease_pts + [grid[keep]])
    tri = _delaunay_ccw(pts)
    cen = pts[tri].mean(axis=1)
    return pts, tri[shapely.contains_xy(poly, cen[:, 0], cen[:, 1])]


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
        self.building.append(np.broadcast_to(np.asarray(building, dtype=np.int64), (n,)))
        self.facet.append(np.full(n, -1, dtype=np.int64) if facet is None else np.asarray(facet, dtype=np.int64))
        self.color.append(np.broadcast_to(np.asarray(color, dtype=np.float64), (n, 3)))


def _water_level(rng, terrain, w: WaterBody) -> float:
    rim = np.asarray(w.outline.exterior.coords)
    drop = rng.uniform(0.3, 0.5) if w.drop is None else w.drop
    return float(terrain(rim).min() - drop)


def _bank(g_xy, g_z, w: WaterBody, level: float, inside: np.ndarray) -> np.ndarray:
    """Ground heights (N,) with the terrain within `w.bank` m of the water eased down to 0.4 m above it."""
    rim_z = level + 0.4
    lo = np.asarray(w.outline.bounds[:2]) - w.bank
    hi = np.asarray(w.outline.bounds[2:]) + w.bank
    near = np.flatnonzero(~inside & (g_xy >= lo).all(axis=1) & (g_xy <= hi).all(axis=1) & (g_z > rim_z))
    if not len(near):
        return g_z
    d = shapely.distance(w.outline, shapely.points(g_xy[near]))
    t = np.clip(d / w.bank, 0.0, 1.0)
    ease = t * t * (3 - 2 * t)
    out = g_z.copy()
    out[near] = rim_z + (g_z[near] - rim_z) * ease
    return out


# --------------------------------------------------------------------------------------------------
# Assembly


def assemble(rng, params: SynthParams, layout: Layout, seed: int, palette: Palette, style: str) -> SyntheticSite:
    """Mesh a layout (see the module docstring). Random draws, in order: ground grid jitter, leaf clumps,
    water levels, per building roof grid jitter and colours, vertex noise, colour fields and noise."""
    s = params.edge_m
    half, terrain = layout.half, layout.terrain
    buildings, cars, trees = layout.buildings, layout.cars, layout.trees
    extrusions = buildings + cars
    rings = []  # per extrusion: list of (uv samples, edge index) per ring, edge indices global over its rings
    for e in extrusions:
        per, offset = [], 0
        for ring in e.rings:
            uv, edge = _sample_ring(e, ring, s)
            per.append((uv, edge + offset))
            offset += len(ring)
        rings.append(per)
    ring_uv = [np.concatenate([uv for uv, _ in per]) for per in rings]
    ring_world = [e.to_world(uv) for e, uv in zip(extrusions, ring_uv)]

    # Ground: jittered grid without points near footprints + footprint outlines, Delaunay.
    grid = jittered_grid(rng, -half, -half, half, half, s, jitter_border=False)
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
    canopy, owner = tree_canopy(trees, g_xy, rng)
    in_water = np.zeros(len(g_xy), dtype=bool)
    water_of = np.full(len(g_xy), -1, dtype=np.int64)
    for i, w in enumerate(layout.waters):
        inside = shapely.contains_xy(w.outline, g_xy[:, 0], g_xy[:, 1])
        level = _water_level(rng, terrain, w)
        if w.bank > 0:
            g_z = _bank(g_xy, g_z, w, level, inside)
        g_z[inside] = level
        canopy[inside] = 0.0
        in_water |= inside
        water_of[inside] = i
    ground_z = g_z.copy()
    g_z = g_z + canopy

    bld = _Builder()
    bld.add_vertices(np.column_stack([g_xy, g_z]))
    raised = [canopy > CANOPY_LABEL_M]  # per vertex block: lies on a crown
    # Ground faces: water when all three vertices are in water, vegetation when a vertex is on a crown.
    veg = raised[0][g_tri].any(axis=1)
    wet = in_water[g_tri].all(axis=1)
    g_label = np.where(wet, WATER, np.where(veg, VEGETATION, GROUND))
    g_part = np.where(wet, P_WATER, np.where(veg, P_TREE, P_GROUND))
    face_owner = owner[g_tri][np.arange(len(g_tri)), canopy[g_tri].argmax(axis=1)]
    tints = np.array([t.tint for t in trees] + [tuple(TREE_COLOR)], dtype=np.float64)
    g_color = tints[face_owner]
    if layout.waters:
        body = water_of[g_tri[:, 0]]
        colours = np.array([WATER_COLORS[w.colour] for w in layout.waters])
        g_color = np.where(wet[:, None], colours[np.maximum(body, 0)], g_color)
    bld.add_faces(g_tri, g_label, g_part, color=g_color)

    truths: list[BuildingTruth] = []
    facet_base = 0
    weld: list[tuple[np.ndarray, np.ndarray]] = []  # (vertex ids, the vertex each one merges into)
    crowns = shapely.union_all([t.crown for t in trees]) if trees else None
    for k, (ext, per, uv, xy) in enumerate(zip(extrusions, rings, ring_uv, ring_world)):
        is_building = ext.label == BUILDING
        m = len(uv)
        ids = ring_start[k] + np.arange(m)
        bottom = g_z[ids]
        base_z = float(ground_z[ids].min())
        roof_line = base_z + ext.eave_h + ext.roof_offset(uv)
        # A crown over the wall foot hides the wall from above: the column collapses onto the crown or,
        # where the crown is lower, onto the roof edge (the crown then leans against the building).
        collapsed = (bottom - ground_z[ids] > CANOPY_LABEL_M) | (bottom >= roof_line)
        if collapsed.any():
            bottom = np.where(collapsed, np.maximum(roof_line, bottom), bottom)
            g_z[ids] = bottom
            bld.vertices[0][ids, 2] = bottom
        top = np.where(collapsed, bottom, roof_line)
        open_cols = ~collapsed
        span = (top.max() - bottom.min()) if not open_cols.any() or not collapsed.any() else \
            (top[open_cols].max() - bottom[open_cols].min())
        n_rows = max(1, math.ceil(span / s - 1e-9))
        frac = np.arange(1, n_rows)[:, None] / n_rows
        mid_z = bottom + frac * (top - bottom)
        mid_base = bld.add_vertices(np.column_stack([np.tile(xy, (n_rows - 1, 1)), mid_z.ravel()]))
        raised.append(np.zeros((n_rows - 1) * m, dtype=bool))
        r_uv, r_tri = _roof_triangulation(rng, ext, uv, s)
        r_xy = ext.to_world(r_uv)
        r_true = base_z + ext.eave_h + ext.roof_offset(r_uv)
        r_z = r_true.copy()
        r_z[:m] = top
        r_owner = np.full(len(r_uv), -1, dtype=np.int64)
        if crowns is not None and crowns.intersects(ext.footprint):
            # A crown reaching over the roof: the sheet follows the crown where it is above the roof.
            h, r_owner[m:] = crown_height(trees, r_xy[m:])
            h = np.where(h > 0, np.maximum(h + rng.normal(0, 0.35, len(h)) * np.minimum(h, 1.0), 0.0), 0.0)
            r_z[m:] = np.maximum(r_true[m:], terrain(r_xy[m:]) + h)
        roof_base = bld.add_vertices(np.column_stack([r_xy, r_z]))
        roof_raised = r_z - r_true > CANOPY_LABEL_M
        raised.append(roof_raised)
        if collapsed.any() and n_rows > 1:
            col = np.flatnonzero(collapsed)
            mids = mid_base + (np.arange(n_rows - 1)[:, None] * m + col).ravel()
            weld.append((np.concatenate([mids, roof_base + col]),
                         np.concatenate([np.tile(ids[col], n_rows - 1), ids[col]])))
        elif collapsed.any():
            col = np.flatnonzero(collapsed)
            weld.append((roof_base + col, ids[col]))

        idx = np.empty((n_rows + 1, m), dtype=np.int64)
        idx[0] = ids
        idx[1:n_rows] = mid_base + np.arange((n_rows - 1) * m).reshape(n_rows - 1, m)
        idx[n_rows] = roof_base + np.arange(m)
        walls, wall_facet, start = [], [], 0
        for ring_samples, edge in per:
            blk = idx[:, start:start + len(ring_samples)]
            a, b = blk[:-1], np.roll(blk[:-1], -1, axis=1)
            c, d = np.roll(blk[1:], -1, axis=1), blk[1:]
            walls.append(np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3),
                                         np.stack([a, c, d], -1).reshape(-1, 3)]))
            wall_facet.append(facet_base + np.tile(edge, 2 * n_rows))
            start += len(ring_samples)
        walls, wall_facet = np.concatenate(walls), np.concatenate(wall_facet)
        n_edges = sum(len(r) for r in ext.rings)
        cen = r_uv[r_tri].mean(axis=1)
        roof_facet = facet_base + n_edges + ext.roof_facet(cen)
        facet_base += n_edges + ext.n_roof_facets
        b_id = len(truths) if is_building else -1
        if is_building:
            facade = palette.facades[rng.integers(len(palette.facades))]
            choice = palette.roof_flat if ext.roof == "flat" else palette.roof_pitched
            roof_col = choice[rng.integers(len(choice))] + rng.normal(0, 0.02, 3)
            bld.add_faces(walls, BUILDING, P_WALL, b_id, wall_facet, facade)
            roof_veg = roof_raised[r_tri].any(axis=1)
            bld.add_faces(roof_base + r_tri, np.where(roof_veg, VEGETATION, BUILDING),
                          np.where(roof_veg, P_TREE, P_ROOF), np.where(roof_veg, -1, b_id),
                          np.where(roof_veg, -1, roof_facet),
                          np.where(roof_veg[:, None], tints[r_owner[r_tri].max(axis=1)], roof_col))
            truths.append(_truth(ext, xy, per, base_z, roof_line, r_xy, r_true, r_tri))
        else:
            car_col = palette.cars[rng.integers(len(palette.cars))]
            bld.add_faces(walls, ext.label, P_CAR, -1, wall_facet, car_col)
            bld.add_faces(roof_base + r_tri, ext.label, P_CAR, -1, roof_facet, car_col)

    vertices = np.concatenate(bld.vertices)
    faces = np.concatenate(bld.faces)
    labels = np.concatenate(bld.label).astype(np.int8)
    part = np.concatenate(bld.part)
    face_building, face_facet = np.concatenate(bld.building), np.concatenate(bld.facet)
    base_color = np.concatenate(bld.color)
    raised_v = np.concatenate(raised)
    if weld:
        # Collapsed wall columns merge into the crown vertex below them; faces that lose a corner go.
        remap = np.arange(len(vertices))
        for src, dst in weld:
            remap[src] = dst
        faces = remap[faces]
        ok = (faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 0] != faces[:, 2])
        # A wall face whose corners all lie on the crown is crown.
        wall_veg = (part == P_WALL) & raised_v[faces].all(axis=1)
        labels = np.where(wall_veg, VEGETATION, labels).astype(np.int8)
        part = np.where(wall_veg, P_TREE, part).astype(np.int8)
        face_building = np.where(wall_veg, -1, face_building)
        face_facet = np.where(wall_veg, -1, face_facet)
        base_color = np.where(wall_veg[:, None], TREE_COLOR, base_color)
        faces, labels, part, face_building, face_facet, base_color = (
            a[ok] for a in (faces, labels, part, face_building, face_facet, base_color))
        used = np.unique(faces)
        new_id = np.full(len(vertices), -1, dtype=np.int64)
        new_id[used] = np.arange(len(used))
        keep_v = np.zeros(len(vertices), dtype=bool)
        keep_v[used] = True
        faces = new_id[faces]
    else:
        keep_v = None
    clean_normals = trimesh.triangles.normals(vertices[faces] if keep_v is None else
                                              vertices[keep_v][faces])[0]
    noise = rng.normal(0, params.noise_m, vertices.shape)
    water_v = np.zeros(len(vertices), dtype=bool)
    water_v[:len(g_xy)] = in_water
    noise[water_v, 2] = 0.0  # water is smooth and flat
    vertices = vertices + noise
    if keep_v is not None:
        vertices = vertices[keep_v]

    casters = [(b.footprint, b.ridge_height) for b in truths] + [(t.crown, t.height) for t in trees]
    shadows = cast_shadows(palette, casters)
    colors = face_colors(rng, params, palette, vertices, faces, part, base_color, clean_normals,
                         layout.roads, layout.paved, shadows)
    return SyntheticSite(
        vertices=vertices, faces=faces, face_colors=colors, labels=labels, buildings=truths,
        face_building=face_building, face_facet=face_facet, bounds=np.array([-half, -half, half, half]),
        water_bodies=[w.outline for w in layout.waters],
        road_strips=[line.buffer(w / 2, cap_style="flat") for line, w in layout.roads], seed=seed,
        params=params, waters=list(layout.waters), trees=list(trees), style=style, dropped=dict(layout.dropped))


def _truth(ext: Extrusion, ring_xy, per, base_z, roof_line, r_xy, r_true, r_tri) -> BuildingTruth:
    """Watertight noise-free surface: walls from base_z to the roof outline, the roof, and a bottom cap
    (the roof's triangulation at base_z, so the cap shares the outline samples, yard included)."""
    m, r = len(ring_xy), len(r_xy)
    verts = np.concatenate([np.column_stack([r_xy, r_true]), np.column_stack([r_xy, np.full(r, base_z)])])
    walls, start = [], 0
    for ring_samples, _ in per:
        n = len(ring_samples)
        i = start + np.arange(n)
        j = start + (np.arange(n) + 1) % n
        walls.append(np.concatenate([np.column_stack([r + i, r + j, j]), np.column_stack([r + i, j, i])]))
        start += n
    faces = np.concatenate(walls + [r_tri, r + r_tri[:, ::-1]]).astype(np.int64)
    surface = trimesh.Trimesh(verts, faces, process=False)
    surface.fix_normals()
    return BuildingTruth(ext.kind, ext.footprint, base_z, float(ext.eave_h), float(ext.ridge_h), ext.roof,
                         surface)
