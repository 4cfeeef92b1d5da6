"""Tests for semplan_ops.targets.outlines: metric alpha shape, Douglas–Peucker, terrain polygons."""

import numpy as np
import pandas as pd
import pytest
import shapely
import trimesh

from semplan_ops.core.labels import BUILDING, GROUND, VEGETATION, WATER
from semplan_ops.targets.outlines import (TERRAIN_POLYGON_COLUMNS, alpha_shape,
    simplify_outlines, terrain_polygons)
from semplan_ops.core.params import TargetParams
from semplan_ops.core.errors import InputError

L_WITH_HOLE = shapely.Polygon([(0, 0), (30, 0), (30, 12), (12, 12), (12, 25), (0, 25)],
                              holes=[[(4, 4), (9, 4), (9, 9), (4, 9)]])


def planar_mesh(poly, max_edge, rotation, offset, noise, seed=0):
    """Triangulate a 2D shapely polygon, subdivide to max_edge (None = the bare earcut triangles),
    add Gaussian noise (m) and place it in 3D: p = R [x, y, 0] + offset."""
    v2, f = trimesh.creation.triangulate_polygon(poly)
    v = np.c_[v2, np.zeros(len(v2))]
    if max_edge is not None:
        v, f = trimesh.remesh.subdivide_to_size(v, f, max_edge)
    v = v + np.random.default_rng(seed).normal(0.0, noise, v.shape)
    return v @ rotation.T + offset, np.asarray(f, dtype=np.int64)


def segments_table(vertices, faces, face_segment):
    """A PlaneSegments.table()-like DataFrame: PCA plane, area and centroid per segment."""
    rows = []
    for s in np.unique(face_segment):
        f = faces[face_segment == s]
        m = trimesh.Trimesh(vertices, f, process=False)
        c = m.triangles_center.mean(axis=0)
        pts = vertices[np.unique(f)]
        n = np.linalg.eigh(np.cov((pts - c).T))[1][:, 0]
        rows.append(dict(segment_id=int(s), nx=n[0], ny=n[1], nz=n[2], d=-n @ c, area=m.area, r=0.5, g=0.5,
                         b=0.5, face_count=len(f), cx=c[0], cy=c[1], cz=c[2]))
    return pd.DataFrame(rows)


def to_plane_2d(geom, rotation, offset):
    """Map a Polygon Z placed by `planar_mesh` back to its 2D design frame; also return the z residual."""
    xyz = shapely.get_coordinates(geom, include_z=True)
    back = (xyz - offset) @ rotation
    return shapely.set_coordinates(shapely.force_2d(geom), back[:, :2]), np.abs(back[:, 2]).max()


TILT = trimesh.transformations.rotation_matrix(np.radians(20.0), [1.0, 0.5, 0.0])[:3, :3]
OFFSET = np.array([5.0, -3.0, 10.0])


@pytest.mark.parametrize("max_edge", [1.0, None], ids=["dense-mesh", "coarse-earcut"])
def test_alpha_shape_outline_recovers_l_with_hole(max_edge):
    v, f = planar_mesh(L_WITH_HOLE, max_edge, TILT, OFFSET, noise=0.03)
    fs = np.zeros(len(f), dtype=np.int64)
    df = terrain_polygons(v, f, fs, segments_table(v, f, fs), np.full(len(f), GROUND, np.int8), TargetParams())
    assert len(df) == 1
    geom = shapely.from_wkb(df.geometry.iloc[0])
    assert shapely.get_coordinate_dimension(geom) == 3
    flat, z_resid = to_plane_2d(geom, TILT, OFFSET)
    assert z_resid < 0.1
    assert flat.is_valid and len(flat.interiors) == 1
    # The alpha shape cuts each reflex corner by at most a right triangle with circumradius alpha
    # (legs sqrt(2) alpha, area alpha^2), so the 25 m^2 hole keeps at least 25 - 4 alpha^2.
    alpha = TargetParams().alpha_m
    hole = shapely.Polygon(flat.interiors[0])
    assert 25.0 - 4 * alpha**2 <= hole.area <= 25.0 * 1.05
    assert hole.contains(shapely.Point(6.5, 6.5))
    iou = flat.intersection(L_WITH_HOLE).area / flat.union(L_WITH_HOLE).area
    assert iou >= 0.95
    assert df.area_m2.iloc[0] == pytest.approx(flat.area, rel=1e-4)  # PCA plane vs the true tilt
    # Vertices lie on the reported plane and the normal is the tilted +z, up.
    n = df[["nx", "ny", "nz"]].to_numpy()[0]
    xyz = shapely.get_coordinates(geom, include_z=True)
    assert np.abs(xyz @ n + df.d.iloc[0]).max() < 1e-9
    assert n @ TILT[:, 2] > 0.999
    # Exterior counter-clockwise seen from the normal side.
    ext = np.asarray(geom.exterior.coords)
    assert np.cross(ext[1:-1] - ext[0], ext[2:] - ext[0]).sum(axis=0) @ n > 0


