"""Face colours from texture atlases: the mean of the texture over each triangle.

Photogrammetric meshes (SUM tiles, OBJ/glTF exports of Metashape, ContextCapture, RealityCapture) carry
their photographed colour in texture atlases addressed by per-corner (u, v) coordinates, not per face.
A face's colour here is the mean of its texture over the triangle, estimated from `samples_per_face`
equal-area samples (the centroids of the n x n subdivision of the triangle, n = `SUBDIVISION`) each
read from the level of a box-filtered mip pyramid whose texel matches the sample's share of the
triangle's texel area, so large triangles average their whole footprint and small ones read one texel.

Convention: u to the right, v UP from the bottom row of the image (OBJ, PLY/SUM; trimesh converts glTF
to it). Coordinates outside [0, 1] wrap (repeat).
"""

from __future__ import annotations

import numpy as np
from PIL import Image

#: Each triangle is subdivided n x n times; a sample at every sub-triangle centroid (n^2 equal areas),
#: each read from the mip level whose texel covers its sub-triangle, so 4 samples average the whole
#: triangle (9 gave the same SUM class means to 0.3 levels at twice the time).
SUBDIVISION = 2


def _subdivision_barycentrics(n: int) -> np.ndarray:
    """Barycentric weights (n^2, 3) of the centroids of the n x n sub-triangles (all of equal area)."""
    pts = []
    for i in range(n):
        for j in range(n - i):
            pts.append(((i + 1 / 3) / n, (j + 1 / 3) / n))
            if i + j <= n - 2:
                pts.append(((i + 2 / 3) / n, (j + 2 / 3) / n))
    a = np.array(pts)
    return np.column_stack([1.0 - a.sum(axis=1), a[:, 0], a[:, 1]])


def mip_pyramid(image: Image.Image) -> list[np.ndarray]:
    """Box-filtered pyramid of an image: level 0 = the image as (H, W, 3) uint8 RGB, level L+1 = level L
    averaged over 2 x 2 texels, down to a 1 x 1 level."""
    img = image.convert("RGB")
    levels = [np.asarray(img)]
    while min(img.size) > 1:
        img = img.reduce(2)
        levels.append(np.asarray(img))
    return levels


def texture_face_colors(corner_uv: np.ndarray, face_texture: np.ndarray,
                        pyramids: list[list[np.ndarray] | None]) -> tuple[np.ndarray, np.ndarray]:
    """Mean texture colour of every triangle.

    corner_uv (F, 3, 2) float (u, v) of each face corner; face_texture (F,) int index into `pyramids`
    (the texture of each face, -1 = none); pyramids: one `mip_pyramid` per texture, None for a texture
    that could not be read. Returns colours (F, 3) float64 RGB in [0, 1] (NaN where the face has no
    readable texture) and has_texture (F,) bool.
    """
    corner_uv = np.asarray(corner_uv, dtype=np.float64)
    face_texture = np.asarray(face_texture, dtype=np.int64)
    n_faces = len(face_texture)
    out = np.full((n_faces, 3), np.nan)
    bary = _subdivision_barycentrics(SUBDIVISION)
    n_samples = len(bary)
    for t, levels in enumerate(pyramids):
        if levels is None:
            continue
        sel = np.flatnonzero(face_texture == t)
        if not len(sel):
            continue
        uv = corner_uv[sel]
        h0, w0 = levels[0].shape[:2]
        # Texel footprint of one sample -> pyramid level whose texel side is at most the sample's side.
        e1, e2 = uv[:, 1] - uv[:, 0], uv[:, 2] - uv[:, 0]
        texel_area = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]) * (w0 * h0) / n_samples
        level = np.clip(np.floor(0.5 * np.log2(np.maximum(texel_area, 1.0))), 0, len(levels) - 1).astype(np.int64)
        pts = np.einsum("sk,fkc->fsc", bary, uv)  # (f, S, 2)
        pts -= np.floor(pts) * ((pts < 0.0) | (pts > 1.0))  # wrap coordinates outside [0, 1]
        acc = np.empty((len(sel), 3))
        for lev in np.unique(level):
            rows_f = np.flatnonzero(level == lev)
            img = levels[lev]
            h, w = img.shape[:2]
            p = pts[rows_f]
            col = np.clip((p[..., 0] * w).astype(np.int64), 0, w - 1)
            row = np.clip(((1.0 - p[..., 1]) * h).astype(np.int64), 0, h - 1)
            acc[rows_f] = img[row, col].reshape(len(rows_f), n_samples, 3).mean(axis=1)
        out[sel] = acc / 255.0
    return out, ~np.isnan(out[:, 0])
