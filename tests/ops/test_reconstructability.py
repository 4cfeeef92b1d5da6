"""Reconstructability (Smith et al. 2018, §3.4.2), visibility and the open3d ray caster."""

import math

import numpy as np
import pytest
import scipy.sparse as sp
import trimesh

from semplan_ops.viewpoints.camera import in_frustum_pairs, pitch_yaw_from_direction
from semplan_ops.core.params import CameraParams
from semplan_ops.viewpoints.reconstructability import (MeshRaycaster, ViewGains, pair_contribution, reconstructability,
    reconstructability_gain, visibility)
from semplan_ops.core.errors import InputError

CAM = CameraParams()


def ground_mesh(half=100.0):
    v = np.array([[-half, -half, 0], [half, -half, 0], [half, half, 0], [-half, half, 0]], dtype=float)
    return v, np.array([[0, 1, 2], [0, 2, 3]])


def looking_at(positions, target):
    d = np.asarray(target, dtype=float) - positions
    return pitch_yaw_from_direction(d)


def hand_value(alpha, theta, d, d_max):
    w1 = 1 / (1 + math.exp(-32 * (alpha - math.pi / 16)))
    w2 = 1 - min(d / d_max, 1)
    w3 = 1 - 1 / (1 + math.exp(-8 * (alpha - math.pi / 4)))
    return w1 * w2 * w3 * math.cos(theta)


def test_two_views_90_degree_parallax_head_on():
    # Sample at the origin facing up; two views 15 m away at +-45 deg from the normal: alpha = 90 deg,
    # theta = 45 deg, d = 15 m, d_max = 30 m.
    s, n = np.zeros((1, 3)), np.array([[0.0, 0.0, 1.0]])
    r = 15 / math.sqrt(2)
    pos = np.array([[r, 0, r], [-r, 0, r]])
    pitch, yaw = looking_at(pos, s[0])
    rc = MeshRaycaster(*ground_mesh())
    vis = visibility(s, n, pos, pitch, yaw, rc, CAM, d_max=30.0)
    assert vis.toarray().tolist() == [[True, True]]
    h = reconstructability(s, n, pos, vis, d_max=30.0)
    expected = hand_value(math.pi / 2, math.pi / 4, 15.0, 30.0)
    # by hand: w1 = 1/(1+e^(-32*7pi/16)) ~ 1, w2 = 0.5, w3 = 1/(1+e^(2pi)) = 0.001863, cos = 0.7071
    assert expected == pytest.approx(0.5 * (1 / (1 + math.exp(2 * math.pi))) * math.sqrt(0.5), rel=1e-9)
    assert h[0] == pytest.approx(expected, rel=1e-9)
    assert pair_contribution(s[0], n[0], pos[0], pos[1], 30.0) == pytest.approx(expected, rel=1e-9)


def test_h_is_sum_over_pairs_with_hand_angles():
    s, n = np.zeros(3), np.array([0.0, 0.0, 1.0])
    pos = np.array([[0, 0, 15.0], [5, 0, 15.0], [0, 8, 15.0]])
    vis = sp.csr_matrix(np.ones((1, 3), dtype=bool))
    h = reconstructability(s[None], n[None], pos, vis, d_max=30.0)[0]
    total = 0.0
    for i, j in [(0, 1), (0, 2), (1, 2)]:
        u, v = pos[i] - s, pos[j] - s
        alpha = math.acos(u @ v / np.linalg.norm(u) / np.linalg.norm(v))
        theta = max(math.acos(u @ n / np.linalg.norm(u)), math.acos(v @ n / np.linalg.norm(v)))
        total += hand_value(alpha, theta, max(np.linalg.norm(u), np.linalg.norm(v)), 30.0)
    assert h == pytest.approx(total, rel=1e-9)
    assert h > 0.5


def test_beyond_d_max_or_behind_contributes_nothing():
    s, n = np.zeros(3), np.array([0.0, 0.0, 1.0])
    assert pair_contribution(s, n, [0, 0, 15], [5, 0, 35], 30.0) == 0.0  # d > d_max
    assert pair_contribution(s, n, [0, 0, 15], [15, 0, -1], 30.0) == 0.0  # theta > 90 deg


def test_occluded_view_contributes_nothing():
    # A 10 m high wall at x = 3 between the sample and the second view.
    s, n = np.zeros((1, 3)), np.array([[0.0, 0.0, 1.0]])
    pos = np.array([[-5.0, 0, 14.0], [0, 5.0, 14.0], [12.0, 0, 4.0]])
    pitch, yaw = looking_at(pos, s[0])
    wall = trimesh.creation.box(extents=(0.3, 40, 10))
    wall.apply_translation((3.0, 0, 5.0))
    gv, gf = ground_mesh()
    mesh = trimesh.util.concatenate([wall, trimesh.Trimesh(gv, gf, process=False)])
    rc = MeshRaycaster(mesh.vertices, mesh.faces)
    vis = visibility(s, n, pos, pitch, yaw, rc, CAM, d_max=30.0)
    assert vis.toarray().tolist() == [[True, True, False]]
    h = reconstructability(s, n, pos, vis, 30.0)[0]
    assert h == pytest.approx(pair_contribution(s[0], n[0], pos[0], pos[1], 30.0), rel=1e-12)
    open_vis = visibility(s, n, pos, pitch, yaw, None, CAM, d_max=30.0)
    assert open_vis.toarray().all()
    assert reconstructability(s, n, pos, open_vis, 30.0)[0] > h


