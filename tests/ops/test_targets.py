"""Tests for semplan_ops.targets.decomposition: point / line / surface decomposition of building and terrain polygons."""

import numpy as np
import pandas as pd
import pytest
import shapely

from semplan_ops.core.params import TargetParams
from semplan_ops.targets.decomposition import TARGET_COLUMNS, photo_targets
from semplan_ops.core.errors import InputError

BOX = np.array([[0, 0, 0], [10, 0, 0], [10, 8, 0], [0, 8, 0], [0, 0, 6], [10, 0, 6], [10, 8, 6], [0, 8, 6]],
               dtype=np.float64)
# Faces counter-clockwise seen from outside, with outward normals.
BOX_FACES = {
    "bottom": ([0, 3, 2, 1], [0, 0, -1]), "top": ([4, 5, 6, 7], [0, 0, 1]),
    "south": ([0, 1, 5, 4], [0, -1, 0]), "east": ([1, 2, 6, 5], [1, 0, 0]),
    "north": ([2, 3, 7, 6], [0, 1, 0]), "west": ([3, 0, 4, 7], [-1, 0, 0]),
}

EXPECTED_DTYPES = {"target_id": "int64", "kind": "object", "class": "object", "geometry": "object",
                   "nx": "float64", "ny": "float64", "nz": "float64", "area_m2": "float64",
                   "length_m": "float64", "building_id": "int64", "source_id": "int64"}


def model_table(faces, vertices, building_id=7, jitter=0.0, seed=0):
    """Polyfit-style building_polygons rows; each face writes its own copy of the vertices, jittered
    by up to `jitter` m as a solver's independent intersections would be."""
    rng = np.random.default_rng(seed)
    rows = []
    for i, (idx, n) in enumerate(faces):
        pts = vertices[idx] + rng.uniform(-jitter, jitter, (len(idx), 3))
        m = np.array(n, float)
        rows.append(dict(building_id=building_id, face_id=100 + i, vertices=pts.tolist(),
                         nx=m[0], ny=m[1], nz=m[2], area=0.0))
    return pd.DataFrame(rows)


def terrain_table(polys, normals, d, classes):
    rows = []
    for i, (p, n, dd, c) in enumerate(zip(polys, normals, d, classes)):
        rows.append(dict(polygon_id=10 + i, segment_id=i, **{"class": c}, nx=n[0], ny=n[1], nz=n[2], d=dd,
                         geometry=shapely.to_wkb(p, output_dimension=3), area_m2=0.0))
    df = pd.DataFrame(rows)
    df["area_m2"] = shapely.area(shapely.from_wkb(df.geometry.to_numpy()))  # horizontal test polygons
    return df


def empty_terrain():
    return pd.DataFrame(columns=["polygon_id", "segment_id", "class", "nx", "ny", "nz", "d", "geometry", "area_m2"])


def test_box_model_gives_walls_roof_and_crease_lines():
    bp = model_table(list(BOX_FACES.values()), BOX, jitter=2e-4)
    out = photo_targets(bp, empty_terrain())
    assert tuple(out.columns) == TARGET_COLUMNS
    assert {c: str(t) for c, t in out.dtypes.items()} == EXPECTED_DTYPES
    assert out.target_id.tolist() == list(range(len(out)))
    assert (out["class"] == "building").all() and (out.building_id == 7).all()

    surf = out[out.kind == "surface"]
    assert len(surf) == 5  # 4 walls + roof, no bottom
    assert surf.nz.min() >= 0.0
    assert sorted(surf.area_m2) == pytest.approx([48.0, 48.0, 60.0, 60.0, 80.0], abs=0.01)
    assert set(surf.source_id) == {101, 102, 103, 104, 105}
    roof = shapely.from_wkb(surf[surf.source_id == 101].geometry.iloc[0])
    assert roof.geom_type == "Polygon" and shapely.get_coordinate_dimension(roof) == 3

    lines = out[out.kind == "line"]
    assert len(lines) == 8  # 4 roof edges + 4 vertical corners; the 4 ground edges face down
    geoms = shapely.from_wkb(lines.geometry.to_numpy())
    xyz = [shapely.get_coordinates(g, include_z=True) for g in geoms]
    r2 = 1 / np.sqrt(2)
    for pts, row in zip(xyz, lines.itertuples()):
        n = np.array([row.nx, row.ny, row.nz])
        assert np.linalg.norm(n) == pytest.approx(1.0)
        mid = pts.mean(axis=0)
        if np.ptp(pts[:, 2]) > 1:  # vertical corner: n = (n_wall1 + n_wall2) / |.|, horizontal
            assert row.length_m == pytest.approx(6.0, abs=1e-3)
            expected = np.array([np.sign(mid[0] - 5), np.sign(mid[1] - 4), 0.0]) * r2
        else:  # roof edge at z = 6: n = (n_wall + z) / sqrt(2)
            assert mid[2] == pytest.approx(6.0, abs=1e-3)
            along_x = np.ptp(pts[:, 0]) > 1
            assert row.length_m == pytest.approx(10.0 if along_x else 8.0, abs=1e-3)
            wall = np.array([0, np.sign(mid[1] - 4), 0]) if along_x else np.array([np.sign(mid[0] - 5), 0, 0])
            expected = (wall + [0, 0, 1]) * r2
        assert np.allclose(n, expected, atol=1e-9)
    assert (lines.area_m2 == 0).all() and (surf.length_m == 0).all()


