"""Proxy-mesh input and output: loading with validation (PLY, OBJ, OFF, GLB/GLTF, SUM-format PLY) and
atomic writers for labelled meshes, segmentation results and building polygons.

All loaded arrays are in the LOCAL frame: input coordinates minus a float64 `origin` (bounding-box centre
in x, y rounded to whole metres; z 0, or the rounded minimum z when that is beyond +-1000 m), so large
projected offsets (UTM) lose no precision and heights stay absolute for ordinary sites.
"""

from __future__ import annotations

import io
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numba
import numpy as np
from PIL import Image

from semplan_ops.core import geometry
from semplan_ops.core.fileio import atomic_write_bytes
from semplan_ops.core.labels import SUM_BOAT, class_colors, fold_sum_labels
from semplan_ops.core.texture import mip_pyramid, texture_face_colors
from semplan_ops.core.params import MeshParams
from semplan_ops.core.errors import InputError
from semplan_ops.core.fileio import write_site_toml  # noqa: F401  (moved to core.fileio; synthetic imports it here until it switches)

#: File suffixes load_mesh reads.
SUPPORTED_SUFFIXES: tuple[str, ...] = (".ply", ".obj", ".off", ".glb", ".gltf")
# Triangles with less area than this (m^2, in the local frame) are degenerate.
_MIN_AREA_M2 = 1e-10
_NEUTRAL_GREY = 0.5


@dataclass
class ProxyMesh:
    """A validated triangle mesh in the LOCAL frame.

    vertices (V,3) float64 = input coordinates - origin (metres); faces (F,3) int64 into vertices (all
    input vertices are kept, so indices are the input's); face_colors (F,3) float32 RGB in [0, 1];
    origin (3,) float64; gt_labels (F,) int8 planner codes (SUM labels folded) or None;
    input_face_index (F,) int64 index of each kept triangle in the input's triangulated face list
    (polygons fan-triangulated in file order); n_input_faces = length of that list; dropped_faces (D,3)
    int64 the degenerate triangles removed (vertex indices as in `faces`); report: counts and sources
    (`colour_source`: where face_colors come from, e.g. "texture (Tile_+1990_+2690_0.jpg)")."""

    vertices: np.ndarray
    faces: np.ndarray
    face_colors: np.ndarray
    origin: np.ndarray
    gt_labels: np.ndarray | None
    input_face_index: np.ndarray
    n_input_faces: int
    dropped_faces: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), dtype=np.int64))
    report: dict = field(default_factory=dict)

    @property
    def colour_source(self) -> str:
        """Where face_colors come from: texture (file names), face, vertex, material, or none."""
        return str(self.report.get("colour_source", "unknown"))

    def face_areas(self) -> np.ndarray:
        """Triangle areas (F,) m^2."""
        return geometry.face_areas(self.vertices, self.faces)

    def face_normals(self) -> np.ndarray:
        """Unit face normals (F,3), right-hand rule on the face's vertex order."""
        return geometry.face_normals(self.vertices, self.faces)

    def face_centroids(self) -> np.ndarray:
        """Face centroids (F,3), LOCAL metres."""
        return geometry.face_centroids(self.vertices, self.faces)

    def input_triangles(self) -> np.ndarray:
        """All triangles of the input's triangulated face list (n_input_faces, 3), kept and dropped, in
        input order (vertex indices into `vertices`)."""
        n_dropped = self.n_input_faces - len(self.faces)
        if len(self.dropped_faces) != n_dropped:
            raise ValueError(f"ProxyMesh: {n_dropped} input triangles were dropped but dropped_faces holds "
                             f"{len(self.dropped_faces)}; store `dropped_faces` with the mesh so input-order "
                             "exports can write every input triangle")
        out = np.zeros((self.n_input_faces, 3), dtype=np.int64)
        kept = np.zeros(self.n_input_faces, dtype=bool)
        kept[self.input_face_index] = True
        out[kept] = self.faces
        out[~kept] = self.dropped_faces
        return out


def _rgb_uint8(colors: np.ndarray) -> np.ndarray:
    colors = np.asarray(colors)
    if colors.dtype == np.uint8:
        return colors
    return np.clip(np.rint(np.asarray(colors, dtype=np.float64) * 255.0), 0, 255).astype(np.uint8)


def _triangle_ply_bytes(vertices: np.ndarray, faces: np.ndarray, colors_u8: np.ndarray, labels: np.ndarray,
                        comments: tuple[str, ...] = ()) -> bytes:
    """Binary little-endian PLY: vertex double x, y, z; face list uchar int vertex_indices, uchar red,
    green, blue, int label. vertices (V,3), faces (F,3), colors_u8 (F,3) uint8, labels (F,) int."""
    vertices = np.ascontiguousarray(vertices, dtype="<f8")
    header = ["ply", "format binary_little_endian 1.0", *[f"comment {c}" for c in comments],
              f"element vertex {len(vertices)}", "property double x", "property double y", "property double z",
              f"element face {len(faces)}", "property list uchar int vertex_indices",
              "property uchar red", "property uchar green", "property uchar blue", "property int label",
              "end_header"]
    rec = np.empty(len(faces), dtype=[("n", "u1"), ("idx", "<i4", (3,)), ("rgb", "u1", (3,)), ("label", "<i4")])
    rec["n"] = 3
    rec["idx"] = faces
    rec["rgb"] = colors_u8
    rec["label"] = labels
    return ("\n".join(header) + "\n").encode("ascii") + vertices.tobytes() + rec.tobytes()


