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
#: The hand-made meshes here are smaller than a site: lift the minimum face count.
TINY = MeshParams(min_faces=1)


def _load_quiet(path, params=TINY):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return load_mesh(path, params)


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
    assert m.colour_source == "texture (Tile_+1990_+2690_0.jpg)"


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
    m = load_mesh(p, TINY)
    assert m.faces.tolist() == [[0, 1, 2], [1, 3, 2]]
    assert np.allclose(m.face_colors[1], [(0 + 1 + 0) / 3, (1 + 1 + 0) / 3, (0 + 1 + 1) / 3])


def test_vertex_colours_are_averaged_to_faces(tmp_path):
    rgb = ["255 0 0", "0 255 0", "0 0 255", "255 255 255", "0 0 0", "90 90 90"]
    p = _ply(tmp_path / "v.ply", SQUARE, [[0, 1, 2], [1, 4, 5]], vertex_extra=rgb,
             vprops=("uchar red", "uchar green", "uchar blue"))
    m = load_mesh(p, TINY)
    assert m.report["colour_source"].startswith("vertex")
    assert np.allclose(m.face_colors, [[1 / 3, 1 / 3, 1 / 3], [30 / 255, 115 / 255, 30 / 255]], atol=1e-6)


def test_off_with_face_colours(tmp_path):
    p = tmp_path / "c.off"
    p.write_text("OFF\n4 2 0\n0 0 0\n5 0 0\n5 5 0\n0 5 0\n3 0 1 2 255 0 0\n3 0 2 3 0 0 255\n")
    m = load_mesh(p, TINY)
    assert np.allclose(m.face_colors, [[1, 0, 0], [0, 0, 1]])


def test_missing_colours_warn_and_give_neutral_grey(tmp_path):
    p = _ply(tmp_path / "g.ply", SQUARE, [[0, 1, 2]])
    with pytest.warns(UserWarning, match="no usable texture, face or vertex colours"):
        m = load_mesh(p, TINY)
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
    "garbage": ("not a PLY file", lambda d: _write(d / "m.ply", "this is not a ply file\n")),
    "truncated": ("declares 12 'face' records but the file holds 8", lambda d: _truncated_binary(d / "m.ply")),
    "no faces": ("no faces", lambda d: _ply(d / "m.ply", SQUARE, [])),
    "nan": ("NaN or infinite", lambda d: _ply(d / "m.ply", SQUARE[:2] + [(float("nan"), 1, 1)], [[0, 1, 2]])),
    "bad index": ("reference vertex indices \\[0, 9\\] but the file declares 6 vertices",
                  lambda d: _ply(d / "m.ply", SQUARE, [[0, 1, 9]])),
    "millimetres": ("looks like millimetres", lambda d: _ply(d / "m.ply", [(0, 0, 0), (90000, 0, 0), (0, 90000, 0)],
                                                              [[0, 1, 2]])),
    "degrees": ("looks like degrees or kilometres",
                lambda d: _ply(d / "m.ply", [(24.93, 60.16, 0), (24.931, 60.16, 0), (24.93, 60.161, 0)], [[0, 1, 2]])),
    "off early end": ("declares 3 vertices but the file holds 2",
                      lambda d: _write(d / "m.off", "OFF\n3 1 0\n0 0 0\n1 0 0\n")),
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
        _load_quiet(p, MeshParams(min_extent_m=0.5, max_extent_m=5.0, min_faces=1))


def test_segmentation_ply_round_trip_keeps_input_order_and_frame(tmp_path):
    verts = [(x + 380000.0, y + 6670000.0, z) for x, y, z in SQUARE] + [(380005.0, 6670000.0, 0)]
    src = _ply(tmp_path / "in.ply", verts, [[0, 1, 2, 3], [0, 6, 1], [1, 4, 5]])
    m = _load_quiet(src)
    assert m.n_input_faces == 4 and len(m.faces) == 3
    labels = np.array([BUILDING, GROUND, VEGETATION], dtype=np.int8)
    out = write_segmentation_ply(tmp_path / "seg.ply", m, labels)
    back = load_mesh(out, TINY)
    assert back.n_input_faces == 4 and back.report["degenerate_dropped"] == 1
    assert np.array_equal(back.faces, m.faces) and np.array_equal(back.gt_labels, labels)
    assert np.array_equal(back.vertices + back.origin, np.array(verts, dtype=np.float64))
    # Its colours are a label legend (one per label), not photographed colour: not read as face colour.
    assert back.report["face_rgb_ignored"].startswith("label display colours")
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
    m = load_mesh(tmp_path / "t.obj", TINY)
    assert m.colour_source == "texture (material_0.png)"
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
    m = load_mesh(_binary_mixed_ply(tmp_path / "m.ply", polys, [3, 2, 1]), TINY)
    assert m.faces.tolist() == [[0, 1, 2], [0, 2, 3], [1, 4, 5], [1, 4, 5], [1, 5, 2]]
    assert m.gt_labels.tolist() == [3, 3, 2, 1, 1]
    assert np.allclose(m.face_colors * 255, [10, 20, 30])
    with pytest.raises(InputError, match="declares 3 'face' records but the file holds 2"):
        load_mesh(_binary_mixed_ply(tmp_path / "t.ply", polys, [3, 2, 1], truncate=10), TINY)


