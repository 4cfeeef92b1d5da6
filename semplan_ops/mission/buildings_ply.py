"""`buildings.ply`: the lightweight polygonal building models (Polyfit or fallback) for MeshLab / CloudCompare."""

from __future__ import annotations

import numpy as np

from semplan_ops.core.errors import InfeasiblePlanError
from semplan_ops.core.labels import BUILDING, class_colors


def buildings_ply_bytes(polygons: list[np.ndarray], origin: np.ndarray) -> bytes:
    """Planar polygons (building model faces) as a PLY of polygonal faces in the INPUT frame. polygons: list of (k,3) float64 LOCAL vertex loops (k >= 3, CCW seen from outside);
    origin (3,) float64 is added back. Faces get the building display colour and label 3."""
    polys = [np.asarray(q, dtype=np.float64).reshape(-1, 3) for q in polygons]
    short = [i for i, q in enumerate(polys) if len(q) < 3]
    if short:
        raise InfeasiblePlanError(f"buildings.ply: polygon {short[0]} has fewer than 3 vertices")
    sizes = [len(q) for q in polys]
    vertices = (np.concatenate(polys) if polys else np.zeros((0, 3))) + np.asarray(origin, dtype=np.float64)
    starts = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64)
    faces = [np.arange(s, s + k) for s, k in zip(starts, sizes)]
    rgb = class_colors(np.array([BUILDING]))[0]
    # ASCII: binary PLY readers (trimesh among them) assume one list length for all faces.
    header = ["ply", "format ascii 1.0", "comment semplan building models", f"element vertex {len(vertices)}",
              "property double x", "property double y", "property double z", f"element face {len(faces)}",
              "property list uchar int vertex_indices", "property uchar red", "property uchar green",
              "property uchar blue", "property int label", "end_header"]
    rows = [f"{x!r} {y!r} {z!r}" for x, y, z in vertices.tolist()]
    rows += [f"{len(f)} {' '.join(map(str, f.tolist()))} {rgb[0]} {rgb[1]} {rgb[2]} {BUILDING}" for f in faces]
    return ("\n".join(header + rows) + "\n").encode("ascii")