def test_alpha_shape_is_metric():
    """Two 10 m squares of 0.5 m-spaced points, 4 m apart: alpha 1.5 m keeps them apart, 3 m bridges."""
    g = np.stack(np.meshgrid(np.arange(0, 10.01, 0.5), np.arange(0, 10.01, 0.5)), -1).reshape(-1, 2)
    pts = np.vstack([g, g + [14.0, 0.0]])
    apart = alpha_shape(pts, 1.5)
    assert apart.geom_type == "MultiPolygon" and len(apart.geoms) == 2
    assert apart.area == pytest.approx(200.0, rel=1e-9)
    bridged = alpha_shape(pts, 3.0)
    assert bridged.geom_type == "Polygon" and bridged.area == pytest.approx(240.0, rel=1e-9)


def test_alpha_shape_bad_input():
    with pytest.raises(InputError, match="alpha_m"):
        alpha_shape(np.zeros((5, 2)), 0.0)
    with pytest.raises(InputError, match=r"\(N, 2\)"):
        alpha_shape(np.zeros((5, 3)), 1.0)
    assert alpha_shape(np.c_[np.arange(5.0), np.arange(5.0)], 1.0).is_empty


def test_douglas_peucker_reduces_jagged_rectangle_to_corners():
    rng = np.random.default_rng(3)
    t = rng.uniform(0, 120, 1000)
    # 1000 points along a 40 x 20 rectangle's perimeter, jagged by +-0.15 m across the edge.
    edge = np.select([t < 40, t < 60, t < 100], [0, 1, 2], 3)
    s = np.select([edge == 0, edge == 1, edge == 2], [t, t - 40, t - 60], t - 100)
    jag = rng.uniform(-0.15, 0.15, len(t))
    x = np.select([edge == 0, edge == 1, edge == 2], [s, 40 + jag, 40 - s], jag)
    y = np.select([edge == 0, edge == 1, edge == 2], [jag, s, 20 + jag], 20 - s)
    inner = np.stack(np.meshgrid(np.arange(1, 39.5, 1.0), np.arange(1, 19.5, 1.0)), -1).reshape(-1, 2)
    outline = alpha_shape(np.vstack([np.c_[x, y], inner]), 1.5)
    assert len(outline.exterior.coords) > 200
    parts, owner = simplify_outlines([outline], 0.5, 0.25)
    assert len(parts) == 1 and owner.tolist() == [0]
    corners = len(parts[0].exterior.coords) - 1
    assert abs(corners - 4) <= 2
    assert parts[0].area == pytest.approx(800.0, rel=0.02)


def test_simplify_outlines_drops_small_holes_and_pieces():
    big = shapely.Polygon([(0, 0), (20, 0), (20, 20), (0, 20)],
                          holes=[[(2, 2), (2.3, 2), (2.3, 2.3), (2, 2.3)], [(10, 10), (14, 10), (14, 14), (10, 14)]])
    crumb = shapely.box(30, 30, 30.2, 30.2)
    parts, owner = simplify_outlines([shapely.MultiPolygon([big, crumb])], 0.0, 0.25)
    assert len(parts) == 1 and owner.tolist() == [0]
    assert len(parts[0].interiors) == 1 and parts[0].area == pytest.approx(400 - 16)


