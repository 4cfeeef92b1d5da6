"""Proxy-mesh input and output: loading with validation (PLY, OBJ, OFF, GLB/GLTF, SUM-format PLY) and
atomic writers for labelled meshes, segmentation results and building polygons.

All loaded arrays are in the LOCAL frame: input coordinates minus a float64 `origin` (bounding-box centre
in x, y rounded to whole metres; z 0, or the rounded minimum z when that is beyond +-1000 m), so large
projected offsets (UTM) lose no precision and heights stay absolute for ordinary sites.
"""

from __future__ import annotations

import os
import tempfile
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numba
import numpy as np
import tomli_w
import trimesh
from trimesh.exchange.ply import load_ply

from semplan_ops.core.labels import class_colors, fold_sum_labels
from semplan_ops.core.params import MeshParams
from semplan_ops.core.errors import InputError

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
    int64 the degenerate triangles removed (vertex indices as in `faces`); report: counts and sources."""

    vertices: np.ndarray
    faces: np.ndarray
    face_colors: np.ndarray
    origin: np.ndarray
    gt_labels: np.ndarray | None
    input_face_index: np.ndarray
    n_input_faces: int
    dropped_faces: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), dtype=np.int64))
    report: dict = field(default_factory=dict)

    def face_areas(self) -> np.ndarray:
        """Triangle areas (F,) m^2."""
        return 0.5 * np.linalg.norm(self._cross(), axis=1)

    def face_normals(self) -> np.ndarray:
        """Unit face normals (F,3), right-hand rule on the face's vertex order."""
        n = self._cross()
        return n / np.linalg.norm(n, axis=1, keepdims=True)

    def face_centroids(self) -> np.ndarray:
        """Face centroids (F,3), LOCAL metres."""
        return self.vertices[self.faces].mean(axis=1)

    def _cross(self) -> np.ndarray:
        v = self.vertices[self.faces]
        return np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])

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


def _atomic_write(path: str | Path, data: bytes) -> Path:
    """Write bytes to a temp file in the target folder, then os.replace it over `path`."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        os.chmod(tmp, 0o644)  # mkstemp creates 0600; artifacts are meant to be shared
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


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
    return _atomic_write(path, data)


def write_site_toml(path: str | Path, site: dict, comment: str = "") -> Path:
    """Write a `site.toml` holding the `[site]` table `site` (atomic); `comment` becomes a leading # line."""
    text = (f"# {comment}\n" if comment else "") + tomli_w.dumps({"site": site})
    return _atomic_write(path, text.encode("utf-8"))


# --------------------------------------------------------------------------------------------------
# Reading


@dataclass
class _RawMesh:
    """What a reader found: vertices (V,3) float64 (input frame), polygons as a (P,k) int array or a list
    of index arrays, optional per-polygon colours (P,3) / labels (P,), optional vertex colours (V,3)."""

    vertices: np.ndarray
    polygons: np.ndarray | list
    face_colors: np.ndarray | None = None
    vertex_colors: np.ndarray | None = None
    labels: np.ndarray | None = None
    colour_source: str = ""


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


_PLY_TYPES = {"char": "i1", "uchar": "u1", "int8": "i1", "uint8": "u1", "short": "i2", "ushort": "u2",
              "int16": "i2", "uint16": "u2", "int": "i4", "uint": "u4", "int32": "i4", "uint32": "u4",
              "float": "f4", "float32": "f4", "double": "f8", "float64": "f8"}


@numba.njit(cache=True)
def _ply_record_offsets(buf, start, n, is_list, size, count_size, big_endian):
    """Byte offset (n, P) of each property of each record of a binary PLY element with list properties,
    and the offset after the element (-1 when the buffer ends early). Lists: a count of `count_size`
    bytes, then count x `size` bytes."""
    n_props = is_list.shape[0]
    n_buf = buf.shape[0]
    offsets = np.empty((n, n_props), dtype=np.int64)
    o = start
    for r in range(n):
        for p in range(n_props):
            offsets[r, p] = o
            if o + max(count_size[p], size[p]) > n_buf:
                return offsets, -1
            if is_list[p]:
                c = 0
                for k in range(count_size[p]):
                    shift = 8 * (count_size[p] - 1 - k) if big_endian else 8 * k
                    c |= np.int64(buf[o + k]) << shift
                o += count_size[p] + c * size[p]
            else:
                o += size[p]
    return offsets, o