def test_collinear_pieces_merge_and_coplanar_split_gives_no_line():
    """Roof split into two coplanar halves at x = 5: no crease between them; the south wall's top
    edge carries the split vertex and yields two line targets (one per roof face), each 5 m."""
    v = np.vstack([BOX, [[5, 0, 6], [5, 8, 6]]])  # 8: split point on south top edge, 9: on north
    faces = [
        ([0, 3, 2, 1], [0, 0, -1]),
        ([4, 8, 9, 7], [0, 0, 1]), ([8, 5, 6, 9], [0, 0, 1]),
        ([0, 1, 5, 8, 4], [0, -1, 0]), ([1, 2, 6, 5], [1, 0, 0]),
        ([2, 3, 7, 9, 6], [0, 1, 0]), ([3, 0, 4, 7], [-1, 0, 0]),
    ]
    out = photo_targets(model_table(faces, v), empty_terrain())
    lines = out[out.kind == "line"]
    assert len(out[out.kind == "surface"]) == 6
    # 4 corners + east/west roof edges (8 m) + south/north roof edges in two pieces (5 m each).
    assert sorted(np.round(lines.length_m, 6)) == [5.0] * 4 + [6.0] * 4 + [8.0] * 2
    # A wall whose top edge has a collinear mid vertex under one roof face merges into one line.
    faces_merge = [
        ([0, 3, 2, 1], [0, 0, -1]), ([4, 5, 6, 9, 7], [0, 0, 1]),
        ([0, 1, 5, 4], [0, -1, 0]), ([1, 2, 6, 5], [1, 0, 0]),
        ([2, 3, 7, 9, 6], [0, 1, 0]), ([3, 0, 4, 7], [-1, 0, 0]),
    ]
    merged = photo_targets(model_table(faces_merge, v), empty_terrain())
    north_roof = merged[(merged.kind == "line") & np.isclose(merged.ny, 1 / np.sqrt(2)) & (merged.nz > 0.5)]
    assert len(north_roof) == 1 and north_roof.length_m.iloc[0] == pytest.approx(10.0)


def test_small_terrain_polygon_is_point_target_at_centroid():
    # A 0.5 m^2 right triangle on a plane z = 2 and a 30 x 20 field with a 4 x 4 pond hole.
    tri = shapely.Polygon([(1, 1, 2), (2, 1, 2), (1, 2, 2)])
    field = shapely.Polygon([(0, 0, 0), (30, 0, 0), (30, 20, 0), (0, 20, 0)],
                            holes=[[(10, 10, 0), (10, 14, 0), (14, 14, 0), (14, 10, 0)]])
    tp = terrain_table([tri, field], [[0, 0, 1.0], [0, 0, 1.0]], [-2.0, 0.0], ["vegetation", "ground"])
    out = photo_targets(pd.DataFrame(), tp, TargetParams(terrain_line_targets=True))  # no buildings at all
    assert {c: str(t) for c, t in out.dtypes.items()} == EXPECTED_DTYPES
    pt = out[out.kind == "point"]
    assert len(pt) == 1 and pt["class"].iloc[0] == "vegetation" and pt.source_id.iloc[0] == 10
    p = shapely.from_wkb(pt.geometry.iloc[0])
    assert p.geom_type == "Point"
    assert np.allclose(shapely.get_coordinates(p, include_z=True)[0], [4 / 3, 4 / 3, 2.0])
    assert pt.area_m2.iloc[0] == pytest.approx(0.5) and pt.building_id.iloc[0] == -1
    surf = out[out.kind == "surface"]
    assert len(surf) == 1 and surf.area_m2.iloc[0] == pytest.approx(584.0)
    lines = out[out.kind == "line"]
    assert sorted(lines.length_m) == pytest.approx([16.0, 100.0])
    assert (lines["class"] == "ground").all() and np.allclose(lines[["nx", "ny", "nz"]], [0, 0, 1])
    assert all(shapely.from_wkb(g).geom_type == "LineString" for g in lines.geometry)
    default = photo_targets(pd.DataFrame(), tp, TargetParams())
    assert (default.kind != "line").all() and len(default) == 2