def write_labelled_ply(path: str | Path, vertices: np.ndarray, faces: np.ndarray, face_colors: np.ndarray,
                       face_labels: np.ndarray) -> Path:
    """Write a triangle mesh as SUM-style binary PLY (atomic): vertices (V,3) float64 in the file's frame,
    faces (F,3) int, face_colors (F,3) float RGB in [0, 1] or uint8, face_labels (F,) int SUM codes."""
    faces = np.asarray(faces, dtype=np.int64)
    if len(face_colors) != len(faces) or len(face_labels) != len(faces):
        raise ValueError(f"write_labelled_ply: {len(faces)} faces but {len(face_colors)} colours and "
                         f"{len(face_labels)} labels; give one colour and one label per face")
    data = _triangle_ply_bytes(vertices, faces, _rgb_uint8(face_colors), np.asarray(face_labels),
                              ("label -1 unclassified", "label 1 ground", "label 2 vegetation",
                               "label 3 building", "label 4 water"))
    return atomic_write_bytes(path, data)


# --------------------------------------------------------------------------------------------------
# Reading
#
# Readers: trimesh's PLY parser for PLY (its vectorised path; measured 0.016-0.043 s for a 500k-face binary PLY,
# bench/bench_mesh_io.py), with our numba record scan only for binary PLY whose list properties vary in
# length, which trimesh cannot read (0.8-1.4 s for 500k faces against 5.7-6.4 s for plyfile's per-record
# path). OBJ and OFF are parsed here because trimesh re-triangulates quads in another order (the
# input-order triangle ids that segmentation.ply writes back depend on file-order fans), splits vertices
# at texture seams and drops OFF colours; glTF/GLB through trimesh.


@dataclass
class _RawMesh:
    """What a reader found (input frame, P polygons, C = total polygon corners):
    vertices (V,3) float64; polygons (P,k) int array or list of index arrays; optional face_colors (P,3)
    and vertex_colors (V,3) in [0, 1], labels (P,) raw file labels; texture addressing: corner_uv (C,2)
    per polygon corner in polygon order, or vertex_uv (V,2); face_texture (P,) int index into `textures`
    (-1 = untextured face); textures: per texture a file Path or an already decoded PIL image (None =
    referenced but unavailable, named in texture_names); face_colors_source names what face_colors are."""

    vertices: np.ndarray
    polygons: np.ndarray | list
    face_colors: np.ndarray | None = None
    vertex_colors: np.ndarray | None = None
    labels: np.ndarray | None = None
    corner_uv: np.ndarray | None = None
    vertex_uv: np.ndarray | None = None
    face_texture: np.ndarray | None = None
    textures: list = field(default_factory=list)
    texture_names: list = field(default_factory=list)
    face_colors_source: str = "face"


def _colors01(rgb: np.ndarray) -> np.ndarray:
    """Colours as float64 in [0, 1]: integer channels are divided by 255, floats above 1 as well."""
    rgb = np.asarray(rgb)
    if np.issubdtype(rgb.dtype, np.integer) or (rgb.size and np.nanmax(rgb) > 1.0):
        return rgb.astype(np.float64) / 255.0
    return rgb.astype(np.float64)


def _column(data, name):
    col = data[name]
    if isinstance(col, np.ndarray) and col.dtype.names:  # structured list field: (count, values)
        col = col[col.dtype.names[-1]]
    return col


def _truncated(path: Path, what: str, declared: int, found: int) -> InputError:
    return InputError(f"{path}: the header declares {declared} {what} but the file holds {found}; the file is "
                      "truncated or its header is wrong, re-export it")


_PLY_TYPES = {"char": "i1", "uchar": "u1", "int8": "i1", "uint8": "u1", "short": "i2", "ushort": "u2",
              "int16": "i2", "uint16": "u2", "int": "i4", "uint": "u4", "int32": "i4", "uint32": "u4",
              "float": "f4", "float32": "f4", "double": "f8", "float64": "f8"}


@dataclass
class _PlyHeader:
    """A PLY header: format ('ascii' | 'binary_little_endian' | 'binary_big_endian'), comments, elements
    {name: (count, {property: type or (count type, value type)})} in file order, data offset in bytes."""

    fmt: str
    comments: list
    elements: dict
    data_start: int


def _ply_header(path: Path, blob: bytes) -> _PlyHeader:
    if not blob.startswith(b"ply"):
        raise InputError(f"{path}: not a PLY file (it does not start with 'ply'); check the file format")
    try:
        end = blob.index(b"\n", blob.index(b"end_header")) + 1
    except ValueError:
        raise InputError(f"{path}: PLY header has no 'end_header' line; the file is truncated or corrupt") from None
    fmt, comments, elements, cur = "", [], {}, None
    for ln in blob[:end].decode("ascii", errors="replace").splitlines():
        tok = ln.split()
        if not tok:
            continue
        if tok[0] == "format" and len(tok) > 1:
            fmt = tok[1]
        elif tok[0] in ("comment", "obj_info"):
            comments.append(ln.split(None, 1)[1].strip() if len(tok) > 1 else "")
        elif tok[0] == "element" and len(tok) == 3:
            cur = elements[tok[1]] = (int(tok[2]), {})
        elif tok[0] == "property" and cur is not None:
            cur[1][tok[-1]] = (tok[2], tok[3]) if tok[1] == "list" and len(tok) == 5 else tok[1]
    return _PlyHeader(fmt, comments, elements, end)


@numba.njit(cache=True)
def _ply_record_offsets(buf, start, n, is_list, size, count_size, big_endian):
    """Byte offset (n, P) of each property of each record of a binary PLY element with list properties,
    the offset after the element and the number of complete records (< n when the buffer ends early).
    Lists: a count of `count_size` bytes, then count x `size` bytes."""
    n_props = is_list.shape[0]
    n_buf = buf.shape[0]
    offsets = np.empty((n, n_props), dtype=np.int64)
    o = start
    for r in range(n):
        for p in range(n_props):
            offsets[r, p] = o
            if o + max(count_size[p], size[p]) > n_buf:
                return offsets, -1, r
            if is_list[p]:
                c = 0
                for k in range(count_size[p]):
                    shift = 8 * (count_size[p] - 1 - k) if big_endian else 8 * k
                    c |= np.int64(buf[o + k]) << shift
                o += count_size[p] + c * size[p]
            else:
                o += size[p]
        if o > n_buf:
            return offsets, -1, r
    return offsets, o, n


