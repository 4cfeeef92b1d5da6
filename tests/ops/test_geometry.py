"""Tests of the shared mesh geometry helpers (semplan_ops.core.geometry) and atomic writes (core.fileio)."""

import os
import time
import tomllib

import numpy as np
import pytest
import trimesh

from semplan_ops.core.errors import InputError
from semplan_ops.core.fileio import atomic_write, atomic_write_bytes, write_site_toml
from semplan_ops.core.geometry import (check_faces, check_mesh_arrays, check_per_face, face_adjacency_csr,
                                       face_adjacency_pairs, face_areas, face_areas_normals, face_centroids,
                                       face_normals, plane_axes)
from semplan_ops.synthetic.generator import building_scene


def test_face_quantities_match_trimesh():
    site = building_scene("gable", 1)
    mesh = trimesh.Trimesh(site.vertices, site.faces, process=False)
    np.testing.assert_allclose(face_areas(site.vertices, site.faces), mesh.area_faces, rtol=1e-12)
    np.testing.assert_allclose(face_normals(site.vertices, site.faces), mesh.face_normals, atol=1e-12)
    np.testing.assert_allclose(face_centroids(site.vertices, site.faces), mesh.triangles_center, atol=1e-12)


def test_zero_area_face_gets_a_zero_normal():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [2, 0, 0]], float)
    area, normal = face_areas_normals(v, np.array([[0, 1, 2], [0, 1, 3]]))
    np.testing.assert_allclose(area, [0.5, 0.0])
    np.testing.assert_allclose(normal, [[0, 0, 1], [0, 0, 0]])


def test_face_adjacency_matches_trimesh_and_names_the_opposite_vertex():
    site = building_scene("gable", 0)
    vertices, faces = site.vertices, site.faces
    indptr, nbr, opp = face_adjacency_csr(faces, len(vertices))
    src = np.repeat(np.arange(len(faces)), np.diff(indptr))
    mine = {tuple(sorted(p)) for p in zip(src.tolist(), nbr.tolist())}
    ref = {tuple(sorted(p)) for p in trimesh.Trimesh(vertices, faces, process=False).face_adjacency.tolist()}
    assert mine == ref and len(src) == 2 * len(ref)
    # the opposite vertex belongs to the neighbour and not to the face itself
    assert (faces[nbr] == opp[:, None]).any(1).all()
    assert not (faces[src] == opp[:, None]).any(1).any()
    pairs = {tuple(sorted(p)) for p in face_adjacency_pairs(faces).tolist()}
    assert pairs == ref


def test_non_manifold_edge_connects_all_its_faces():
    vertices = np.array([[0, 0, 0], [1, 0, 0], [0.5, 1, 0], [0.5, -1, 0], [0.5, 0, 1]], float)
    faces = np.array([[0, 1, 2], [1, 0, 3], [0, 1, 4]])
    indptr, nbr, opp = face_adjacency_csr(faces, 5)
    assert np.diff(indptr).tolist() == [2, 2, 2]
    assert sorted(nbr[indptr[0]:indptr[1]].tolist()) == [1, 2] and sorted(opp[indptr[0]:indptr[1]].tolist()) == [3, 4]
    # the pair list chains the three faces of the edge
    assert face_adjacency_pairs(faces).tolist() == [[0, 1], [1, 2]]


def test_weld_joins_faces_split_at_a_seam():
    # two triangles sharing an edge geometrically, but with duplicated vertices (a texture seam)
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 0, 0.0004], [0, 1, 0], [1, 1, 0]], float)
    f = np.array([[0, 1, 2], [3, 5, 4]])
    assert len(face_adjacency_pairs(f)) == 0
    assert face_adjacency_pairs(f, v, weld_m=1e-3).tolist() == [[0, 1]]
    with pytest.raises(InputError, match="needs the vertices"):
        face_adjacency_pairs(f, weld_m=1e-3)


@pytest.mark.parametrize("n", [[0, 0, 1], [0, 0, -1], [0.1, 0.2, 0.97], [1, 0, 0], [0.6, -0.8, 0], [0.3, 0.4, -0.5]])
def test_plane_axes_right_handed_and_in_plane(n):
    n = np.asarray(n, float) / np.linalg.norm(n)
    u, v = plane_axes(n)
    assert u.shape == (3,) and v.shape == (3,)
    np.testing.assert_allclose([u @ u, v @ v, u @ n, v @ n, u @ v], [1, 1, 0, 0, 0], atol=1e-12)
    np.testing.assert_allclose(np.cross(u, v), n, atol=1e-12)
    if abs(n[2]) <= 0.9:
        assert abs(u[2]) < 1e-12  # steep planes: u horizontal
    else:
        assert u[0] > 0.9  # near-horizontal planes: u ~ east


