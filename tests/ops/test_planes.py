"""Tests of §3.3.1 plane segmentation (semplan_ops.segmentation.planes): synthetic buildings, the demo site, small
analytic meshes."""

from pathlib import Path

import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.csgraph as csg
import trimesh

from semplan_ops.core.mesh_io import load_mesh
from semplan_ops.core.params import SegmentationParams
from semplan_ops.segmentation.planes import (PlaneSegments, segment_planes,
    vertex_surface_variation)
from semplan_ops.synthetic.generator import building_scene
from semplan_ops.core.errors import InputError


def _grid(nx, ny, height, spacing=1.0, noise=0.0, seed=0):
    """Heightfield grid mesh: vertices (V,3), faces (F,3) with upward normals; height(x, y) -> z."""
    rng = np.random.default_rng(seed)
    x, y = np.meshgrid(np.arange(nx + 1) * spacing, np.arange(ny + 1) * spacing, indexing="ij")
    z = height(x, y) + rng.normal(0.0, noise, x.shape) if noise else height(x, y)
    vertices = np.stack([x.ravel(), y.ravel(), np.asarray(z, float).ravel()], 1)
    idx = np.arange((nx + 1) * (ny + 1)).reshape(nx + 1, ny + 1)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    faces = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)]).astype(np.int64)
    return vertices, faces


def _colors(n, rgb, noise=0.0, seed=0):
    rng = np.random.default_rng(seed)
    col = np.broadcast_to(np.asarray(rgb, float), (n, 3)) + rng.normal(0.0, noise, (n, 3))
    return np.clip(col, 0.0, 1.0).astype(np.float32)


def _scene(kind, seed):
    """`building_scene` geometry with the generator's vertex noise; each true facet (wall side, roof plane;
    the ground patch is facet -1) gets the generator's mean colour of that facet plus 0.01 per-face noise.
    (The generator's own 0.04 texture noise and facade windows are far beyond tau_color = 30/255 and
    split facets by colour, as the paper's criterion should.) Returns vertices, faces, colours, facet
    (F,) and {facet: true unit normal}, the normal read off the noise-free true surface."""
    site = building_scene(kind, seed)
    facet = site.face_facet
    ids, inv = np.unique(facet, return_inverse=True)
    mean = np.stack([np.bincount(inv, weights=site.face_colors[:, i]) for i in range(3)], 1) / np.bincount(inv)[:, None]
    colors = np.clip(mean[inv] + np.random.default_rng(seed).normal(0.0, 0.01, (len(facet), 3)), 0, 1).astype(np.float32)
    truth = site.buildings[0].surface
    centers = site.vertices[site.faces].mean(1)
    true_normal = {-1: np.array([0.0, 0.0, 1.0])}  # terrain range 0.5 m over 60 m: within 1 deg of +z
    for p in ids[ids >= 0]:
        _, _, tri = trimesh.proximity.closest_point(truth, centers[facet == p])
        true_normal[int(p)] = truth.face_normals[np.bincount(tri).argmax()]
    return site.vertices, site.faces, colors, facet, true_normal


@pytest.mark.parametrize("kind,seed", [("gable", 0), ("gable", 1), ("gable", 2), ("box", 0), ("box", 1)])
def test_building_planes_recovered_as_one_segment_each(kind, seed):
    vertices, faces, colors, facet, true_normal = _scene(kind, seed)
    seg = segment_planes(vertices, faces, colors, SegmentationParams())
    area = trimesh.Trimesh(vertices, faces, process=False).area_faces
    assert len(true_normal) == (7 if kind == "gable" else 6)  # ground, 4 walls, 2 or 1 roof planes
    for p, n_true in true_normal.items():
        on_facet = facet == p
        per_segment = np.bincount(seg.face_segment[on_facet], weights=area[on_facet], minlength=seg.n_segments)
        k = int(per_segment.argmax())
        assert per_segment[k] >= 0.9 * area[on_facet].sum(), f"facet {p} is split"
        assert per_segment[k] >= 0.9 * seg.area[k], f"segment of facet {p} leaks into other facets"
        angle = np.degrees(np.arccos(np.clip(seg.normal[k] @ n_true, -1, 1)))
        assert angle < 3.0, f"facet {p}: normal off by {angle:.1f} deg"


@pytest.mark.parametrize("kind,seed", [("gable", 3), ("box", 3)])
def test_building_facets_recovered_with_the_generator_colours(kind, seed):
    # the generator's own texture and colour noise: every wall and roof plane is still one segment; the
    # ground patch is split by its soil/grass colour field, but segments do not mix true facets
    site = building_scene(kind, seed)
    seg = segment_planes(site.vertices, site.faces, site.face_colors, SegmentationParams())
    _assert_consistent(seg, site.vertices, site.faces, site.face_colors)
    area = trimesh.Trimesh(site.vertices, site.faces, process=False).area_faces
    ids, facet = np.unique(site.face_facet, return_inverse=True)
    joint = np.zeros((seg.n_segments, len(ids)))
    np.add.at(joint, (seg.face_segment, facet), area)
    assert joint.max(1).sum() >= 0.99 * area.sum()  # area of segments outside their main facet < 1 %
    building = joint[:, ids >= 0]
    assert building.shape[1] == (6 if kind == "gable" else 5)
    assert (building.max(0) >= 0.9 * building.sum(0)).all()


