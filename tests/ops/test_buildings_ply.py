"""buildings.ply: the building models as their consumers (trimesh, our own reader) load them."""

from __future__ import annotations

import numpy as np
import pytest
from trimesh.exchange.ply import load_ply

from semplan_ops.core.labels import BUILDING
from semplan_ops.core.mesh_io import load_mesh
from semplan_ops.mission.buildings_ply import buildings_ply_bytes


def test_polygons_ply_writes_polygonal_faces_in_the_input_frame(tmp_path):
    origin = np.array([500000.0, 6700000.0, 10.0])
    quad = np.array([[0, 0, 0], [8, 0, 0], [8, 6, 0], [0, 6, 0]], dtype=np.float64)
    pent = np.array([[0, 0, 0], [8, 0, 0], [8, 0, 5], [4, 0, 8], [0, 0, 5]], dtype=np.float64)
    out = tmp_path / "b.ply"
    out.write_bytes(buildings_ply_bytes([quad, pent], origin))
    with open(out, "rb") as fh:
        raw = load_ply(fh)["metadata"]["_ply_raw"]
    sizes = [len(f) for f in raw["face"]["data"]["vertex_indices"]]
    assert sizes == [4, 5]
    back = load_mesh(out)
    assert back.report["triangulated"] == 2 and len(back.faces) == 2 + 3
    assert np.allclose(back.vertices + back.origin, np.concatenate([quad, pent]) + origin)
    assert (back.gt_labels == BUILDING).all()
    assert back.face_areas().sum() == pytest.approx(48.0 + 8 * 5 + 0.5 * 8 * 3)

