"""Proxy-mesh input and output: loading with validation (PLY, OBJ, OFF, GLB/GLTF, SUM-format PLY) and
atomic writers for labelled meshes, segmentation results and building polygons.

All loaded arrays are in the LOCAL frame: input coordinates minus a float64 `origin` (rounded bounding-box
centre in x, y; rounded minimum in z), so large projected offsets (UTM) lose no precision.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np
import tomli_w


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


def _polygon_ply_bytes(vertices: np.ndarray, faces: list[np.ndarray] | np.ndarray, colors_u8: np.ndarray,
                       labels: np.ndarray | None, comments: tuple[str, ...] = ()) -> bytes:
    """Binary little-endian PLY: vertex double x, y, z; face list uchar int vertex_indices, uchar
    red, green, blue[, int label]. `faces` is (F,3) int or a list of index arrays (polygons)."""
    vertices = np.ascontiguousarray(vertices, dtype="<f8")
    if isinstance(faces, np.ndarray):
        sizes = np.full(len(faces), faces.shape[1] if faces.ndim == 2 else 0, dtype=np.int64)
        flat = faces.reshape(-1).astype("<i4")
    else:
        sizes = np.array([len(f) for f in faces], dtype=np.int64)
        flat = np.concatenate([np.asarray(f, dtype="<i4") for f in faces]) if faces else np.zeros(0, "<i4")
    if (sizes > 255).any():
        raise ValueError("PLY writer: a polygon has more than 255 vertices")
    header = ["ply", "format binary_little_endian 1.0", *[f"comment {c}" for c in comments],
              f"element vertex {len(vertices)}", "property double x", "property double y", "property double z",
              f"element face {len(sizes)}", "property list uchar int vertex_indices",
              "property uchar red", "property uchar green", "property uchar blue"]
    if labels is not None:
        header.append("property int label")
    header.append("end_header")
    # Faces of different sizes: build each record as bytes in one vectorised pass over a byte buffer.
    rec = 1 + 4 * sizes + 3 + (4 if labels is not None else 0)
    start = np.concatenate([[0], np.cumsum(rec)[:-1]]).astype(np.int64)
    buf = np.zeros(int(rec.sum()), dtype=np.uint8)
    buf[start] = sizes.astype(np.uint8)
    idx_bytes = flat.view(np.uint8)
    corner = np.repeat(start + 1, 4 * sizes) + (np.arange(4 * sizes.sum()) - np.repeat(
        np.concatenate([[0], np.cumsum(4 * sizes)[:-1]]), 4 * sizes))
    buf[corner] = idx_bytes
    col_at = start + 1 + 4 * sizes
    buf[col_at[:, None] + np.arange(3)] = colors_u8
    if labels is not None:
        lab = np.asarray(labels, dtype="<i4").view(np.uint8).reshape(-1, 4)
        buf[(col_at + 3)[:, None] + np.arange(4)] = lab
    return ("\n".join(header) + "\n").encode("ascii") + vertices.tobytes() + buf.tobytes()


def write_labelled_ply(path: str | Path, vertices: np.ndarray, faces: np.ndarray, face_colors: np.ndarray,
                       face_labels: np.ndarray) -> Path:
    """Write a triangle mesh as SUM-style binary PLY (atomic): vertices (V,3) float64 in the file's frame,
    faces (F,3) int, face_colors (F,3) float RGB in [0, 1] or uint8, face_labels (F,) int SUM codes."""
    faces = np.asarray(faces, dtype=np.int64)
    if len(face_colors) != len(faces) or len(face_labels) != len(faces):
        raise ValueError(f"write_labelled_ply: {len(faces)} faces but {len(face_colors)} colours and "
                         f"{len(face_labels)} labels; give one colour and one label per face")
    data = _polygon_ply_bytes(vertices, faces, _rgb_uint8(face_colors), np.asarray(face_labels),
                              ("label -1 unclassified", "label 1 ground", "label 2 vegetation",
                               "label 3 building", "label 4 water"))
    return _atomic_write(path, data)


def write_site_toml(path: str | Path, site: dict, comment: str = "") -> Path:
    """Write a `site.toml` holding the `[site]` table `site` (atomic); `comment` becomes a leading # line."""
    text = (f"# {comment}\n" if comment else "") + tomli_w.dumps({"site": site})
    return _atomic_write(path, text.encode("utf-8"))