def test_visibility_frustum_backface_range():
    s, n = np.zeros((1, 3)), np.array([[0.0, 0.0, 1.0]])
    pos = np.array([[0, 0, 15.0], [0, 0, 15.0], [0, 0, -15.0], [0, 0, 40.0]])
    pitch = np.array([-90.0, 0.0, 90.0, -90.0])  # looks at s / looks away (north) / below the plane / too far
    vis = visibility(s, n, pos, pitch, np.zeros(4), None, CAM, d_max=30.0)
    assert vis.toarray().tolist() == [[True, False, False, False]]


def test_visibility_matches_dense_frustum():
    rng = np.random.default_rng(3)
    s = np.column_stack([rng.uniform(-30, 30, (400, 2)), np.zeros(400)])
    n = np.tile([0.0, 0.0, 1.0], (400, 1))
    pos = np.column_stack([rng.uniform(-30, 30, (60, 2)), rng.uniform(5, 25, 60)])
    pitch, yaw = rng.uniform(-90, -30, 60), rng.uniform(0, 360, 60)
    vis = visibility(s, n, pos, pitch, yaw, None, CAM, d_max=25.0).toarray()
    si, vi = (g.ravel() for g in np.meshgrid(np.arange(len(s)), np.arange(len(pos)), indexing="ij"))
    near = np.linalg.norm(s[si] - pos[vi], axis=1) <= 25.0
    dense = (in_frustum_pairs(s[si], pos[vi], pitch[vi], yaw[vi], CAM) & near).reshape(len(s), len(pos))
    assert vis.sum() > 100
    np.testing.assert_array_equal(vis, dense)


def test_gain_equals_h_difference():
    s = np.array([[0.0, 0, 0], [4.0, 0, 0]])
    n = np.tile([0.0, 0, 1], (2, 1))
    pos = np.array([[0, 0, 15.0], [6, 0, 15.0], [-3, 5, 14.0], [2, -6, 16.0]])
    vis = sp.csr_matrix(np.ones((2, 4), dtype=bool))
    selected = np.array([True, True, True, False])
    rows, gain = reconstructability_gain(3, s, n, pos, vis, selected, 30.0)
    h_before = reconstructability(s, n, pos[:3], vis[:, :3], 30.0)
    h_after = reconstructability(s, n, pos, vis, 30.0)
    np.testing.assert_array_equal(rows, [0, 1])
    np.testing.assert_allclose(gain, h_after - h_before, rtol=1e-12)
    assert (gain > 0).all()



def test_loss_equals_h_difference():
    # samples seeing different subsets of 6 views; removing views 1 and 4 (both selected) from the
    # selected views 0-4 lowers H by exactly H(selected) - H(selected without them)
    rng = np.random.default_rng(5)
    s = np.column_stack([rng.uniform(-5, 5, (8, 2)), np.zeros(8)])
    n = np.tile([0.0, 0, 1], (8, 1))
    pos = np.column_stack([rng.uniform(-10, 10, (6, 2)), rng.uniform(12, 18, 6)])
    dense = rng.random((8, 6)) < 0.8
    vis = sp.csr_matrix(dense)
    selected = np.array([True, True, True, True, True, False])
    removed = np.array([False, True, False, False, True, False])
    rows = np.array([0, 3, 5, 7])
    loss = ViewGains(s, n, pos, vis, 30.0).loss(removed, rows, selected)
    h_before = reconstructability(s, n, pos[selected], vis[:, selected], 30.0)
    left = selected & ~removed
    h_after = reconstructability(s, n, pos[left], vis[:, left], 30.0)
    np.testing.assert_allclose(loss, (h_before - h_after)[rows], rtol=1e-12, atol=1e-15)
    assert (loss > 0).any()

def test_raycaster_hits_and_occlusion():
    rc = MeshRaycaster(*ground_mesh())
    d = rc.first_hit_distance([[0, 0, 10.0], [0, 0, 10.0], [500, 0, 10.0]], [[0, 0, -1.0], [0, 0, 1.0], [0, 0, -1.0]])
    assert d[0] == pytest.approx(10.0, abs=1e-4)
    assert np.isinf(d[1]) and np.isinf(d[2])
    occ = rc.occluded([[0, 0, 5.0], [0, 0, 5.0], [0, 0, 5.0]], [[0, 0, -5.0], [0, 0, 0.0], [3, 0, 1.0]], eps=0.05)
    # through the plane / ending on it (within eps) / above it
    assert occ.tolist() == [True, False, False]


def test_bad_shapes_rejected():
    with pytest.raises(InputError, match="visible"):
        reconstructability(np.zeros((2, 3)), np.tile([0, 0, 1.0], (2, 1)), np.zeros((3, 3)),
                           sp.csr_matrix((3, 2), dtype=bool), 30.0)
    with pytest.raises(InputError, match="faces"):
        MeshRaycaster(np.zeros((3, 3)), np.array([[0, 1, 5]]))


def test_h_cap_keeps_threshold_test_exact():
    rng = np.random.default_rng(1)
    s = np.column_stack([rng.uniform(-5, 5, (50, 2)), np.zeros(50)])
    n = np.tile([0.0, 0, 1], (50, 1))
    pos = np.column_stack([rng.uniform(-15, 15, (40, 2)), rng.uniform(12, 18, 40)])
    vis = sp.csr_matrix(rng.random((50, 40)) < rng.uniform(0.02, 0.5, (50, 1)))
    exact = reconstructability(s, n, pos, vis, 30.0)
    capped = reconstructability(s, n, pos, vis, 30.0, h_cap=1.3)
    assert (exact < 1.3).any() and (exact >= 1.3).any()
    np.testing.assert_array_equal(capped >= 1.3, exact >= 1.3)
    np.testing.assert_allclose(capped[exact < 1.3], exact[exact < 1.3])
    assert (capped <= exact + 1e-12).all()