def test_terrain_polygons_classes_normals_and_dtypes():
    ground_v, ground_f = planar_mesh(shapely.box(0, 0, 20, 20), 2.0, np.eye(3), np.zeros(3), 0.0)
    # A vertical vegetation patch facing +x, its faces wound outward (+x).
    rot_x = np.array([[0, 0, 1.0], [1.0, 0, 0], [0, 1.0, 0]])  # (x, y, 0) -> (0, x, y): normal +x
    veg_v, veg_f = planar_mesh(shapely.box(0, 0, 6, 4), 1.0, rot_x, np.array([30.0, 0, 0]), 0.0)
    bld_v, bld_f = planar_mesh(shapely.box(0, 0, 8, 8), 2.0, np.eye(3), np.array([40.0, 0, 5]), 0.0)
    vs = [ground_v, veg_v, bld_v]
    fs = [ground_f, veg_f, bld_f]
    base = np.cumsum([0] + [len(x) for x in vs[:-1]])
    v = np.vstack(vs)
    f = np.vstack([x + b for x, b in zip(fs, base)])
    seg = np.repeat([0, 1, 2], [len(x) for x in fs])
    labels = np.repeat(np.array([GROUND, VEGETATION, BUILDING], np.int8), [len(x) for x in fs])
    labels[0] = WATER  # one dissenting face does not change the area majority
    table = segments_table(v, f, seg)
    # Give the ground plane a downward normal and the wall an inward one: both must be flipped.
    table.loc[0, ["nx", "ny", "nz", "d"]] = [0.0, 0.0, -1.0, 0.0]
    table.loc[1, ["nx", "ny", "nz", "d"]] = [-1.0, 0.0, 0.0, 30.0]
    df = terrain_polygons(v, f, seg, table, labels, TargetParams())
    assert tuple(df.columns) == TERRAIN_POLYGON_COLUMNS
    assert {c: str(t) for c, t in df.dtypes.items()} == {
        "polygon_id": "int64", "segment_id": "int64", "class": "object", "nx": "float64", "ny": "float64",
        "nz": "float64", "d": "float64", "geometry": "object", "area_m2": "float64", "segment_ids": "object"}
    assert df.segment_id.tolist() == [0, 1] and df["class"].tolist() == ["ground", "vegetation"]
    # Ground and vegetation touch nowhere and differ in class: each stays its own region.
    assert [list(m) for m in df.segment_ids] == [[0], [1]]
    assert df.polygon_id.tolist() == [0, 1]
    assert np.allclose(df[["nx", "ny", "nz"]].to_numpy(), [[0, 0, 1], [1, 0, 0]])
    assert np.allclose(df.d, [0.0, -30.0])
    assert np.allclose(df.area_m2, [400.0, 24.0], rtol=1e-6)
    assert all(isinstance(g, bytes) for g in df.geometry)
    wall = shapely.from_wkb(df.geometry.iloc[1])
    assert np.allclose(shapely.get_coordinates(wall, include_z=True)[:, 0], 30.0)