def _assert_consistent(seg: PlaneSegments, vertices, faces, colors):
    """Table and per-face arrays agree with the mesh: full partition, sums, unit normals, own planes."""
    n_faces = len(faces)
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    k = seg.n_segments
    assert seg.face_segment.shape == (n_faces,) and seg.face_segment.dtype == np.int64
    assert seg.face_segment.min() == 0 and seg.face_segment.max() == k - 1
    assert np.array_equal(seg.face_count, np.bincount(seg.face_segment, minlength=k))
    assert seg.face_count.min() >= 1 and seg.face_count.sum() == n_faces
    assert np.isclose(seg.area.sum(), mesh.area)
    np.testing.assert_allclose(np.linalg.norm(seg.normal, axis=1), 1.0, atol=1e-9)
    # centroids lie on their own planes
    np.testing.assert_allclose(np.einsum("ij,ij->i", seg.normal, seg.centroid) + seg.offset, 0.0, atol=1e-6)
    table = seg.table()
    assert list(table.columns) == ["segment_id", "nx", "ny", "nz", "d", "area", "r", "g", "b",
                                   "face_count", "cx", "cy", "cz"]
    assert len(table) == k and table["segment_id"].tolist() == list(range(k))
    r_mean = np.bincount(seg.face_segment, weights=colors[:, 0], minlength=k) / seg.face_count
    np.testing.assert_allclose(table["r"].to_numpy(), r_mean, rtol=1e-6)
    # a region grows over shared edges from a seed's one-ring: each segment is one vertex-connected
    # component (bipartite graph faces -- (segment, vertex) pairs)
    corner_key = seg.face_segment[:, None] * np.int64(len(vertices)) + faces
    _, key_node = np.unique(corner_key.ravel(), return_inverse=True)
    src = np.repeat(np.arange(n_faces), 3)
    n_nodes = n_faces + key_node.max() + 1
    graph = sp.coo_matrix((np.ones(3 * n_faces), (src, n_faces + key_node)), shape=(n_nodes, n_nodes))
    n_comp, _ = csg.connected_components(graph, directed=False)
    assert n_comp == k


def test_every_face_gets_a_segment_on_the_demo_site():
    mesh = load_mesh(Path(__file__).resolve().parents[2] / "data" / "sites" / "demo" / "mesh.ply")
    seg = segment_planes(mesh.vertices, mesh.faces, mesh.face_colors, SegmentationParams())
    _assert_consistent(seg, mesh.vertices, mesh.faces, mesh.face_colors)


def test_building_table_is_consistent():
    vertices, faces, colors, _, _ = _scene("gable", 5)
    _assert_consistent(segment_planes(vertices, faces, colors), vertices, faces, colors)


def test_colour_halves_split_in_two():
    vertices, faces = _grid(30, 20, lambda x, y: 0.0 * x, noise=0.02, seed=1)
    left = vertices[faces].mean(1)[:, 0] < 15.0
    colors = np.where(left[:, None], _colors(len(faces), (0.3, 0.5, 0.3), 0.01, 1),
                      _colors(len(faces), (0.5, 0.5, 0.5), 0.01, 2))
    seg = segment_planes(vertices, faces, colors)
    assert seg.n_segments == 2
    assert len(np.unique(seg.face_segment[left])) == 1 and len(np.unique(seg.face_segment[~left])) == 1
    assert seg.face_segment[left][0] != seg.face_segment[~left][0]
    # the same plane in one colour is one segment
    assert segment_planes(vertices, faces, _colors(len(faces), (0.5, 0.5, 0.5), 0.01, 3)).n_segments == 1


def test_one_metre_step_splits_by_distance():
    vertices, faces = _grid(30, 20, lambda x, y: np.where(x >= 15.0, 1.0, 0.0))
    colors = _colors(len(faces), (0.5, 0.5, 0.5))
    x = vertices[faces][:, :, 0]
    low, high = x.max(1) <= 14.0, x.min(1) >= 15.0
    seg = segment_planes(vertices, faces, colors, SegmentationParams())
    low_ids, high_ids = np.unique(seg.face_segment[low]), np.unique(seg.face_segment[high])
    assert len(low_ids) == 1 and len(high_ids) == 1 and low_ids[0] != high_ids[0]
    assert abs(seg.offset[low_ids[0]]) < 1e-9 and abs(seg.offset[high_ids[0]] + 1.0) < 1e-9
    # with a distance tolerance above the step height the step no longer separates the levels
    loose = segment_planes(vertices, faces, colors, SegmentationParams(tau_d=3.0))
    assert loose.face_segment[low][0] == loose.face_segment[high][0]