def _gather(buf: np.ndarray, starts: np.ndarray, counts: np.ndarray, dtype: np.dtype) -> np.ndarray:
    """Concatenate counts[i] values of `dtype` read at byte offsets starts[i] (vectorised)."""
    isz = dtype.itemsize
    nbytes = counts * isz
    first = np.repeat(starts - np.concatenate([[0], np.cumsum(nbytes)[:-1]]), nbytes)
    return buf[first + np.arange(int(nbytes.sum()))].view(dtype)


def _read_binary_ply_lists(path: Path, blob: bytes, header: _PlyHeader) -> dict:
    """Binary PLY whose list properties vary in length (trimesh assumes one length): elements as
    {name: {"length", "properties", "data": {prop: array or list of arrays}}}, like trimesh's `_ply_raw`.
    Raises InputError naming declared and found record counts when the data ends early."""
    big = header.fmt == "binary_big_endian"
    bo = ">" if big else "<"
    buf = np.frombuffer(blob, dtype=np.uint8)
    o = header.data_start
    elements: dict = {}
    for el_name, (length, props_d) in header.elements.items():
        props = list(props_d.items())
        el = elements[el_name] = {"length": length, "properties": props_d, "data": {}}
        is_list = np.array([isinstance(t, tuple) for _, t in props], dtype=np.bool_)
        size = np.array([np.dtype(_PLY_TYPES[t[1] if isinstance(t, tuple) else t]).itemsize for _, t in props],
                        dtype=np.int64)
        csize = np.array([np.dtype(_PLY_TYPES[t[0]]).itemsize if isinstance(t, tuple) else 0 for _, t in props],
                         dtype=np.int64)
        offsets, o, n_found = _ply_record_offsets(buf, o, length, is_list, size, csize, big)
        if o < 0:
            raise _truncated(path, f"'{el_name}' records", length, n_found)
        for p, (name, t) in enumerate(props):
            if isinstance(t, tuple):
                counts = _gather(buf, offsets[:, p], np.ones(length, np.int64),
                                 np.dtype(bo + _PLY_TYPES[t[0]])).astype(np.int64)
                flat = _gather(buf, offsets[:, p] + csize[p], counts, np.dtype(bo + _PLY_TYPES[t[1]]))
                el["data"][name] = np.split(flat, np.cumsum(counts)[:-1])
            else:
                el["data"][name] = _gather(buf, offsets[:, p], np.ones(length, np.int64),
                                           np.dtype(bo + _PLY_TYPES[t]))
    if o != len(buf):
        raise InputError(f"{path}: {len(buf) - o} bytes follow the {', '.join(header.elements)} records the "
                         "header declares; its element counts do not match the data, re-export the file")
    return elements


def _check_ply_counts(path: Path, blob: bytes, header: _PlyHeader, elements: dict) -> None:
    """Refuse a PLY whose data does not hold exactly the records its header declares."""
    if header.fmt == "ascii":
        body = blob[header.data_start:]
        n_lines = len([ln for ln in body.splitlines() if ln.strip()])
        declared = sum(n for n, _ in header.elements.values())
        if n_lines != declared:
            counts = " + ".join(f"{n} {name}" for name, (n, _) in header.elements.items())
            raise _truncated(path, f"records ({counts} = {declared} lines)", declared, n_lines)
    for name, (n, props) in header.elements.items():
        data = elements.get(name, {}).get("data", {})
        names = data.dtype.names if isinstance(data, np.ndarray) else tuple(data)
        for prop in props:
            found = len(_column(data, prop)) if prop in names else 0
            if found != n:
                raise _truncated(path, f"'{name}' records (property '{prop}')", n, found)


def _flat_corners(values, n_poly: int, width: int) -> np.ndarray | None:
    """Per-polygon lists of `width`-tuples -> flat (C, width) array in polygon-corner order."""
    if isinstance(values, list) or getattr(values, "dtype", None) == object:
        flat = np.concatenate([np.asarray(q, dtype=np.float64) for q in values]) if len(values) else np.zeros(0)
    else:
        flat = np.asarray(values, dtype=np.float64).reshape(n_poly, -1).ravel()
    return flat.reshape(-1, width)