def test_tiny_segments_become_hulls_and_multipart_segments_split():
    rng = np.random.default_rng(5)
    n_tiny = 400
    # 400 single-triangle segments of 0.5 m^2 scattered on z = 0 (vegetation specks).
    corners = np.array([[0, 0, 0], [1.0, 0, 0], [0, 1.0, 0]])
    shift = np.c_[rng.uniform(0, 500, (n_tiny, 2)), np.zeros(n_tiny)]
    tiny_v = (corners[None] + shift[:, None]).reshape(-1, 3)
    tiny_f = np.arange(3 * n_tiny).reshape(-1, 3)
    # One ground segment made of two 10 m squares 50 m apart.
    a_v, a_f = planar_mesh(shapely.box(0, 0, 10, 10), 1.0, np.eye(3), np.array([0, -100.0, 0]), 0.0)
    b_v, b_f = planar_mesh(shapely.box(0, 0, 10, 10), 1.0, np.eye(3), np.array([60, -100.0, 0]), 0.0)
    v = np.vstack([tiny_v, a_v, b_v])
    f = np.vstack([tiny_f, a_f + len(tiny_v), b_f + len(tiny_v) + len(a_v)])
    seg = np.r_[np.arange(n_tiny), np.full(len(a_f) + len(b_f), n_tiny)]
    labels = np.r_[np.full(n_tiny, VEGETATION), np.full(len(a_f) + len(b_f), GROUND)].astype(np.int8)
    df = terrain_polygons(v, f, seg, segments_table(v, f, seg), labels, TargetParams())
    tiny = df[df.segment_id < n_tiny]
    assert len(tiny) == n_tiny and (tiny["class"] == "vegetation").all()
    assert np.allclose(tiny.area_m2, 0.5)
    first = shapely.from_wkb(tiny.geometry.iloc[0])
    assert np.allclose(shapely.get_coordinates(first, include_z=True).min(axis=0), shift[0])
    big = df[df.segment_id == n_tiny]
    assert len(big) == 2 and np.allclose(big.area_m2, 100.0, rtol=1e-6)
    assert df.polygon_id.tolist() == list(range(len(df)))


def test_terrain_polygons_bad_input():
    v, f = planar_mesh(shapely.box(0, 0, 4, 4), None, np.eye(3), np.zeros(3), 0.0)
    seg = np.zeros(len(f), dtype=np.int64)
    table = segments_table(v, f, seg)
    labels = np.full(len(f), GROUND, np.int8)
    with pytest.raises(InputError, match="face_segment"):
        terrain_polygons(v, f, seg[:-1], table, labels)
    with pytest.raises(InputError, match="lacks columns"):
        terrain_polygons(v, f, seg, table.drop(columns=["cx"]), labels)
    with pytest.raises(InputError, match="missing from segments"):
        terrain_polygons(v, f, seg + 7, table, labels)
    with pytest.raises(InputError, match="face indices"):
        terrain_polygons(v, f + 100, seg, table, labels)
    empty = terrain_polygons(v, f, seg, table, np.full(len(f), BUILDING, np.int8))
    assert len(empty) == 0 and tuple(empty.columns) == TERRAIN_POLYGON_COLUMNS


def test_terrain_polygons_on_synthetic_box_scene():
    """Generator scene (noisy 60 m ground patch + one box building) through the real plane
    segmentation: every ground segment is outlined in exactly one photo region, no building segment
    is, and the outlines tile the patch minus the building footprint."""
    from semplan_ops.core.labels import fold_sum_labels
    from semplan_ops.segmentation.planes import segment_planes
    from semplan_ops.synthetic.generator import building_scene

    scene = building_scene("box", seed=0)
    segs = segment_planes(scene.vertices, scene.faces, scene.face_colors)
    labels = fold_sum_labels(scene.labels)
    df = terrain_polygons(scene.vertices, scene.faces, segs.face_segment, segs.table(), labels, TargetParams())
    majority = pd.Series(labels).groupby(segs.face_segment).agg(lambda x: np.bincount(x).argmax())
    members = np.concatenate(df.drop_duplicates("segment_id").segment_ids.to_numpy())
    assert len(members) == len(set(members)) and set(members) == set(majority.index[majority == GROUND])
    assert set(df.segment_id) <= set(members)
    assert (df["class"] == "ground").all() and (df.nz > 0.95).all()
    flat = shapely.force_2d(shapely.from_wkb(df.geometry.to_numpy()))
    assert shapely.is_valid(flat).all()
    footprint = scene.buildings[0].footprint
    assert not shapely.contains_xy(flat, *footprint.centroid.coords[0]).any()
    covered = shapely.union_all(flat)
    assert covered.area == pytest.approx(60.0 * 60.0 - footprint.area, rel=0.02)


# Photo regions: merging of adjacent same-class plane segments.


