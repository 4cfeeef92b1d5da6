"""Mesh I/O: SUM tile, format round trips, colours, triangulation, degenerate faces, bad inputs, writers."""

import dataclasses
import warnings
from pathlib import Path

import numpy as np
import pytest
import trimesh
from trimesh.exchange.ply import load_ply

from semplan_ops.core.labels import BUILDING, GROUND, VEGETATION, WATER, class_colors
from semplan_ops.core.mesh_io import load_mesh, write_segmentation_ply
from semplan_ops.core.params import MeshParams
from semplan_ops.core.errors import InputError

SUM_TILE = Path("/work/shared/data/external/sum_tiny_test_c.ply")
if not SUM_TILE.exists():
    SUM_TILE = Path(__file__).resolve().parents[3] / "shared" / "data" / "external" / "sum_tiny_test_c.ply"


def _ply(path, vertices, polygons, vertex_extra="", face_extra="", vprops=(), fprops=()):
    """An ASCII PLY with optional extra vertex/face properties (values appended per row)."""
    head = ["ply", "format ascii 1.0", f"element vertex {len(vertices)}",
            "property double x", "property double y", "property double z", *[f"property {p}" for p in vprops],
            f"element face {len(polygons)}", "property list uchar int vertex_indices",
            *[f"property {p}" for p in fprops], "end_header"]
    rows = [" ".join(map(str, v)) + (f" {vertex_extra[i]}" if vertex_extra else "") for i, v in enumerate(vertices)]
    rows += [f"{len(p)} " + " ".join(map(str, p)) + (f" {face_extra[i]}" if face_extra else "")
             for i, p in enumerate(polygons)]
    path.write_text("\n".join(head + rows) + "\n")
    return path


SQUARE = [(0, 0, 0), (10, 0, 0), (10, 10, 0), (0, 10, 0), (20, 0, 0), (20, 10, 1)]