def _read_ply(path: Path) -> _RawMesh:
    blob = path.read_bytes()
    header = _ply_header(path, blob)
    from trimesh.exchange.ply import load_ply  # the readers' imports wait for a read: ProxyMesh users skip them

    try:
        elements = load_ply(io.BytesIO(blob), skip_materials=True, fix_texture=False)["metadata"]["_ply_raw"]
    except ValueError as exc:
        if "unexpected length" not in str(exc) or header.fmt == "ascii":
            raise
        elements = _read_binary_ply_lists(path, blob, header)
    _check_ply_counts(path, blob, header, elements)
    if "vertex" not in elements or not {"x", "y", "z"} <= set(elements["vertex"]["properties"]):
        raise InputError(f"{path}: PLY has no 'vertex' element with x, y, z; export the mesh with vertex positions")
    vdata = elements["vertex"]["data"]
    vertices = np.column_stack([np.asarray(_column(vdata, k), dtype=np.float64).reshape(-1) for k in "xyz"])
    face = elements.get("face")
    props = set(face["properties"]) if face else set()
    key = "vertex_indices" if "vertex_indices" in props else "vertex_index" if "vertex_index" in props else None
    if face is None or face["length"] == 0 or key is None:
        return _RawMesh(vertices, np.zeros((0, 3), dtype=np.int64))
    fdata = face["data"]
    n_poly = face["length"]
    polys = _column(fdata, key)
    if isinstance(polys, list) or polys.dtype == object:
        polys = [np.asarray(q, dtype=np.int64) for q in polys]
        if len({len(q) for q in polys}) == 1:
            polys = np.array(polys, dtype=np.int64).reshape(n_poly, -1)
    else:
        polys = np.asarray(polys, dtype=np.int64).reshape(n_poly, -1)
    raw = _RawMesh(vertices, polys)
    if {"red", "green", "blue"} <= props:
        raw.face_colors = _colors01(np.column_stack([np.asarray(_column(fdata, c)).reshape(-1)
                                                     for c in ("red", "green", "blue")]))
    vprops = set(elements["vertex"]["properties"])
    if {"red", "green", "blue"} <= vprops:
        raw.vertex_colors = _colors01(np.column_stack([np.asarray(_column(vdata, c)).reshape(-1)
                                                       for c in ("red", "green", "blue")]))
    if "label" in props:
        raw.labels = np.asarray(_column(fdata, "label")).reshape(-1).astype(np.int64)
    # Texture: `comment TextureFile <name>` lines (SUM, CGAL, MeshLab) in texnumber order.
    tex_names = [c.split(None, 1)[1].strip() for c in header.comments
                 if c.split(None, 1)[0].lower() == "texturefile" and len(c.split(None, 1)) == 2]
    if tex_names:
        sizes = polys.shape[1] * np.ones(n_poly, np.int64) if isinstance(polys, np.ndarray) else \
            np.array([len(q) for q in polys], dtype=np.int64)
        if "texcoord" in props:
            uv = _flat_corners(_column(fdata, "texcoord"), n_poly, 2)
            if len(uv) == sizes.sum():
                raw.corner_uv = uv
        for u, v in (("s", "t"), ("u", "v"), ("texture_u", "texture_v"), ("texture_s", "texture_t")):
            if raw.corner_uv is None and {u, v} <= vprops:
                raw.vertex_uv = np.column_stack([np.asarray(_column(vdata, u), np.float64).reshape(-1),
                                                 np.asarray(_column(vdata, v), np.float64).reshape(-1)])
        if raw.corner_uv is not None or raw.vertex_uv is not None:
            raw.face_texture = (np.asarray(_column(fdata, "texnumber")).reshape(-1).astype(np.int64)
                                if "texnumber" in props else np.zeros(n_poly, np.int64))
            raw.textures = [path.parent / name for name in tex_names]
            raw.texture_names = tex_names
    return raw


def _read_text_lines(path: Path) -> list[str]:
    text = path.read_bytes().decode("utf-8", errors="strict")
    return [ln.split("#", 1)[0].strip() for ln in text.splitlines()]


def _polygons_from_rows(rows: list[list[int]]):
    sizes = {len(r) for r in rows}
    if len(sizes) == 1:
        return np.array(rows, dtype=np.int64).reshape(len(rows), -1)
    return [np.array(r, dtype=np.int64) for r in rows]


def _read_mtl(path: Path, names: list[str]) -> dict:
    """Materials of the MTL files `names` (relative to the OBJ): {material: {"Kd": (3,) or None,
    "map_Kd": file name or None}}. A missing MTL file is warned about and skipped."""
    materials: dict = {}
    for name in names:
        mtl = path.parent / name
        if not mtl.is_file():
            warnings.warn(f"{path}: material library {mtl} (mtllib) not found; its materials' colours and "
                          "textures are not used", stacklevel=4)
            continue
        cur = None
        for ln in _read_text_lines(mtl):
            tok = ln.split()
            if not tok:
                continue
            key = tok[0].lower()
            if key == "newmtl" and len(tok) > 1:
                cur = materials[" ".join(tok[1:])] = {"Kd": None, "map_Kd": None}
            elif cur is not None and key == "kd" and len(tok) >= 4:
                cur["Kd"] = np.array([float(t) for t in tok[1:4]])
            elif cur is not None and key == "map_kd" and len(tok) > 1:
                cur["map_Kd"] = tok[-1]  # options (-s, -o, ...) come before the file name
    return materials