def grid_terrain(x_max, y_max, height, spacing=1.0, x_min=0.0):
    """Grid mesh over [x_min, x_max] x [0, y_max], z = height(x, y); returns vertices, faces and
    face centroids (F, 3)."""
    xs = np.arange(x_min, x_max + 1e-9, spacing)
    ys = np.arange(0.0, y_max + 1e-9, spacing)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    v = np.c_[gx.ravel(), gy.ravel(), height(gx.ravel(), gy.ravel())]
    i, j = np.meshgrid(np.arange(len(xs) - 1), np.arange(len(ys) - 1), indexing="ij")
    a = (i * len(ys) + j).ravel()
    b, c, dd = a + len(ys), a + len(ys) + 1, a + 1
    f = np.vstack([np.c_[a, b, c], np.c_[a, c, dd]]).astype(np.int64)
    return v, f, v[f].mean(axis=1)


def regions_of(df):
    """{seed segment id: set of member segment ids} of a terrain_polygons table."""
    first = df.drop_duplicates("segment_id")
    return {int(s): set(int(x) for x in m) for s, m in zip(first.segment_id, first.segment_ids)}


def max_plane_distance(df, v, f, face_segment):
    """Largest |n.p + d| of any member face vertex to its region's reported plane, m."""
    worst = 0.0
    for _, r in df.drop_duplicates("segment_id").iterrows():
        pts = v[np.unique(f[np.isin(face_segment, r.segment_ids)])]
        worst = max(worst, np.abs(pts @ [r.nx, r.ny, r.nz] + r.d).max())
    return worst


def test_undulating_ground_patches_merge_into_one_region():
    """A 60 m x 60 m noisy terrain (amplitude 0.5 m) cut into 200 random patches of alternating
    colours merges into at most a few photo regions covering the whole patch area."""
    rng = np.random.default_rng(11)
    v, f, cen = grid_terrain(60.0, 60.0, lambda x, y: 0.5 * np.sin(2 * np.pi * x / 45) * np.cos(2 * np.pi * y / 38))
    v[:, 2] += rng.normal(0.0, 0.05, len(v))
    seeds = rng.uniform(0, 60, (200, 2))
    seg = np.argmin(((cen[:, None, :2] - seeds[None]) ** 2).sum(axis=2), axis=1)
    seg = np.unique(seg, return_inverse=True)[1].ravel()
    table = segments_table(v, f, seg)
    table[["r", "g", "b"]] = np.where((table.segment_id.to_numpy() % 2 == 0)[:, None], [0.2, 0.6, 0.2], [0.5, 0.4, 0.3])
    df = terrain_polygons(v, f, seg, table, np.full(len(f), GROUND, np.int8), TargetParams())
    regions = regions_of(df)
    assert len(regions) <= 3
    assert set().union(*regions.values()) == set(np.unique(seg))
    assert df.area_m2.sum() == pytest.approx(3600.0, rel=0.02)
    assert max_plane_distance(df, v, f, seg) <= TargetParams().ground_flatness_m
    # Without merging every patch is its own polygon.
    alone = terrain_polygons(v, f, seg, table, np.full(len(f), GROUND, np.int8), TargetParams(ground_flatness_m=0.0))
    assert alone.segment_id.nunique() == seg.max() + 1