def _load_quiet(path, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return load_mesh(path, **kw)


def test_sum_tile_counts_labels_and_offset():
    m = load_mesh(SUM_TILE)
    assert m.vertices.shape == (1110, 3) and m.faces.shape == (1973, 3) and m.n_input_faces == 1973
    with open(SUM_TILE, "rb") as fh:
        raw = load_ply(fh, skip_materials=True)["metadata"]["_ply_raw"]
    xyz = np.column_stack([raw["vertex"]["data"][k].ravel() for k in "xyz"]).astype(np.float64)
    assert 7700 < m.origin[0] < 7760 and m.origin.dtype == np.float64
    assert np.abs(m.vertices).max() < 40  # stored relative to the origin
    assert np.array_equal(m.vertices + m.origin, xyz)  # no precision lost
    assert np.array_equal(m.faces, raw["face"]["data"]["vertex_indices"])
    lab = raw["face"]["data"]["label"].ravel()
    expected = np.where(lab == 5, GROUND, np.where(lab == 6, WATER, np.where(lab == -1, 0, lab)))
    assert np.array_equal(m.gt_labels, expected)
    assert set(np.unique(m.gt_labels)) <= {0, GROUND, VEGETATION, BUILDING, WATER}
    assert m.report["colour_source"] == "face"


def _colored_box():
    g = trimesh.creation.box((10.0, 20.0, 5.0))
    g.vertices += [500000.0, 6700000.0, 30.0]
    g.visual.vertex_colors = (np.arange(len(g.vertices) * 4).reshape(-1, 4) * 37 % 256).astype(np.uint8)
    return g


@pytest.mark.parametrize("name,kw", [("a.ply", {"encoding": "ascii"}), ("b.ply", {"encoding": "binary"}),
                                     ("c.obj", {}), ("d.off", {}), ("e.glb", {})])
def test_format_round_trip_keeps_vertices_faces_and_colours(tmp_path, name, kw):
    g = _colored_box()
    g.export(tmp_path / name, **kw)
    m = _load_quiet(tmp_path / name)
    assert np.array_equal(m.faces, g.faces)
    assert np.array_equal(m.vertices + m.origin, g.vertices)
    assert np.array_equal(m.origin, [500000.0, 6700000.0, 0.0])
    if not name.endswith(".off"):  # trimesh writes no OFF colours
        expected = g.visual.vertex_colors[g.faces][:, :, :3].mean(axis=1) / 255.0
        assert np.abs(m.face_colors - expected).max() < 1e-6


def test_obj_with_vertex_colours_and_negative_indices(tmp_path):
    p = tmp_path / "n.obj"
    p.write_text("v 0 0 0 1 0 0\nv 4 0 0 0 1 0\nv 0 4 0 0 0 1\nv 4 4 0 1 1 1\nf 1 2 3\nf -3/1/1 -1/2/2 -2/3/3\n")
    m = load_mesh(p)
    assert m.faces.tolist() == [[0, 1, 2], [1, 3, 2]]
    assert np.allclose(m.face_colors[1], [(0 + 1 + 0) / 3, (1 + 1 + 0) / 3, (0 + 1 + 1) / 3])


def test_vertex_colours_are_averaged_to_faces(tmp_path):
    rgb = ["255 0 0", "0 255 0", "0 0 255", "255 255 255", "0 0 0", "90 90 90"]
    p = _ply(tmp_path / "v.ply", SQUARE, [[0, 1, 2], [1, 4, 5]], vertex_extra=rgb,
             vprops=("uchar red", "uchar green", "uchar blue"))
    m = load_mesh(p)
    assert m.report["colour_source"].startswith("vertex")
    assert np.allclose(m.face_colors, [[1 / 3, 1 / 3, 1 / 3], [30 / 255, 115 / 255, 30 / 255]], atol=1e-6)


def test_off_with_face_colours(tmp_path):
    p = tmp_path / "c.off"
    p.write_text("OFF\n4 2 0\n0 0 0\n5 0 0\n5 5 0\n0 5 0\n3 0 1 2 255 0 0\n3 0 2 3 0 0 255\n")
    m = load_mesh(p)
    assert np.allclose(m.face_colors, [[1, 0, 0], [0, 0, 1]])


def test_missing_colours_warn_and_give_neutral_grey(tmp_path):
    p = _ply(tmp_path / "g.ply", SQUARE, [[0, 1, 2]])
    with pytest.warns(UserWarning, match="no face or vertex colours"):
        m = load_mesh(p)
    assert np.all(m.face_colors == 0.5)


def test_polygons_are_fan_triangulated_in_file_order(tmp_path):
    labels = ["3", "2", "1"]
    p = _ply(tmp_path / "q.ply", SQUARE, [[0, 1, 2, 3], [1, 4, 5], [1, 4, 5, 2]], face_extra=labels,
             fprops=("int label",))
    m = _load_quiet(p)
    assert m.faces.tolist() == [[0, 1, 2], [0, 2, 3], [1, 4, 5], [1, 4, 5], [1, 5, 2]]
    assert m.gt_labels.tolist() == [3, 3, 2, 1, 1]
    assert m.report["triangulated"] == 2 and m.n_input_faces == 5


def test_degenerate_faces_are_dropped_and_counted(tmp_path):
    verts = SQUARE + [(5, 0, 0)]  # vertex 6 lies on the edge 0-1: triangle (0, 6, 1) has zero area
    p = _ply(tmp_path / "d.ply", verts, [[0, 1, 2], [0, 0, 3], [0, 6, 1], [1, 4, 5]])
    m = _load_quiet(p)
    assert m.report["degenerate_dropped"] == 2
    assert m.faces.tolist() == [[0, 1, 2], [1, 4, 5]]
    assert m.input_face_index.tolist() == [0, 3]
    assert m.input_triangles().tolist() == [[0, 1, 2], [0, 0, 3], [0, 6, 1], [1, 4, 5]]
    stored_without = dataclasses.replace(m, dropped_faces=np.zeros((0, 3), dtype=np.int64))
    with pytest.raises(ValueError, match="store `dropped_faces`"):
        stored_without.input_triangles()


def test_face_helpers_on_a_known_triangle(tmp_path):
    p = _ply(tmp_path / "t.ply", [(1000, 2000, 0), (1004, 2000, 0), (1000, 2003, 0)], [[0, 1, 2]])
    m = _load_quiet(p)
    assert m.face_areas() == pytest.approx([6.0])
    assert np.allclose(m.face_normals(), [[0, 0, 1]])
    assert np.allclose(m.face_centroids() + m.origin, [[1004 / 3 + 2000 / 3, 2001, 0]])


BAD = {
    "missing": ("does not exist", lambda d: d / "nope.ply"),
    "directory": ("is a directory", lambda d: d),
    "suffix": ("unsupported mesh format", lambda d: _write(d / "m.stl", "solid x\nendsolid x\n")),
    "garbage": ("corrupt or truncated", lambda d: _write(d / "m.ply", "this is not a ply file\n")),
    "truncated": ("corrupt or truncated", lambda d: _truncated_binary(d / "m.ply")),
    "no faces": ("no faces", lambda d: _ply(d / "m.ply", SQUARE, [])),
    "nan": ("NaN or infinite", lambda d: _ply(d / "m.ply", SQUARE[:2] + [(float("nan"), 1, 1)], [[0, 1, 2]])),
    "bad index": ("vertex indices range", lambda d: _ply(d / "m.ply", SQUARE, [[0, 1, 9]])),
    "millimetres": ("looks like millimetres", lambda d: _ply(d / "m.ply", [(0, 0, 0), (90000, 0, 0), (0, 90000, 0)],
                                                              [[0, 1, 2]])),
    "degrees": ("looks like degrees or kilometres",
                lambda d: _ply(d / "m.ply", [(24.93, 60.16, 0), (24.931, 60.16, 0), (24.93, 60.161, 0)], [[0, 1, 2]])),
    "labels": ("out of SUM range", lambda d: _ply(d / "m.ply", SQUARE, [[0, 1, 2]], face_extra=["9"],
                                                 fprops=("int label",))),
    "off early end": ("file ends early", lambda d: _write(d / "m.off", "OFF\n3 1 0\n0 0 0\n1 0 0\n")),
}


def _write(path, text):
    path.write_text(text)
    return path


def _truncated_binary(path):
    g = trimesh.creation.box((10.0, 10.0, 10.0))
    data = g.export(file_type="ply", encoding="binary")
    path.write_bytes(data[: len(data) - 40])
    return path


@pytest.mark.parametrize("case", list(BAD))
def test_bad_input_gives_a_clear_mesh_error(tmp_path, case):
    match, make = BAD[case]
    path = make(tmp_path)
    with pytest.raises(InputError, match=match) as info:
        _load_quiet(path)
    assert str(path) in str(info.value)
    assert isinstance(info.value, ValueError)


def test_extent_limits_follow_mesh_params(tmp_path):
    p = _ply(tmp_path / "s.ply", SQUARE, [[0, 1, 2]])
    with pytest.raises(InputError, match="max_extent_m = 5"):
        _load_quiet(p, params=MeshParams(min_extent_m=0.5, max_extent_m=5.0))


def test_segmentation_ply_round_trip_keeps_input_order_and_frame(tmp_path):
    verts = [(x + 380000.0, y + 6670000.0, z) for x, y, z in SQUARE] + [(380005.0, 6670000.0, 0)]
    src = _ply(tmp_path / "in.ply", verts, [[0, 1, 2, 3], [0, 6, 1], [1, 4, 5]])
    m = _load_quiet(src)
    assert m.n_input_faces == 4 and len(m.faces) == 3
    labels = np.array([BUILDING, GROUND, VEGETATION], dtype=np.int8)
    out = write_segmentation_ply(tmp_path / "seg.ply", m, labels)
    back = load_mesh(out)
    assert back.n_input_faces == 4 and back.report["degenerate_dropped"] == 1
    assert np.array_equal(back.faces, m.faces) and np.array_equal(back.gt_labels, labels)
    assert np.array_equal(back.vertices + back.origin, np.array(verts, dtype=np.float64))
    assert np.allclose(back.face_colors * 255, class_colors(labels))
    tm = trimesh.load(out, process=False)  # a generic reader sees every input triangle
    assert len(tm.faces) == 4 and len(tm.vertices) == 7


def test_segmentation_writer_rejects_wrong_label_count_and_keeps_old_file(tmp_path):
    m = _load_quiet(_ply(tmp_path / "in.ply", SQUARE, [[0, 1, 2]]))
    out = write_segmentation_ply(tmp_path / "seg.ply", m, np.array([GROUND]))
    before = out.read_bytes()
    with pytest.raises(ValueError, match="one label per kept face"):
        write_segmentation_ply(out, m, np.array([GROUND, GROUND]))
    assert out.read_bytes() == before
    assert list(tmp_path.glob(".seg.ply.*")) == []


def test_textured_obj_gets_colours_from_its_texture(tmp_path):
    from PIL import Image

    g = trimesh.creation.box((10.0, 20.0, 5.0))
    g.visual = trimesh.visual.TextureVisuals(uv=np.full((len(g.vertices), 2), 0.25),
                                             image=Image.new("RGB", (8, 8), (200, 40, 10)))
    g.export(tmp_path / "t.obj")
    m = load_mesh(tmp_path / "t.obj")
    assert m.report["colour_source"].startswith("material/texture")
    assert np.allclose(m.face_colors, np.array([200, 40, 10]) / 255.0, atol=1e-6)


def _binary_mixed_ply(path, polygons, labels, truncate=0):
    hdr = ("ply\nformat binary_little_endian 1.0\nelement vertex 6\nproperty double x\nproperty double y\n"
           "property double z\nelement face 3\nproperty list uchar int vertex_indices\nproperty uchar red\n"
           "property uchar green\nproperty uchar blue\nproperty int label\nend_header\n")
    body = np.array(SQUARE, dtype="<f8").tobytes()
    for poly, lab in zip(polygons, labels):
        body += bytes([len(poly)]) + np.array(poly, "<i4").tobytes() + bytes([10, 20, 30]) + \
            np.array([lab], "<i4").tobytes()
    path.write_bytes(hdr.encode() + body[:len(body) - truncate])
    return path


def test_binary_ply_with_mixed_polygon_sizes(tmp_path):
    polys = [[0, 1, 2, 3], [1, 4, 5], [1, 4, 5, 2]]
    m = load_mesh(_binary_mixed_ply(tmp_path / "m.ply", polys, [3, 2, 1]))
    assert m.faces.tolist() == [[0, 1, 2], [0, 2, 3], [1, 4, 5], [1, 4, 5], [1, 5, 2]]
    assert m.gt_labels.tolist() == [3, 3, 2, 1, 1]
    assert np.allclose(m.face_colors * 255, [10, 20, 30])
    with pytest.raises(InputError, match="data ends before its 3 records"):
        load_mesh(_binary_mixed_ply(tmp_path / "t.ply", polys, [3, 2, 1], truncate=10))