def _read_obj(path: Path) -> _RawMesh:
    """OBJ: 'v x y z [r g b]', 'vt u v', 'f a[/b[/c]] ...' (1-based, negative = from the end), 'usemtl',
    'mtllib'. Faces get the texture of their material's map_Kd when they carry vt indices."""
    verts, uvs, faces, face_vt, face_mtl, libs = [], [], [], [], [], []
    mtl_id: dict = {}
    cur_mtl = -1
    lines = _read_text_lines(path)
    for n_line, ln in enumerate(lines, start=1):
        tok = ln.split()
        if not tok:
            continue
        head = tok[0]
        try:
            if head == "v":
                if len(tok) < 4:
                    raise InputError(f"{path}: line {n_line}: vertex record {ln[:40]!r} has {len(tok) - 1} of 3 "
                                     "coordinates; the file is truncated or corrupt, re-export it")
                verts.append([float(t) for t in tok[1:7]])
            elif head == "vt":
                if len(tok) < 3:
                    raise InputError(f"{path}: line {n_line}: texture coordinate {ln[:40]!r} has "
                                     f"{len(tok) - 1} of 2 values; the file is truncated or corrupt")
                uvs.append([float(tok[1]), float(tok[2])])
            elif head == "f":
                if len(tok) < 4:
                    raise InputError(f"{path}: line {n_line}: face {ln[:40]!r} has {len(tok) - 1} vertices "
                                     "(a face needs 3); the file is truncated or corrupt, re-export it")
                refs = [t.split("/") for t in tok[1:]]
                faces.append([int(r[0]) for r in refs])
                face_vt.append([int(r[1]) if len(r) > 1 and r[1] else 0 for r in refs])
                face_mtl.append(cur_mtl)
            elif head == "usemtl":
                cur_mtl = mtl_id.setdefault(" ".join(tok[1:]), len(mtl_id))
            elif head == "mtllib":
                libs.append(" ".join(tok[1:]))
        except ValueError as exc:
            raise InputError(f"{path}: line {n_line}: cannot read {ln[:40]!r} ({exc}); the file is truncated "
                             "or corrupt, re-export it") from None
    widths = {len(v) for v in verts}
    if len(widths) > 1:
        verts = [v[:3] for v in verts]
    vertices = np.array(verts, dtype=np.float64).reshape(len(verts), -1)
    colors = _colors01(vertices[:, 3:6]) if vertices.shape[1] >= 6 else None
    vertices = vertices[:, :3] if len(verts) else np.zeros((0, 3))
    n, n_vt = len(vertices), len(uvs)

    def resolve(idx: np.ndarray, count: int, what: str, plural: str) -> np.ndarray:
        out = np.where(idx > 0, idx - 1, count + idx)
        bad = (idx == 0) | (out < 0) | (out >= count)
        if bad.any():
            raise InputError(f"{path}: a face references {what} {int(idx[bad][0])} but the file declares "
                             f"{count} {plural}; the file is truncated or corrupt, re-export it")
        return out

    sizes = np.array([len(f) for f in faces], dtype=np.int64)
    flat = resolve(np.array([i for f in faces for i in f], dtype=np.int64), n, "vertex", "vertices")
    rows = np.split(flat, np.cumsum(sizes)[:-1]) if len(faces) else []
    polys = _polygons_from_rows([r.tolist() for r in rows]) if rows else np.zeros((0, 3), dtype=np.int64)
    raw = _RawMesh(vertices, polys, vertex_colors=colors)
    materials = _read_mtl(path, libs) if libs else {}
    if not materials or not len(faces):
        return raw
    names = {v: k for k, v in mtl_id.items()}
    mats = [materials.get(names.get(m, ""), {"Kd": None, "map_Kd": None}) for m in range(len(mtl_id))]
    fmtl = np.array(face_mtl, dtype=np.int64)
    kd = np.array([m["Kd"] if m["Kd"] is not None else [np.nan] * 3 for m in mats] + [[np.nan] * 3])
    if colors is None and np.isfinite(kd[fmtl]).all():
        raw.face_colors, raw.face_colors_source = np.clip(kd[fmtl], 0.0, 1.0), "material Kd"
    tex_files = sorted({m["map_Kd"] for m in mats if m["map_Kd"]})
    vt_flat = np.array([i for f in face_vt for i in f], dtype=np.int64)
    if tex_files and n_vt:
        has_vt = np.minimum.reduceat(np.abs(vt_flat), np.r_[0, np.cumsum(sizes)[:-1]]) > 0
        vt_idx = resolve(np.where(vt_flat == 0, 1, vt_flat), n_vt, "texture coordinate", "texture coordinates")
        raw.corner_uv = np.asarray(uvs, dtype=np.float64)[vt_idx]
        tex_of_mtl = np.array([tex_files.index(m["map_Kd"]) if m["map_Kd"] else -1 for m in mats] + [-1])
        raw.face_texture = np.where(has_vt, tex_of_mtl[fmtl], -1)
        raw.textures = [path.parent / t for t in tex_files]
        raw.texture_names = tex_files
    return raw


def _read_off(path: Path) -> _RawMesh:
    lines = [ln for ln in _read_text_lines(path) if ln]
    head = lines[0].split() if lines else []
    if not head or not head[0].upper().endswith("OFF"):
        raise InputError(f"{path}: not an OFF file (first line {(lines or [''])[0][:40]!r}); check the file format")
    rest = head[1:] if len(head) > 1 else (lines[1].split() if len(lines) > 1 else [])
    body = lines[1:] if len(head) > 1 else lines[2:]
    if len(rest) < 2:
        raise InputError(f"{path}: OFF header has no vertex and face counts; the file is truncated or corrupt")
    nv, nf = int(rest[0]), int(rest[1])
    vrows = [ln.split() for ln in body[:nv]]
    frows = [ln.split() for ln in body[nv:nv + nf]]
    if len(vrows) < nv:
        raise _truncated(path, "vertices", nv, len(vrows))
    if len(frows) < nf:
        raise _truncated(path, "faces", nf, len(frows))
    if len(body) > nv + nf:
        raise InputError(f"{path}: the header declares {nv} vertices and {nf} faces but the file holds "
                         f"{len(body)} rows; its counts do not match the data, re-export the file")
    short = [i for i, r in enumerate(vrows) if len(r) < 3]
    if short:
        raise InputError(f"{path}: vertex {short[0]} has {len(vrows[short[0]])} of 3 coordinates; the file is "
                         "corrupt, re-export it")
    bad = [i for i, r in enumerate(frows) if not r or len(r) < 1 + int(r[0])]
    if bad:
        r = frows[bad[0]]
        raise InputError(f"{path}: face {bad[0]} declares {r[0] if r else 0} vertices but lists {max(len(r) - 1, 0)}; "
                         "the file is truncated or corrupt, re-export it")
    vertices = np.array([r[:3] for r in vrows], dtype=np.float64).reshape(nv, 3)
    vcols = None
    if vrows and all(len(r) >= 6 for r in vrows):
        vcols = _colors01(np.array([r[3:6] for r in vrows], dtype=np.float64))
    polys = [[int(t) for t in r[1:1 + int(r[0])]] for r in frows]
    fcols = None
    if frows and all(len(r) >= 4 + int(r[0]) for r in frows):
        fcols = _colors01(np.array([r[1 + int(r[0]):4 + int(r[0])] for r in frows], dtype=np.float64))
    return _RawMesh(vertices, _polygons_from_rows(polys) if polys else np.zeros((0, 3), dtype=np.int64),
                    face_colors=fcols, vertex_colors=vcols)


