"""Chunked and batched paths (issue 18, memory) give exactly the result of one big batch."""

import numpy as np
import pandas as pd
import pytest

import semplan_ops.safety.skyview as skyview
import semplan_ops.targets.outlines as outlines
import semplan_ops.viewpoints.reconstructability as recon
from semplan_ops.core.labels import fold_sum_labels
from semplan_ops.core.params import CameraParams, FeatureParams, SegmentationParams, SynthParams, TargetParams
from semplan_ops.segmentation.planes import segment_planes
from semplan_ops.synthetic.generator import generate_site


@pytest.fixture(scope="module")
def site():
    """A small synthetic site with its plane segments and (ground-truth) planner labels."""
    s = generate_site(5, SynthParams(size_m=80.0, n_buildings=2, include_tower=False))
    segments = segment_planes(s.vertices, s.faces, s.face_colors, SegmentationParams())
    return s, segments, fold_sum_labels(s.labels.astype(np.int64))


def _views(s, n, seed=1, distance=15.0):
    """n view positions, pitch and yaw: `distance` m out along the normals of random faces, looking back."""
    tri = s.vertices[s.faces]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    pick = np.random.default_rng(seed).choice(len(s.faces), n, replace=False)
    target = tri[pick].mean(axis=1)
    pos = target + distance * normal[pick]
    d = target - pos
    pitch = np.degrees(np.arcsin(d[:, 2] / np.linalg.norm(d, axis=1)))
    yaw = np.degrees(np.arctan2(d[:, 0], d[:, 1]))
    return pos, pitch, yaw


def test_terrain_polygons_union_batches_give_the_same_table(site, monkeypatch):
    s, segments, labels = site
    args = (s.vertices, s.faces, segments.face_segment, segments.table(), labels, TargetParams())
    whole = outlines.terrain_polygons(*args)
    monkeypatch.setattr(outlines, "_UNION_BATCH", 40)
    batched = outlines.terrain_polygons(*args)
    assert len(whole) > 5
    pd.testing.assert_frame_equal(batched.drop(columns="segment_ids"), whole.drop(columns="segment_ids"))
    assert all(np.array_equal(a, b) for a, b in zip(batched["segment_ids"], whole["segment_ids"]))


def test_visibility_view_blocks_and_ray_chunks_give_the_same_matrix(site, monkeypatch):
    s, _, _ = site
    rc = recon.MeshRaycaster(s.vertices, s.faces)
    tri = s.vertices[s.faces]
    samples = tri.mean(axis=1)
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    pos, pitch, yaw = _views(s, 40)
    whole = recon.visibility(samples, normals, pos, pitch, yaw, rc, CameraParams(), 40.0)
    monkeypatch.setattr(recon, "_VIEW_BLOCK", 3)
    monkeypatch.setattr(recon, "_RAY_CHUNK", 997)
    chunked = recon.visibility(samples, normals, pos, pitch, yaw, rc, CameraParams(), 40.0)
    assert whole.nnz > 1000
    assert np.array_equal(chunked.indptr, whole.indptr) and np.array_equal(chunked.indices, whole.indices)


def test_sky_view_ray_chunks_give_the_same_ratios(site, monkeypatch):
    s, _, _ = site
    rc = recon.MeshRaycaster(s.vertices, s.faces)
    bound = skyview.HeightBound.from_mesh(s.vertices, s.faces)
    pos, _, _ = _views(s, 30, distance=4.0)
    whole = [skyview.sky_view_ratio(rc, pos, 64, hb) for hb in (None, bound)]
    monkeypatch.setattr(skyview, "_RAY_CHUNK", 1000)
    chunked = [skyview.sky_view_ratio(rc, pos, 64, hb) for hb in (None, bound)]
    assert whole[0].min() < 0.9
    np.testing.assert_array_equal(chunked[0], whole[0])
    np.testing.assert_array_equal(chunked[1], whole[0])


def test_energy_graph_leg_chunks_give_the_same_graph(site, monkeypatch):
    from semplan_ops.core.params import RouteParams
    from semplan_ops.route import energy
    from semplan_ops.safety.shell import ShellCollider, build_dsm_shell

    s, _, _ = site
    collider = ShellCollider(build_dsm_shell(s.vertices, s.faces, 1.0))
    pos, pitch, yaw = _views(s, 60, distance=12.0)
    pos[:30, 2] = np.maximum(pos[:30, 2], collider.shell.elevation.max() + 6.0)
    views = pd.DataFrame({"view_id": np.arange(60), "x": pos[:, 0], "y": pos[:, 1], "z": pos[:, 2],
                          "pitch_deg": pitch, "yaw_deg": yaw, "strip_id": np.repeat(np.arange(20), 3) - 5,
                          "strip_order": np.tile(np.arange(3), 20)})
    views.loc[views["strip_id"] < 0, "strip_id"] = -1
    home = energy.check_home(np.r_[s.bounds[:2] + 2.0, collider.shell.elevation.max() + 6.0], collider)
    model = energy.EnergyModel.from_params(RouteParams())
    whole = energy.build_energy_graph(views, collider, 5.0, model, home).to_arrays()
    monkeypatch.setattr(energy, "_LEG_CHUNK", 37)
    chunked = energy.build_energy_graph(views, collider, 5.0, model, home).to_arrays()
    assert len(whole["cost"]) > 40 and len(whole["detour_keys"]) > 0
    assert whole.keys() == chunked.keys()
    for key in whole:
        np.testing.assert_array_equal(chunked[key], whole[key])