def test_angle_criterion_splits_a_fold():
    # a 25-degree fold; the distance tolerance is loose so only the angle can separate the two sides
    vertices, faces = _grid(30, 20, lambda x, y: np.where(x > 15.0, (x - 15.0) * np.tan(np.radians(25.0)), 0.0))
    colors = _colors(len(faces), (0.5, 0.5, 0.5))
    side = vertices[faces][:, :, 0].mean(1) > 15.0
    strict = segment_planes(vertices, faces, colors, SegmentationParams(tau_d=5.0, tau_theta_deg=15.0))
    assert strict.n_segments == 2
    assert len(np.unique(strict.face_segment[side])) == 1 and len(np.unique(strict.face_segment[~side])) == 1
    assert segment_planes(vertices, faces, colors, SegmentationParams(tau_d=5.0)).n_segments == 1


def test_signed_angle_rejects_flipped_faces():
    vertices, faces = _grid(12, 12, lambda x, y: 0.0 * x)
    cen = vertices[faces].mean(1)
    flipped = (np.abs(cen[:, 0] - 6.0) < 2.0) & (np.abs(cen[:, 1] - 6.0) < 2.0)  # a downward patch
    faces[flipped] = faces[flipped, ::-1]
    seg = segment_planes(vertices, faces, _colors(len(faces), (0.5, 0.5, 0.5)))
    assert not np.isin(seg.face_segment[flipped], seg.face_segment[~flipped]).any()
    assert len(np.unique(seg.face_segment[~flipped])) == 1
    np.testing.assert_allclose(seg.normal[seg.face_segment[flipped]], [[0, 0, -1]] * flipped.sum(), atol=1e-9)


def test_seed_quantile_and_refit_interval_keep_a_full_partition():
    vertices, faces, colors, plane, _ = _scene("gable", 7)
    for params in (SegmentationParams(seed_planarity_quantile=0.05), SegmentationParams(refit_every=10)):
        seg = segment_planes(vertices, faces, colors, params)
        _assert_consistent(seg, vertices, faces, colors)
        ground = plane == -1
        assert np.bincount(seg.face_segment[ground]).max() >= 0.9 * ground.sum()


def test_surface_variation_is_zero_on_flat_and_positive_on_a_ridge():
    vertices, faces = _grid(6, 6, lambda x, y: -np.abs(x - 3.0))
    var = vertex_surface_variation(vertices, faces)
    x = vertices[:, 0]
    np.testing.assert_allclose(var[(x == 1) | (x == 5)], 0.0, atol=1e-12)
    assert (var[(x == 3) & (vertices[:, 1] > 0) & (vertices[:, 1] < 6)] > 1e-3).all()


@pytest.mark.parametrize(
    "mutate,match",
    [
        (lambda v, f, c: (v[:, :2], f, c), "vertices must have shape"),
        (lambda v, f, c: (v, f[:, :2], c), "faces must have shape"),
        (lambda v, f, c: (v, f[:0], c[:0]), "no faces"),
        (lambda v, f, c: (v, f.astype(float), c), "integer vertex indices"),
        (lambda v, f, c: (v, f, c[:-1]), "face_colors must have shape"),
        (lambda v, f, c: (np.where(np.arange(len(v))[:, None] == 3, np.nan, v), f, c), "vertex 3 of vertices has a NaN"),
        (lambda v, f, c: (v, np.where(f == 0, len(v), f), c), "indices span"),
        (lambda v, f, c: (v, f, c * 255), r"in \[0, 1\]"),
    ],
)
def test_bad_inputs_raise_segmentation_error(mutate, match):
    vertices, faces = _grid(3, 3, lambda x, y: 0.0 * x)
    colors = _colors(len(faces), (0.5, 0.5, 0.5))
    with pytest.raises(InputError, match=match):
        segment_planes(*mutate(vertices, faces, colors))


def test_plane_is_the_area_weighted_least_squares_fit_of_the_surface():
    vertices, faces = _grid(8, 6, lambda x, y: 0.1 * x - 0.05 * y + 3.0, noise=0.05, seed=9)
    seg = segment_planes(vertices, faces, _colors(len(faces), (0.5, 0.5, 0.5)), SegmentationParams(tau_d=5.0))
    assert seg.n_segments == 1
    # independent surface moments: the edge-midpoint rule integrates quadratics exactly on a triangle
    tri = vertices[faces]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    mids = (tri + np.roll(tri, -1, axis=1)) / 2.0
    w = np.repeat(area / 3.0, 3)
    pts = mids.reshape(-1, 3)
    mean = (w[:, None] * pts).sum(0) / w.sum()
    cov = ((w[:, None] * (pts - mean)).T @ (pts - mean)) / w.sum()
    normal = np.linalg.eigh(cov)[1][:, 0]
    normal *= np.sign(normal[2])
    np.testing.assert_allclose(seg.normal[0], normal, atol=1e-9)
    np.testing.assert_allclose(seg.centroid[0], mean, atol=1e-9)
    assert abs(seg.offset[0] + normal @ mean) < 1e-9
    assert np.isclose(seg.area[0], area.sum())