def _read_gltf(path: Path) -> _RawMesh:
    """glTF / GLB through trimesh: per geometry the baseColorTexture (sampled over each triangle with the
    geometry's UVs), else its vertex or face colours."""
    if path.suffix.lower() == ".glb":
        blob = path.read_bytes()
        if len(blob) < 12 or blob[:4] != b"glTF":
            raise InputError(f"{path}: not a GLB file (no 'glTF' magic); check the file format")
        declared = int(np.frombuffer(blob[8:12], "<u4")[0])
        if declared != len(blob):
            raise _truncated(path, "bytes", declared, len(blob))
    import trimesh

    scene = trimesh.load(path, process=False, force="scene")
    meshes = [g for g in scene.dump() if isinstance(g, trimesh.Trimesh)]
    if not meshes:
        return _RawMesh(np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64))
    offsets = np.cumsum([0] + [len(m.vertices) for m in meshes])[:-1]
    vertices = np.concatenate([m.vertices for m in meshes]).astype(np.float64)
    faces = np.concatenate([m.faces + o for m, o in zip(meshes, offsets)]).astype(np.int64)
    raw = _RawMesh(vertices, faces)
    # Texture per geometry; geometries without one keep their vertex/face colours (or the factor).
    fcols, vuv, ftex, images = [], [], [], []
    for m in meshes:
        visual = m.visual
        mat = getattr(visual, "material", None)
        image = getattr(mat, "baseColorTexture", None) or getattr(mat, "image", None)
        uv = getattr(visual, "uv", None)
        if getattr(visual, "kind", None) == "texture" and image is not None and uv is not None and len(uv) == len(m.vertices):
            images.append(image)
            vuv.append(np.asarray(uv, dtype=np.float64))
            ftex.append(np.full(len(m.faces), len(images) - 1))
        else:
            vuv.append(np.zeros((len(m.vertices), 2)))
            ftex.append(np.full(len(m.faces), -1))
        fcols.append(_visual_face_colors(m))
    if images:
        raw.vertex_uv, raw.face_texture = np.concatenate(vuv), np.concatenate(ftex)
        raw.textures = images
        raw.texture_names = [f"baseColorTexture {i} (embedded)" for i in range(len(images))]
    if all(c is not None for c in fcols):
        raw.face_colors, raw.face_colors_source = np.concatenate(fcols), "glTF colours (per face)"
    return raw


def _visual_face_colors(mesh: "trimesh.Trimesh") -> np.ndarray | None:
    """Face colours (F,3) in [0, 1] of a trimesh visual without sampling a texture: face colours, vertex
    colours averaged to faces, or a material's base colour factor; None when it has none."""
    visual = mesh.visual
    if visual is None:
        return None
    if getattr(visual, "kind", None) == "texture":
        mat = getattr(visual, "material", None)
        factor = getattr(mat, "baseColorFactor", None)
        if factor is None:
            return None
        return np.tile(np.asarray(factor, np.float64)[:3] / 255.0, (len(mesh.faces), 1))
    if not visual.defined:
        return None
    if visual.kind == "face":
        return visual.face_colors[:, :3] / 255.0
    if visual.kind == "vertex":
        return visual.vertex_colors[:, :3][mesh.faces].mean(axis=1) / 255.0
    return None


_READERS = {".ply": _read_ply, ".obj": _read_obj, ".off": _read_off, ".glb": _read_gltf, ".gltf": _read_gltf}


def _fan_triangulate(polygons) -> tuple[np.ndarray, np.ndarray, int]:
    """Fan-triangulate polygons in file order: triangles (T,3), source polygon (T,), and the number of
    polygons with fewer than 3 vertices (which yield no triangle)."""
    if isinstance(polygons, np.ndarray):
        p, k = polygons.shape
        if k < 3:
            return np.zeros((0, 3), dtype=np.int64), np.zeros(0, dtype=np.int64), p
        j = np.arange(1, k - 1)
        tri = np.stack([np.repeat(polygons[:, :1], k - 2, axis=1), polygons[:, j], polygons[:, j + 1]], axis=-1)
        return tri.reshape(-1, 3), np.repeat(np.arange(p), k - 2), 0
    sizes = np.array([len(q) for q in polygons], dtype=np.int64)
    flat = np.concatenate(polygons) if polygons else np.zeros(0, dtype=np.int64)
    start = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    n_tri = np.clip(sizes - 2, 0, None)
    src = np.repeat(np.arange(len(sizes)), n_tri)
    j = np.arange(n_tri.sum()) - np.repeat(np.cumsum(n_tri) - n_tri, n_tri) + 1
    tri = np.column_stack([flat[start[src]], flat[start[src] + j], flat[start[src] + j + 1]])
    return tri.astype(np.int64), src, int((sizes < 3).sum())


def _corner_ids(polygons):
    """The polygons' corners numbered 0..C-1 in file order, in the polygons' own layout."""
    if isinstance(polygons, np.ndarray):
        return np.arange(polygons.size, dtype=np.int64).reshape(polygons.shape)
    sizes = np.array([len(q) for q in polygons], dtype=np.int64)
    return np.split(np.arange(int(sizes.sum()), dtype=np.int64), np.cumsum(sizes)[:-1])