def test_plane_axes_ground_is_east_north():
    u, v = plane_axes(np.array([[0, 0, 1.0], [0, 0, -1.0]]))
    np.testing.assert_allclose(u, [[1, 0, 0], [1, 0, 0]])
    np.testing.assert_allclose(v, [[0, 1, 0], [0, -1, 0]])


def test_plane_axes_batched_equals_single():
    normals = np.array([[0, 0, 1], [1, 0, 0], [0.6, 0, 0.8]], float)
    u, v = plane_axes(normals)
    for i, n in enumerate(normals):
        np.testing.assert_allclose(plane_axes(n)[0], u[i])
        np.testing.assert_allclose(plane_axes(n)[1], v[i])


def test_mesh_array_checks_name_the_array():
    v = np.zeros((4, 3))
    f = np.array([[0, 1, 2]])
    out_v, out_f = check_mesh_arrays(v.astype(np.float32), f.astype(np.int32), "demo")
    assert out_v.dtype == np.float64 and out_f.dtype == np.int64
    with pytest.raises(InputError, match=r"demo: vertices must have shape \(V, 3\)"):
        check_mesh_arrays(v[:, :2], f, "demo")
    with pytest.raises(InputError, match="vertex 2 of vertices has a NaN"):
        check_mesh_arrays(np.where(np.arange(4)[:, None] == 2, np.inf, v), f, "demo")
    with pytest.raises(InputError, match=r"face indices span \[0, 4\]"):
        check_mesh_arrays(v, f + np.array([0, 0, 2]), "demo")
    with pytest.raises(InputError, match="integer vertex indices"):
        check_faces(f.astype(float), 4, "demo")
    with pytest.raises(InputError, match="no faces"):
        check_faces(f[:0], 4, "demo", allow_empty=False)
    with pytest.raises(InputError, match=r"demo: face_labels must have shape \(F,\)"):
        check_per_face(np.zeros(2), 1, "demo", "face_labels")


def test_atomic_write_replaces_and_leaves_nothing_on_error(tmp_path):
    target = tmp_path / "sub" / "a.bin"
    atomic_write_bytes(target, b"one")
    assert target.read_bytes() == b"one" and oct(target.stat().st_mode & 0o777) == "0o644"

    def broken(fh):
        fh.write(b"half")
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError):
        atomic_write(target, broken)
    assert target.read_bytes() == b"one"
    assert sorted(p.name for p in target.parent.iterdir()) == ["a.bin"]


def test_atomic_write_sweeps_only_stale_temporaries(tmp_path):
    stale, fresh = tmp_path / ".a.bin.old1.tmp", tmp_path / ".a.bin.new1.tmp"
    stale.write_bytes(b"x")
    fresh.write_bytes(b"y")
    old = time.time() - 2 * 3600
    os.utime(stale, (old, old))
    atomic_write_bytes(tmp_path / "a.bin", b"z")
    assert not stale.exists() and fresh.exists()


def test_write_site_toml_round_trips(tmp_path):
    path = write_site_toml(tmp_path / "site.toml", {"name": "x", "origin_lat": 47.5, "crs": "EPSG:32632"}, "made by a test")
    text = path.read_text(encoding="utf-8")
    assert text.startswith("# made by a test\n")
    assert tomllib.loads(text) == {"site": {"name": "x", "origin_lat": 47.5, "crs": "EPSG:32632"}}


def test_triangles_in_convex_polygons_equals_the_area_of_the_union_inside_them():
    import shapely

    from semplan_ops.core.geometry import triangles_in_convex_polygons
    from semplan_ops.targets.outlines import alpha_triangles

    rng = np.random.default_rng(0)
    tris = alpha_triangles(rng.uniform(0, 30, (3000, 2)), 1.5)  # an alpha shape's cells: no overlaps
    polys = []
    for k in range(40):
        ang = np.sort(rng.uniform(0, 2 * np.pi, int(rng.integers(3, 9))))
        ring = np.asarray(shapely.convex_hull(shapely.multipoints(
            rng.uniform(0, 30, 2) + rng.uniform(1, 8) * np.c_[np.cos(ang), np.sin(ang)])).exterior.coords)[:-1]
        polys.append(ring if k % 2 else ring[::-1])  # both orientations
    polys += [np.array([[0, 0], [30, 0], [30, 30], [0, 30.0]]), np.array([[40, 40], [45, 40], [45, 45.0]])]
    got = triangles_in_convex_polygons(tris, polys)
    alpha = shapely.coverage_union_all(shapely.polygons(tris))
    want = shapely.area(shapely.intersection(np.array([shapely.Polygon(p) for p in polys]), alpha))
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9)
    assert got[-1] == 0.0 and 0 < got[-2] < 900
    assert triangles_in_convex_polygons(np.zeros((0, 3, 2)), polys[:2]).tolist() == [0.0, 0.0]