def _gather(buf: np.ndarray, starts: np.ndarray, counts: np.ndarray, dtype: np.dtype) -> np.ndarray:
    """Concatenate counts[i] values of `dtype` read at byte offsets starts[i] (vectorised)."""
    isz = dtype.itemsize
    nbytes = counts * isz
    first = np.repeat(starts - np.concatenate([[0], np.cumsum(nbytes)[:-1]]), nbytes)
    return buf[first + np.arange(int(nbytes.sum()))].view(dtype)


def _read_binary_ply_lists(path: Path) -> dict:
    """Binary PLY whose list properties vary in length (trimesh assumes one length): elements as
    {name: {"length", "properties", "data": {prop: array or list of arrays}}}."""
    blob = path.read_bytes()
    end = blob.index(b"end_header")
    end = blob.index(b"\n", end) + 1
    lines = blob[:end].decode("ascii").splitlines()
    big = any("binary_big_endian" in ln for ln in lines)
    bo = ">" if big else "<"
    elements: dict = {}
    for ln in lines:
        tok = ln.split()
        if tok and tok[0] == "element":
            cur = elements[tok[1]] = {"length": int(tok[2]), "properties": {}, "data": {}}
        elif tok and tok[0] == "property":
            cur["properties"][tok[-1]] = (tok[2], tok[3]) if tok[1] == "list" else tok[1]
    buf = np.frombuffer(blob, dtype=np.uint8)
    o = end
    for el_name, el in elements.items():
        props = list(el["properties"].items())
        is_list = np.array([isinstance(t, tuple) for _, t in props])
        size = np.array([np.dtype(_PLY_TYPES[t[1] if isinstance(t, tuple) else t]).itemsize for _, t in props])
        csize = np.array([np.dtype(_PLY_TYPES[t[0]]).itemsize if isinstance(t, tuple) else 0 for _, t in props])
        offsets, o = _ply_record_offsets(buf, o, el["length"], is_list, size, csize, big)
        if o < 0 or o > len(buf):
            raise ValueError(f"PLY element '{el_name}': the data ends before its {el['length']} records")
        for p, (name, t) in enumerate(props):
            if isinstance(t, tuple):
                counts = _gather(buf, offsets[:, p], np.ones(el["length"], np.int64),
                                 np.dtype(bo + _PLY_TYPES[t[0]])).astype(np.int64)
                flat = _gather(buf, offsets[:, p] + csize[p], counts, np.dtype(bo + _PLY_TYPES[t[1]]))
                el["data"][name] = np.split(flat, np.cumsum(counts)[:-1])
            else:
                el["data"][name] = _gather(buf, offsets[:, p], np.ones(el["length"], np.int64),
                                           np.dtype(bo + _PLY_TYPES[t]))
    return elements


def _read_ply(path: Path) -> _RawMesh:
    try:
        with open(path, "rb") as fh:
            elements = load_ply(fh, skip_materials=True, fix_texture=False)["metadata"]["_ply_raw"]
    except ValueError as exc:
        if "unexpected length" not in str(exc):
            raise
        elements = _read_binary_ply_lists(path)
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
    polys = _column(fdata, key)
    if isinstance(polys, list) or polys.dtype == object:
        polys = [np.asarray(q, dtype=np.int64) for q in polys]
        if len({len(q) for q in polys}) == 1:
            polys = np.array(polys, dtype=np.int64).reshape(face["length"], -1)
    else:
        polys = np.asarray(polys, dtype=np.int64).reshape(face["length"], -1)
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
    return raw