# --------------------------------------------------------------------------------------------------
# Texture colours (issue 15)

SUM_README_MEANS = {GROUND: (180, 174, 169), VEGETATION: (80, 91, 72), BUILDING: (185, 180, 178)}


def test_sum_tile_texture_colours_match_the_readme():
    """Mean texture colour per class (plain face mean, as the README's figures) within 10 levels."""
    m = load_mesh(SUM_TILE)
    for code, expected in SUM_README_MEANS.items():
        mean = m.face_colors[m.gt_labels == code].mean(axis=0) * 255.0
        assert np.abs(mean - expected).max() <= 10.0, (code, mean.round(1), expected)


def _quadrant_image(size=64):
    """A texture of four colours: bottom-left red, bottom-right green, top-left blue, top-right white
    (v measured from the bottom)."""
    img = np.zeros((size, size, 3), dtype=np.uint8)
    h = size // 2
    img[h:, :h] = (220, 30, 30)    # rows h.. are the bottom half
    img[h:, h:] = (30, 200, 40)
    img[:h, :h] = (20, 40, 210)
    img[:h, h:] = (250, 250, 250)
    return img


QUADRANTS = {(0, 0): (220, 30, 30), (1, 0): (30, 200, 40), (0, 1): (20, 40, 210), (1, 1): (250, 250, 250)}


def _textured_grid_obj(tmp_path, texture_name="tex.png", write_texture=True):
    """A 4 x 4-quad OBJ (32 triangles); the triangles of quad (i, j) map into texture quadrant
    (i // 2, j // 2) with corner UVs inside it. Returns the path and each triangle's expected colour."""
    from PIL import Image

    uv_lines, expected = [], []
    verts = [f"v {i * 10.0} {j * 10.0} 0" for j in range(5) for i in range(5)]
    lines = ["mtllib grid.mtl"] + verts
    faces = []
    for j in range(4):
        for i in range(4):
            qi, qj = i // 2, j // 2
            u0, v0 = 0.5 * qi + 0.05, 0.5 * qj + 0.05
            base = len(uv_lines)
            uv_lines += [f"vt {u0} {v0}", f"vt {u0 + 0.4} {v0}", f"vt {u0 + 0.4} {v0 + 0.4}", f"vt {u0} {v0 + 0.4}"]
            a, b, c, d = j * 5 + i + 1, j * 5 + i + 2, (j + 1) * 5 + i + 2, (j + 1) * 5 + i + 1
            t = [base + k + 1 for k in range(4)]
            faces += [f"f {a}/{t[0]} {b}/{t[1]} {c}/{t[2]}", f"f {a}/{t[0]} {c}/{t[2]} {d}/{t[3]}"]
            expected += [QUADRANTS[(qi, qj)]] * 2
    (tmp_path / "grid.obj").write_text("\n".join(lines + uv_lines + ["usemtl photo"] + faces) + "\n")
    (tmp_path / "grid.mtl").write_text(f"newmtl photo\nKd 0.8 0.8 0.8\nmap_Kd {texture_name}\n")
    if write_texture:
        Image.fromarray(_quadrant_image()).save(tmp_path / texture_name)
    return tmp_path / "grid.obj", np.array(expected, dtype=np.float64) / 255.0


def test_obj_with_map_kd_gives_the_texture_colours_per_face(tmp_path):
    path, expected = _textured_grid_obj(tmp_path)
    m = load_mesh(path)
    assert m.colour_source == "texture (tex.png)"
    assert len(m.faces) == 32
    assert np.abs(m.face_colors - expected).max() < 1.5 / 255


def test_obj_with_missing_map_kd_warns_once_and_uses_the_material_colour(tmp_path):
    path, _ = _textured_grid_obj(tmp_path, texture_name="gone.png", write_texture=False)
    with pytest.warns(UserWarning) as record:
        m = load_mesh(path)
    assert len(record) == 1 and "gone.png" in str(record[0].message)
    assert m.colour_source == "material Kd" and np.allclose(m.face_colors, 0.8)