def load_mesh(path: str | Path, params: MeshParams = MeshParams()) -> ProxyMesh:
    """Read and validate a proxy mesh (PLY ascii/binary incl. SUM-format per-face `label` and texture,
    OBJ with MTL textures, OFF, GLB/GLTF) into a ProxyMesh in the LOCAL frame.

    Polygons are fan-triangulated in file order, degenerate triangles (repeated index or zero area) are
    dropped; both are counted in `report`. Face colour, first available per face: the mean of its texture
    over the triangle (PLY `comment TextureFile` + per-face `texcoord` [+ `texnumber`] or per-vertex uv,
    OBJ `map_Kd`, glTF baseColorTexture; see core.texture), the per-face colours (not when they are label
    display colours: one colour per label, as SUM's), the vertex colours averaged to faces, else neutral
    grey 0.5 with a warning. A texture file that cannot be read is warned about once, naming it. The
    source goes to `report["colour_source"]`. SUM labels are folded with `labels.fold_sum_labels`;
    labels outside SUM's [-1, 6] are warned about and read as unclassified.
    Raises InputError for a missing/unreadable file, data that does not match its header (truncated
    files, wrong counts, faces referencing missing vertices), fewer than params.min_faces triangles,
    NaN/inf coordinates and extents outside [params.min_extent_m, params.max_extent_m].
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if not path.is_file():
        what = "is a directory, not a mesh file" if path.is_dir() else "does not exist"
        raise InputError(f"{path}: mesh file {what}; give the path of a {'/'.join(SUPPORTED_SUFFIXES)} file")
    if suffix not in _READERS:
        raise InputError(f"{path}: unsupported mesh format '{suffix}'; convert it to one of "
                        f"{', '.join(SUPPORTED_SUFFIXES)}")
    try:
        raw = _READERS[suffix](path)
    except InputError:
        raise
    except Exception as exc:  # any parser failure means a corrupt or truncated file
        raise InputError(f"{path}: cannot read the file as {suffix[1:].upper()} ({type(exc).__name__}: {exc}); "
                        "the file is corrupt or truncated, re-export it") from exc
    return _validate(path, raw, params)


def _label_display_colours(colors: np.ndarray, labels: np.ndarray) -> bool:
    """True when per-face colours are a label legend: at least two labels, each with one colour of its own."""
    labels = np.asarray(labels, dtype=np.int64)
    lo = int(labels.min())
    n_labels = int(np.count_nonzero(np.bincount(labels - lo)))
    if n_labels < 2:
        return False
    rgb = np.rint(colors * 255.0).astype(np.int64)
    key = ((labels - lo) << 24) | (rgb[:, 0] << 16) | (rgb[:, 1] << 8) | rgb[:, 2]
    # One colour per label: as many distinct (label, colour) pairs as labels, and as many colours.
    pairs = _sorted_unique(key)
    return len(pairs) == n_labels and len(_sorted_unique(pairs & 0xFFFFFF)) == n_labels


def _sorted_unique(values: np.ndarray) -> np.ndarray:
    """Distinct values of an int array, sorted (np.sort + run starts; faster than hashing for 1e6 values)."""
    s = np.sort(values)
    return s[np.r_[True, s[1:] != s[:-1]]] if len(s) else s


def _texture_pyramids(path: Path, raw: _RawMesh) -> tuple[list, list[str]]:
    """A mip pyramid per texture of `raw` (None where the image cannot be read) and the unreadable names."""
    pyramids, missing = [], []
    for tex, name in zip(raw.textures, raw.texture_names):
        try:
            image = Image.open(tex) if isinstance(tex, Path) else tex
            pyramids.append(mip_pyramid(image))
        except (OSError, ValueError, Image.DecompressionBombError) as exc:
            pyramids.append(None)
            missing.append(f"{tex if isinstance(tex, Path) else name} ({type(exc).__name__})")
    return pyramids, missing


def _face_colours(path: Path, raw: _RawMesh, faces: np.ndarray, src: np.ndarray,
                  corner_tri: np.ndarray | None, labels: np.ndarray | None) -> tuple[np.ndarray, dict]:
    """Per kept triangle colour (F,3) in [0, 1] from the first available source, and a report:
    {"colour_source": summary, "colour_source_faces": {source: faces}, ...}."""
    n = len(faces)
    colors = np.full((n, 3), np.nan)
    counts: dict = {}
    report: dict = {}
    missing: list[str] = []
    if raw.face_texture is not None and raw.textures:
        pyramids, missing = _texture_pyramids(path, raw)
        uv = raw.corner_uv[corner_tri] if raw.corner_uv is not None else raw.vertex_uv[faces]
        ftex = raw.face_texture[src]
        ftex = np.where((ftex >= 0) & (ftex < len(pyramids)), ftex, -1)
        tex, has = texture_face_colors(uv, ftex, pyramids)
        colors[has] = tex[has]
        if has.any():
            used = sorted({raw.texture_names[t] for t in np.unique(ftex[has])})
            counts[f"texture ({', '.join(used)})"] = int(has.sum())
        report["texture_files"] = list(raw.texture_names)
    todo = np.isnan(colors[:, 0])
    if todo.any() and raw.face_colors is not None:
        fc = raw.face_colors[src]
        if labels is not None and _label_display_colours(fc, labels):
            report["face_rgb_ignored"] = "label display colours (one colour per label)"
        else:
            colors[todo] = fc[todo]
            counts[raw.face_colors_source] = int(todo.sum())
            todo[:] = False
    if todo.any() and raw.vertex_colors is not None:
        colors[todo] = raw.vertex_colors[faces[todo]].mean(axis=1)
        counts["vertex (averaged to faces)"] = int(todo.sum())
        todo[:] = False
    if todo.any():
        colors[todo] = _NEUTRAL_GREY
        counts["none (neutral grey)"] = int(todo.sum())
    fallback = ", ".join(k for k in counts if not k.startswith("texture")) or "-"
    for name in missing:
        warnings.warn(f"{path}: texture {name} named by the mesh cannot be read; the faces it covers take "
                      f"their colour from: {fallback}", stacklevel=4)
    if counts.get("none (neutral grey)", 0) == n:
        warnings.warn(f"{path}: the mesh has no usable texture, face or vertex colours; using neutral grey "
                      f"{_NEUTRAL_GREY}, colour features will carry no information", stacklevel=4)
    report["colour_source"] = next(iter(counts)) if len(counts) == 1 else \
        " + ".join(f"{k}: {v} faces" for k, v in counts.items())
    report["colour_source_faces"] = counts
    return colors, report


def _validate(path: Path, raw: _RawMesh, params: MeshParams) -> ProxyMesh:
    n_poly = len(raw.polygons)
    if n_poly == 0:
        raise InputError(f"{path}: the mesh has no faces ({len(raw.vertices)} vertices); a proxy mesh needs a "
                        "triangulated surface, not a point cloud")
    vertices = raw.vertices
    bad = ~np.isfinite(vertices).all(axis=1)
    if bad.any():
        raise InputError(f"{path}: {int(bad.sum())} vertices have NaN or infinite coordinates (first: vertex "
                        f"{int(np.flatnonzero(bad)[0])}); repair or re-export the mesh")
    tri, src, n_short = _fan_triangulate(raw.polygons)
    if len(tri) == 0:
        raise InputError(f"{path}: no face has 3 or more vertices; the mesh has no surface")
    if tri.min() < 0 or tri.max() >= len(vertices):
        raise InputError(f"{path}: faces reference vertex indices [{int(tri.min())}, {int(tri.max())}] but the "
                        f"file declares {len(vertices)} vertices; the file is corrupt, re-export it")
    is_used = np.zeros(len(vertices), dtype=bool)
    is_used[tri.ravel()] = True
    used = vertices[is_used]
    lo, hi = used.min(axis=0), used.max(axis=0)
    extent = float((hi - lo).max())
    dims = " x ".join(f"{v:.6g}" for v in hi - lo)
    if extent > params.max_extent_m:
        raise InputError(f"{path}: mesh extent {dims} (largest {extent:.6g}) exceeds [mesh] max_extent_m = "
                        f"{params.max_extent_m:g} m; this looks like millimetres: scale the mesh to metres")
    if extent < params.min_extent_m:
        raise InputError(f"{path}: mesh extent {dims} (largest {extent:.6g}) is below [mesh] min_extent_m = "
                        f"{params.min_extent_m:g} m; this looks like degrees or kilometres: give the mesh in a "
                        "projected metric frame (e.g. UTM) or in local metres")
    # Origin: rounded bbox centre in x, y; z stays absolute unless it is far from 0.
    origin = 0.0 + np.array([np.round((lo[0] + hi[0]) / 2), np.round((lo[1] + hi[1]) / 2),
                       np.round(lo[2]) if abs(lo[2]) > 1000.0 else 0.0], dtype=np.float64)
    local = vertices - origin

    area = geometry.face_areas(local, tri)
    repeated = (tri[:, 0] == tri[:, 1]) | (tri[:, 1] == tri[:, 2]) | (tri[:, 0] == tri[:, 2])
    keep = ~repeated & (area > _MIN_AREA_M2)
    kept_index = np.flatnonzero(keep)
    faces = tri[keep]
    if len(faces) < params.min_faces:
        raise InputError(f"{path}: the mesh has {len(faces)} usable triangles ({len(tri)} in the file); a site "
                         f"to plan needs at least [mesh] min_faces = {params.min_faces} (ground and buildings); "
                         "give the proxy mesh of the whole site")

    report = {"n_input_vertices": int(len(vertices)), "n_input_polygons": int(n_poly),
              "n_input_faces": int(len(tri)), "triangulated": int(np.count_nonzero(np.bincount(src) > 1)),
              "short_polygons_dropped": n_short, "degenerate_dropped": int((~keep).sum()),
              "n_faces": int(len(faces)), "extent_m": [float(x) for x in hi - lo]}
    gt = None
    raw_labels = raw.labels[src[keep]] if raw.labels is not None else None
    if raw_labels is not None:
        out = (raw_labels < -1) | (raw_labels > SUM_BOAT)
        if out.any():
            values = np.unique(raw_labels[out])[:10].tolist()
            warnings.warn(f"{path}: {int(out.sum())} faces have ground-truth labels outside SUM's [-1, 6] "
                          f"(values {values}); they are read as unclassified and left out of evaluations",
                          stacklevel=3)
            report["labels_out_of_range"] = int(out.sum())
        gt = fold_sum_labels(np.where(out, -1, raw_labels))
        report["labels"] = "SUM label (folded)"
    corner_tri = None
    if raw.corner_uv is not None:
        corner_tri, _, _ = _fan_triangulate(_corner_ids(raw.polygons))
        corner_tri = corner_tri[keep]
    colors, colour_report = _face_colours(path, raw, faces, src[keep], corner_tri, raw_labels)
    report.update(colour_report)
    return ProxyMesh(vertices=local, faces=faces, face_colors=np.clip(colors, 0, 1).astype(np.float32),
                     origin=origin, gt_labels=gt, input_face_index=kept_index.astype(np.int64),
                     n_input_faces=int(len(tri)), dropped_faces=tri[~keep], report=report)


# --------------------------------------------------------------------------------------------------
# Result writers


def write_segmentation_ply(path: str | Path, mesh: ProxyMesh, face_labels: np.ndarray) -> Path:
    """Write the semantic segmentation (atomic) as binary PLY in the INPUT frame: the mesh's vertices +
    origin (double), every triangle of the input's triangulated face list in input order (dropped
    degenerate ones with label 0), per-face `label` (planner codes) and class display colours.
    face_labels: (F,) int for the kept faces of `mesh`."""
    face_labels = np.asarray(face_labels)
    if face_labels.shape != (len(mesh.faces),):
        raise ValueError(f"write_segmentation_ply: face_labels has shape {face_labels.shape}; expected "
                         f"({len(mesh.faces)},), one label per kept face of the mesh")
    labels = np.zeros(mesh.n_input_faces, dtype=np.int32)
    labels[mesh.input_face_index] = face_labels
    data = _triangle_ply_bytes(mesh.vertices + mesh.origin, mesh.input_triangles(), class_colors(labels), labels,
                              ("semplan semantic segmentation", "label 0 unclassified", "label 1 ground",
                               "label 2 vegetation", "label 3 building", "label 4 water"))
    return atomic_write_bytes(path, data)