def test_vegetation_patches_below_their_threshold_become_point_targets():
    patch = shapely.Polygon([(0, 0, 5), (10, 0, 5), (10, 10, 5), (0, 10, 5)])  # 100 m^2
    tp = terrain_table([patch, patch], [[0, 0, 1.0], [0, 0, 1.0]], [-5.0, -5.0], ["vegetation", "ground"])
    out = photo_targets(pd.DataFrame(), tp, TargetParams())
    kinds = dict(zip(out["class"], out.kind))
    assert kinds == {"vegetation": "point", "ground": "surface"}
    out = photo_targets(pd.DataFrame(), tp, TargetParams(vegetation_point_target_max_area_m2=50.0))
    assert set(out.kind) == {"surface"}


def test_tilted_point_target_centroid_lies_on_plane():
    n = np.array([0.0, -np.sin(0.6), np.cos(0.6)])
    u = np.array([1.0, 0, 0])
    v = np.cross(n, u)
    c = np.array([3.0, 4.0, 5.0])
    ring = [c + x * u + y * v for x, y in [(-0.3, -0.3), (0.3, -0.3), (0.3, 0.3), (-0.3, 0.3)]]
    tp = terrain_table([shapely.Polygon(ring)], [n], [-n @ c], ["ground"])
    tp["area_m2"] = 0.36
    out = photo_targets(pd.DataFrame(), tp)
    assert out.kind.tolist() == ["point"]
    assert np.allclose(shapely.get_coordinates(shapely.from_wkb(out.geometry.iloc[0]), include_z=True)[0], c)


def test_downward_targets_are_dropped():
    overhang = shapely.Polygon([(0, 0, 3), (0, 5, 3), (5, 5, 3), (5, 0, 3)])
    tp = terrain_table([overhang], [[0, 0, -1.0]], [3.0], ["vegetation"])
    out = photo_targets(pd.DataFrame(), tp)
    assert len(out) == 0 and tuple(out.columns) == TARGET_COLUMNS


def test_bad_inputs_raise():
    with pytest.raises(InputError, match="building_polygons lacks columns"):
        photo_targets(pd.DataFrame({"building_id": [1]}), empty_terrain())
    bp = model_table([([0, 1], [0, 0, 1])], BOX)
    with pytest.raises(InputError, match="fewer than 3 vertices"):
        photo_targets(bp, empty_terrain())
    bp = model_table([([0, 1, 2], [0, 0, 0])], BOX)
    with pytest.raises(InputError, match="zero or non-finite normals"):
        photo_targets(bp, empty_terrain())
    tp = terrain_table([shapely.box(0, 0, 1, 1)], [[0, 0, 1]], [0.0], ["ground"])
    tp.loc[0, "geometry"] = b"not wkb"
    with pytest.raises(InputError, match="WKB"):
        photo_targets(pd.DataFrame(), tp)


def test_photo_targets_on_polyfit_box_model():
    """The real Polyfit model of the generator's box building: 4 walls + roof, 4 eaves + 4 corners."""
    from semplan_ops.core.labels import fold_sum_labels
    from semplan_ops.targets.polyfit import reconstruct_buildings
    from semplan_ops.synthetic.generator import building_scene

    scene = building_scene("box", seed=0)
    models, _ = reconstruct_buildings(scene.vertices, scene.faces, fold_sum_labels(scene.labels))
    out = photo_targets(models, empty_terrain())
    assert out.groupby("kind").size().to_dict() == {"line": 8, "surface": 5}
    assert np.allclose(np.linalg.norm(out[["nx", "ny", "nz"]].to_numpy(), axis=1), 1.0)
    assert out.nz.min() > -0.05
    lines = out[out.kind == "line"]
    eaves = lines[lines.nz > 0.5]
    assert len(eaves) == 4 and np.allclose(eaves.nz, 1 / np.sqrt(2), atol=0.02)
    assert np.isclose(out[out.kind == "surface"].area_m2.max(), scene.buildings[0].footprint.area, rtol=0.05)
