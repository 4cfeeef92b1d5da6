"""buildings.ply as its consumers load it: trimesh (one watertight body per building id) and our reader."""

from __future__ import annotations

import io

import numpy as np
import pytest
import trimesh
from trimesh.exchange.ply import load_ply

from semplan_ops.core.errors import InfeasiblePlanError
from semplan_ops.core.labels import BUILDING
from semplan_ops.core.mesh_io import load_mesh
from semplan_ops.mission.buildings_ply import buildings_ply_bytes
from semplan_ops.mission.validate import check_buildings_mesh

ORIGIN = np.array([500000.0, 6700000.0, 10.0])


def _prism(outline, height, offset=(0.0, 0.0), noise=0.0, seed=0):
    """Polygons (floor, roof, walls) of a vertical prism over a CCW outline, each with its own vertex copies
    (as Polyfit writes them), optionally jittered below the weld tolerance."""
    rng = np.random.default_rng(seed)
    ring = np.asarray(outline, dtype=np.float64) + offset
    n = len(ring)
    bottom = np.column_stack([ring, np.zeros(n)])
    top = np.column_stack([ring, np.full(n, height)])
    polys = [bottom[::-1].copy(), top.copy()]
    for i in range(n):
        j = (i + 1) % n
        polys.append(np.array([bottom[i], bottom[j], top[j], top[i]]))
    return [p + rng.normal(0.0, noise, p.shape) for p in polys]


def _write(polys, ids, tmp_path):
    path = tmp_path / "buildings.ply"
    path.write_bytes(buildings_ply_bytes(polys, ids, ORIGIN))
    return path


def test_each_building_is_one_watertight_body_in_trimesh(tmp_path):
    box = _prism([[0, 0], [8, 0], [8, 6], [0, 6]], 5.0)
    ell = _prism([[0, 0], [10, 0], [10, 4], [4, 4], [4, 9], [0, 9]], 7.0, offset=(20.0, 0.0), noise=1e-5, seed=1)
    polys = box + ell
    ids = [3] * len(box) + [7] * len(ell)
    path = _write(polys, ids, tmp_path)
    mesh = trimesh.load(path, process=False)
    with open(path, "rb") as fh:
        raw = load_ply(fh)["metadata"]["_ply_raw"]["face"]["data"]
    bid = np.asarray(raw["building_id"]).reshape(-1)
    assert len(bid) == len(mesh.faces) and set(bid.tolist()) == {3, 7}
    problems, figures = check_buildings_mesh(mesh, bid)
    assert problems == [] and figures == {"n_buildings": 2, "n_watertight": 2}
    bodies = mesh.split(only_watertight=True)  # the crash of issue 17: colours now per triangle
    assert len(bodies) == 2
    volumes = sorted(b.volume for b in bodies)
    assert volumes == pytest.approx(sorted([8 * 6 * 5.0, (10 * 4 + 4 * 5) * 7.0]), rel=1e-4)
    assert np.asarray(raw["polygon_id"]).max() == len(polys) - 1
    # our own reader: input frame, building label, the same surface area
    back = load_mesh(path)
    assert (back.gt_labels == BUILDING).all()
    assert back.face_areas().sum() == pytest.approx(mesh.area, rel=1e-9)
    assert np.allclose(back.vertices.min(axis=0) + back.origin, ORIGIN, atol=1e-3)


def test_open_model_is_reported_not_hidden(tmp_path):
    box = _prism([[0, 0], [8, 0], [8, 6], [0, 6]], 5.0)[1:]  # no floor
    mesh = trimesh.load(_write(box, [1] * len(box), tmp_path), process=False)
    problems, figures = check_buildings_mesh(mesh, np.ones(len(mesh.faces), dtype=int))
    assert figures["n_watertight"] == 0 and "building 1" in problems[0]


def test_bad_polygons_are_refused():
    with pytest.raises(InfeasiblePlanError, match="fewer than 3 vertices"):
        buildings_ply_bytes([np.zeros((2, 3))], [0], ORIGIN)
    with pytest.raises(InfeasiblePlanError, match="2 polygons but 1 building ids"):
        buildings_ply_bytes([np.eye(3), np.eye(3)], [0], ORIGIN)