def test_roof_like_fold_stays_two_regions():
    """Two 15-degree slopes meeting at a ridge (30 degrees between normals), each cut into 6 patches:
    with the ground angle limit of 15 degrees each slope is one region, the ridge is not crossed;
    with 35 degrees it is."""
    slope = np.tan(np.radians(15.0))
    v, f, cen = grid_terrain(20.0, 30.0, lambda x, y: slope * (20.0 - np.abs(x)), x_min=-20.0)
    side = (cen[:, 0] > 0).astype(np.int64)
    seg = side * 6 + np.minimum(cen[:, 1] // 10, 2).astype(np.int64) * 2 + (np.abs(cen[:, 0]) > 10)
    table, labels = segments_table(v, f, seg), np.full(len(f), GROUND, np.int8)
    # A flatness of 10 m would hold the 5.4 m high ridge: only the angle limit splits it.
    df = terrain_polygons(v, f, seg, table, labels, TargetParams(ground_flatness_m=10.0))
    assert sorted(map(sorted, regions_of(df).values())) == [list(range(6)), list(range(6, 12))]
    wide = terrain_polygons(v, f, seg, table, labels, TargetParams(ground_flatness_m=10.0, ground_merge_angle_deg=35.0))
    assert list(regions_of(wide).values()) == [set(range(12))]
    tilt = np.degrees(np.arccos(df.drop_duplicates("segment_id").nz.to_numpy()))
    assert np.allclose(tilt, 15.0, atol=0.1)
    assert df.area_m2.sum() == pytest.approx(2 * 20.0 * 30.0 / np.cos(np.radians(15.0)), rel=0.02)


def test_classes_never_merge():
    """One flat 40 m x 20 m plane, ground on the left, vegetation on the right, 4 patches each."""
    v, f, cen = grid_terrain(40.0, 20.0, lambda x, y: np.zeros_like(x))
    seg = (cen[:, 0] // 10).astype(np.int64) * 2 + (cen[:, 1] > 10)
    labels = np.where(cen[:, 0] < 20, GROUND, VEGETATION).astype(np.int8)
    df = terrain_polygons(v, f, seg, segments_table(v, f, seg), labels, TargetParams())
    regions = regions_of(df)
    assert sorted(map(sorted, regions.values())) == [[0, 1, 2, 3], [4, 5, 6, 7]]
    cls = df.drop_duplicates("segment_id").set_index("segment_id")["class"]
    assert {cls[s] for s, m in regions.items() if 0 in m} == {"ground"}
    assert sorted(df["class"].unique()) == ["ground", "vegetation"]


def test_step_beyond_flatness_stays_split():
    """A 72 m plain with a 3 m high, 16 m wide plateau in its middle, sides sloping 14 degrees (within
    the 15-degree angle limit), cut into patches. A flatness of 1 m is a band of +-1 m, which
    a (tilted) plane can fit over any 2 m step; 3 m exceeds it, so plain and plateau stay split
    and every region is within 1 m of its plane. With a flatness of 4 m everything merges."""
    v, f, cen = grid_terrain(72.0, 72.0, lambda x, y: 3.0 * np.clip(
        (20.0 - np.maximum(np.abs(x - 36.0), np.abs(y - 36.0))) / 12.0, 0.0, 1.0))
    # As plane segmentation does: big segments on the plain (12 m cells), small ones on the relief (6 m).
    fine = (cen[:, 0] // 6).astype(np.int64) * 12 + (cen[:, 1] // 6).astype(np.int64)
    coarse = 1000 + (cen[:, 0] // 12).astype(np.int64) * 6 + (cen[:, 1] // 12).astype(np.int64)
    seg = np.where(np.maximum(np.abs(cen[:, 0] - 36.0), np.abs(cen[:, 1] - 36.0)) > 22.0, coarse, fine)
    seg = np.unique(seg, return_inverse=True)[1].ravel()
    table = segments_table(v, f, seg)
    labels = np.full(len(f), GROUND, np.int8)
    z_max = pd.Series(v[f, 2].max(axis=1)).groupby(seg).max()
    z_min = pd.Series(v[f, 2].min(axis=1)).groupby(seg).min()
    plain, plateau = set(z_max.index[z_max == 0.0]), set(z_min.index[z_min == 3.0])
    assert len(plain) >= 20 and len(plateau) == 4
    df = terrain_polygons(v, f, seg, table, labels, TargetParams(ground_flatness_m=1.0))
    regions = regions_of(df)
    # A tilted plane may pair a plateau patch with plain patches along the foot of its slope, but
    # no region holds the plateau top and most of the plain.
    assert all(not (m & plateau) or len(m & plain) < len(plain) / 2 for m in regions.values())
    assert max_plane_distance(df, v, f, seg) <= 1.0
    loose = terrain_polygons(v, f, seg, table, labels, TargetParams(ground_flatness_m=4.0))
    assert list(regions_of(loose).values()) == [set(range(seg.max() + 1))]