def _textured_ply(path, texture="atlas.jpg", binary=False):
    """A SUM-style PLY of 8 x 8 quads as 128 triangles: per-face label, real (non-legend) per-face RGB,
    texcoord into a quadrant atlas by quad position, texnumber 0. Returns path, per-face RGB, expected."""
    n = 8
    verts = [(i * 5.0, j * 5.0, 0.0) for j in range(n + 1) for i in range(n + 1)]
    faces, uvs, rgb, expected = [], [], [], []
    rng = np.random.default_rng(3)
    for j in range(n):
        for i in range(n):
            qi, qj = int(i >= n // 2), int(j >= n // 2)
            u0, v0 = 0.5 * qi + 0.1, 0.5 * qj + 0.1
            a, b, c, d = j * (n + 1) + i, j * (n + 1) + i + 1, (j + 1) * (n + 1) + i + 1, (j + 1) * (n + 1) + i
            for tri, tuv in (((a, b, c), (u0, v0, u0 + .3, v0, u0 + .3, v0 + .3)),
                             ((a, c, d), (u0, v0, u0 + .3, v0 + .3, u0, v0 + .3))):
                faces.append(tri)
                uvs.append(tuv)
                rgb.append(rng.integers(0, 256, 3))
                expected.append(QUADRANTS[(qi, qj)])
    labels = [1 + (k % 3) for k in range(len(faces))]
    head = ["ply", "format ascii 1.0", f"comment TextureFile {texture}", f"element vertex {len(verts)}",
            "property double x", "property double y", "property double z", f"element face {len(faces)}",
            "property list uchar int vertex_indices", "property int label", "property uchar red",
            "property uchar green", "property uchar blue", "property list uchar float texcoord",
            "property int texnumber", "end_header"]
    rows = [f"{x} {y} {z}" for x, y, z in verts]
    rows += [f"3 {f[0]} {f[1]} {f[2]} {lab} {c[0]} {c[1]} {c[2]} 6 {' '.join(f'{t:.4f}' for t in uv)} 0"
             for f, lab, c, uv in zip(faces, labels, rgb, uvs)]
    path.write_text("\n".join(head + rows) + "\n")
    return path, np.array(rgb, dtype=np.float64) / 255.0, np.array(expected, dtype=np.float64) / 255.0


def test_textured_ply_reads_its_atlas(tmp_path):
    from PIL import Image

    Image.fromarray(_quadrant_image(256)).save(tmp_path / "atlas.png")
    path, _, expected = _textured_ply(tmp_path / "t.ply", texture="atlas.png")
    m = load_mesh(path)
    assert m.colour_source == "texture (atlas.png)"
    assert np.abs(m.face_colors - expected).max() < 1.5 / 255


def test_textured_ply_with_missing_jpeg_warns_once_and_falls_back(tmp_path):
    path, rgb, _ = _textured_ply(tmp_path / "t.ply", texture="atlas.jpg")
    with pytest.warns(UserWarning) as record:
        m = load_mesh(path)
    assert len(record) == 1
    assert "atlas.jpg" in str(record[0].message) and "face" in str(record[0].message)
    assert m.colour_source == "face"
    assert np.allclose(m.face_colors, rgb, atol=1e-6)


def test_sum_label_display_colours_are_not_photo_colours(tmp_path):
    """Without its atlas, the SUM tile's per-face RGB (one colour per label) are not read as colours."""
    text = SUM_TILE.read_text().replace("comment TextureFile", "comment NoTexture")
    (tmp_path / "sum.ply").write_text(text)
    with pytest.warns(UserWarning, match="neutral grey"):
        m = load_mesh(tmp_path / "sum.ply")
    assert m.report["face_rgb_ignored"].startswith("label display colours")
    assert np.all(m.face_colors == 0.5)


def test_glb_base_color_texture_is_sampled_per_face(tmp_path):
    from PIL import Image

    g = trimesh.creation.box((10.0, 20.0, 5.0))
    uv = np.where(g.vertices[:, :1] > 0, [[0.75, 0.25]], [[0.25, 0.75]])  # +x: bottom-right, -x: top-left
    g.visual = trimesh.visual.TextureVisuals(uv=uv, image=Image.fromarray(_quadrant_image()))
    g.export(tmp_path / "b.glb")
    m = load_mesh(tmp_path / "b.glb", TINY)
    assert m.colour_source.startswith("texture")
    side = g.vertices[g.faces][:, :, 0]
    plus, minus = (side > 0).all(axis=1), (side < 0).all(axis=1)
    assert np.allclose(m.face_colors[plus], np.array(QUADRANTS[(1, 0)]) / 255, atol=1.5 / 255)
    assert np.allclose(m.face_colors[minus], np.array(QUADRANTS[(0, 1)]) / 255, atol=1.5 / 255)


# --------------------------------------------------------------------------------------------------
# Files that do not match their header, labels, size (issue 13)


def _grid_mesh(n=6):
    g = trimesh.creation.box((10.0, 20.0, 5.0))
    return g.subdivide().subdivide() if n else g


def _cut_text(path, keep_lines):
    lines = path.read_text().splitlines()
    path.write_text("\n".join(lines[:keep_lines]) + "\n")
    return path


def test_truncated_ascii_ply_is_refused_with_counts(tmp_path):
    g = _grid_mesh()
    g.export(tmp_path / "a.ply", encoding="ascii")
    n_header = (tmp_path / "a.ply").read_text().splitlines().index("end_header") + 1
    _cut_text(tmp_path / "a.ply", n_header + len(g.vertices) + 10)
    total = len(g.vertices) + len(g.faces)
    with pytest.raises(InputError, match=f"declares {total} records .* holds {len(g.vertices) + 10}"):
        load_mesh(tmp_path / "a.ply")


def test_ascii_ply_with_more_rows_than_declared_is_refused(tmp_path):
    g = _grid_mesh()
    g.export(tmp_path / "a.ply", encoding="ascii")
    p = tmp_path / "a.ply"
    p.write_text(p.read_text() + "3 0 1 2\n")
    with pytest.raises(InputError, match="holds %d" % (len(g.vertices) + len(g.faces) + 1)):
        load_mesh(p)


def test_truncated_binary_ply_is_refused_with_counts(tmp_path):
    g = _grid_mesh()
    data = g.export(file_type="ply", encoding="binary")
    (tmp_path / "b.ply").write_bytes(data[:-13 * 5 - 2])  # 13-byte face records: 6 records lost
    with pytest.raises(InputError, match=f"declares {len(g.faces)} 'face' records but the file holds {len(g.faces) - 6}"):
        load_mesh(tmp_path / "b.ply")


def test_truncated_obj_is_refused(tmp_path):
    g = _grid_mesh()
    g.export(tmp_path / "m.obj")
    p = tmp_path / "m.obj"
    text = p.read_text().rstrip("\n")
    p.write_text(text[: text.rindex(" ")])  # the last face line loses its third vertex
    with pytest.raises(InputError, match="has 2 vertices \\(a face needs 3\\)"):
        load_mesh(p)


def test_obj_face_referencing_a_missing_vertex_is_refused(tmp_path):
    g = _grid_mesh()
    g.export(tmp_path / "m.obj")
    p = tmp_path / "m.obj"
    p.write_text(p.read_text() + f"f 1 2 {len(g.vertices) + 5}\n")
    with pytest.raises(InputError, match=f"references vertex {len(g.vertices) + 5} but the file declares "
                                         f"{len(g.vertices)} vertices"):
        load_mesh(p)


def test_truncated_off_is_refused_with_counts(tmp_path):
    g = _grid_mesh()
    g.export(tmp_path / "m.off")
    _cut_text(tmp_path / "m.off", 2 + len(g.vertices) + 7)
    with pytest.raises(InputError, match=f"declares {len(g.faces)} faces but the file holds 7"):
        load_mesh(tmp_path / "m.off")


def test_truncated_glb_is_refused_with_counts(tmp_path):
    g = _grid_mesh()
    data = g.export(file_type="glb")
    (tmp_path / "m.glb").write_bytes(data[:-100])
    with pytest.raises(InputError, match=f"declares {len(data)} bytes but the file holds {len(data) - 100}"):
        load_mesh(tmp_path / "m.glb")


def test_ply_face_referencing_a_missing_vertex_is_refused(tmp_path):
    p = _ply(tmp_path / "m.ply", SQUARE, [[0, 1, 2], [0, 2, 7]])
    with pytest.raises(InputError, match="but the file declares 6 vertices"):
        _load_quiet(p)


def test_labels_outside_sum_range_are_warned_and_ignored(tmp_path):
    p = _ply(tmp_path / "m.ply", SQUARE, [[0, 1, 2], [1, 4, 5], [0, 2, 3]], face_extra=["9", "3", "-7"],
             fprops=("int label",))
    with pytest.warns(UserWarning, match=r"2 faces have ground-truth labels outside SUM's \[-1, 6\] \(values \[-7, 9\]\)"):
        m = load_mesh(p, TINY)
    assert m.gt_labels.tolist() == [0, BUILDING, 0] and m.report["labels_out_of_range"] == 2


def test_mesh_too_small_to_plan_is_refused(tmp_path):
    p = _ply(tmp_path / "two.ply", SQUARE, [[0, 1, 2], [0, 2, 3]], face_extra=["100 100 100"] * 2,
             fprops=("uchar red", "uchar green", "uchar blue"))
    with pytest.raises(InputError, match="2 usable triangles .* min_faces = 20"):
        load_mesh(p)