def _read_text_lines(path: Path) -> list[str]:
    text = path.read_bytes().decode("utf-8", errors="strict")
    return [ln.split("#", 1)[0].strip() for ln in text.splitlines()]


def _polygons_from_rows(rows: list[list[int]]):
    sizes = {len(r) for r in rows}
    if len(sizes) == 1:
        return np.array(rows, dtype=np.int64).reshape(len(rows), -1)
    return [np.array(r, dtype=np.int64) for r in rows]


def _read_obj(path: Path) -> _RawMesh:
    # Own parse (trimesh reorders the halves of quads); 'v x y z [r g b]' and 'f a[/b[/c]] ...'.
    verts, faces = [], []
    lines = _read_text_lines(path)
    for ln in lines:
        if ln.startswith("v "):
            verts.append(ln.split()[1:7])
        elif ln.startswith("f "):
            faces.append([int(t.split("/", 1)[0]) for t in ln.split()[1:]])
    widths = {len(v) for v in verts}
    if len(widths) > 1:
        verts = [v[:3] for v in verts]
    vertices = np.array(verts, dtype=np.float64).reshape(len(verts), -1)
    colors = None
    if vertices.shape[1] >= 6:
        colors = _colors01(vertices[:, 3:6])
    vertices = vertices[:, :3] if len(verts) else np.zeros((0, 3))
    n = len(vertices)
    # OBJ indices are 1-based; negative ones count back from the end of the vertex list.
    rows = [[i - 1 if i > 0 else n + i for i in f] for f in faces]
    polys = _polygons_from_rows(rows) if rows else np.zeros((0, 3), dtype=np.int64)
    raw = _RawMesh(vertices, polys, vertex_colors=colors)
    if colors is None and isinstance(polys, np.ndarray) and polys.shape[1] == 3 and \
            any(ln.startswith("mtllib") for ln in lines):
        raw.face_colors = _obj_material_colors(path, polys)
        raw.colour_source = "material/texture (sampled at vertices, averaged to faces)"
    return raw


def _obj_material_colors(path: Path, faces: np.ndarray) -> np.ndarray | None:
    """Face colours (F,3) of an all-triangle OBJ from its materials/texture via trimesh (texture sampled
    at the vertices, averaged per face), or None when trimesh's faces do not match the file's."""
    tm = trimesh.load(path, process=False, maintain_order=True, force="mesh")
    if len(tm.faces) != len(faces):
        return None
    fc, vc = _visual_colors(tm)
    if fc is None and vc is None:
        return None
    return fc if fc is not None else vc[tm.faces].mean(axis=1)


def _read_off(path: Path) -> _RawMesh:
    # Own parse (trimesh drops OFF colours and reorders mixed polygon sizes).
    lines = [ln for ln in _read_text_lines(path) if ln]
    head = lines[0].split()
    if not head or not head[0].upper().endswith("OFF"):
        raise InputError(f"{path}: not an OFF file (first line {lines[0][:40]!r}); check the file format")
    rest = head[1:] if len(head) > 1 else lines[1].split()
    body = lines[1:] if len(head) > 1 else lines[2:]
    nv, nf = int(rest[0]), int(rest[1])
    vrows = [ln.split() for ln in body[:nv]]
    frows = [ln.split() for ln in body[nv:nv + nf]]
    if len(vrows) < nv or len(frows) < nf:
        raise InputError(f"{path}: OFF header announces {nv} vertices and {nf} faces but the file ends early; "
                        "the file is truncated, re-export it")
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


def _visual_colors(mesh: trimesh.Trimesh) -> tuple[np.ndarray | None, np.ndarray | None]:
    """(face colours (F,3), vertex colours (V,3)) in [0, 1] from a trimesh visual; textures are sampled."""
    visual = mesh.visual
    if visual is None or not visual.defined:
        return None, None
    if visual.kind == "texture":
        visual = visual.to_color()
    if visual.kind == "face":
        return visual.face_colors[:, :3] / 255.0, None
    if visual.kind == "vertex":
        return None, visual.vertex_colors[:, :3] / 255.0
    return None, None


def _read_gltf(path: Path) -> _RawMesh:
    scene = trimesh.load(path, process=False, force="scene")
    meshes = [g for g in scene.dump() if isinstance(g, trimesh.Trimesh)]
    if not meshes:
        return _RawMesh(np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64))
    offsets = np.cumsum([0] + [len(m.vertices) for m in meshes])[:-1]
    vertices = np.concatenate([m.vertices for m in meshes]).astype(np.float64)
    faces = np.concatenate([m.faces + o for m, o in zip(meshes, offsets)]).astype(np.int64)
    cols = [_visual_colors(m) for m in meshes]
    fcols = None
    if all(fc is not None or vc is not None for fc, vc in cols):
        # Mixed sources: bring every geometry to face colours.
        fcols = np.concatenate([fc if fc is not None else vc[m.faces].mean(axis=1)
                                for (fc, vc), m in zip(cols, meshes)])
    return _RawMesh(vertices, faces, face_colors=fcols, colour_source="glTF visuals (per face)")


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


def load_mesh(path: str | Path, params: MeshParams = MeshParams()) -> ProxyMesh:
    """Read and validate a proxy mesh (PLY ascii/binary incl. SUM-format per-face `label`, OBJ, OFF,
    GLB/GLTF) into a ProxyMesh in the LOCAL frame.

    Polygons are fan-triangulated in file order, degenerate triangles (repeated index or zero area) are
    dropped; both are counted in `report`. Colours: face colours, else vertex colours averaged to faces,
    else a warning and neutral grey 0.5. SUM labels are folded with `labels.fold_sum_labels`.
    Raises InputError for a missing/unreadable file, no faces, bad indices, NaN/inf coordinates, labels out
    of SUM range and extents outside [params.min_extent_m, params.max_extent_m].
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
        raise InputError(f"{path}: face vertex indices range over [{int(tri.min())}, {int(tri.max())}] but the "
                        f"mesh has {len(vertices)} vertices; the file is corrupt, re-export it")
    used = vertices[np.unique(tri)]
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

    v = local[tri]
    area = 0.5 * np.linalg.norm(np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]), axis=1)
    repeated = (tri[:, 0] == tri[:, 1]) | (tri[:, 1] == tri[:, 2]) | (tri[:, 0] == tri[:, 2])
    keep = ~repeated & (area > _MIN_AREA_M2)
    kept_index = np.flatnonzero(keep)
    faces = tri[keep]

    report = {"n_input_vertices": int(len(vertices)), "n_input_polygons": int(n_poly),
              "n_input_faces": int(len(tri)), "triangulated": int(np.count_nonzero(np.bincount(src) > 1)),
              "short_polygons_dropped": n_short, "degenerate_dropped": int((~keep).sum()),
              "n_faces": int(len(faces)), "extent_m": [float(x) for x in hi - lo]}
    if raw.face_colors is not None:
        colors = raw.face_colors[src[keep]]
        report["colour_source"] = raw.colour_source or "face"
    elif raw.vertex_colors is not None:
        colors = raw.vertex_colors[faces].mean(axis=1)
        report["colour_source"] = "vertex (averaged to faces)"
    else:
        warnings.warn(f"{path}: the mesh has no face or vertex colours; using neutral grey "
                      f"{_NEUTRAL_GREY}, colour features will carry no information", stacklevel=2)
        colors = np.full((len(faces), 3), _NEUTRAL_GREY)
        report["colour_source"] = "none (neutral grey)"
    gt = None
    if raw.labels is not None:
        try:
            gt = fold_sum_labels(raw.labels[src[keep]])
        except ValueError as exc:
            raise InputError(f"{path}: per-face 'label' {exc}; fix the labels or remove the label property") from exc
        report["labels"] = "SUM label (folded)"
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
    return _atomic_write(path, data)

