"""Camera model: GSD of a distance, footprint, pitch/yaw convention, camera basis, frustum."""

import numpy as np
import pytest

from semplan_ops.viewpoints.camera import (camera_basis, direction_from_pitch_yaw, footprint_m, gsd_from_distance,
                                           half_fov_tangents, in_frustum_pairs, pitch_yaw_from_direction)
from semplan_ops.core.params import CameraParams

CAM = CameraParams()


def test_gsd_distance_mavic3e():
    # DESIGN.md: 15 m <-> 0.4125 cm with 3.3 um pixels and a 12 mm lens.
    assert gsd_from_distance(15.0, CAM) == pytest.approx(0.004125, abs=1e-12)
    np.testing.assert_allclose(gsd_from_distance(np.array([15.0, 30.0]), CAM), [0.004125, 0.00825], rtol=1e-12)


def test_footprint_at_15m():
    w, h = footprint_m(15.0, CAM)
    assert w == pytest.approx(0.004125 * 5280)
    assert h == pytest.approx(0.004125 * 3956)
    tx, ty = half_fov_tangents(CAM)
    assert 2 * 15.0 * tx == pytest.approx(w)
    assert 2 * 15.0 * ty == pytest.approx(h)


def test_pitch_yaw_convention():
    dirs = np.array([[0, 0, -1], [1, 0, 0], [0, 1, 0], [0, -1, 0], [-1, 0, 0], [1, 0, -1]], dtype=float)
    pitch, yaw = pitch_yaw_from_direction(dirs, fallback_yaw_deg=33.0)
    np.testing.assert_allclose(pitch, [-90, 0, 0, 0, 0, -45], atol=1e-9)
    # nadir takes the fallback heading; east 90, north 0, south 180, west 270.
    np.testing.assert_allclose(yaw, [33, 90, 0, 180, 270, 90], atol=1e-9)
    np.testing.assert_allclose(direction_from_pitch_yaw(pitch[1:], yaw[1:]),
                               dirs[1:] / np.linalg.norm(dirs[1:], axis=1, keepdims=True), atol=1e-12)


def test_camera_basis_landscape():
    forward, right, up = camera_basis([-90.0, 0.0, -30.0], [90.0, 180.0, 45.0])
    np.testing.assert_allclose(right[:, 2], 0, atol=1e-12)  # roll 0: image x is horizontal
    np.testing.assert_allclose(np.einsum("ij,ij->i", right, forward), 0, atol=1e-12)
    np.testing.assert_allclose(np.einsum("ij,ij->i", up, forward), 0, atol=1e-12)
    # nadir heading east: image up points east, image right points south.
    np.testing.assert_allclose(up[0], [1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(right[0], [0, -1, 0], atol=1e-12)
    # horizontal view: image up is +z.
    np.testing.assert_allclose(up[1], [0, 0, 1], atol=1e-12)


def test_frustum_excludes_points_outside_fov():
    tx, ty = half_fov_tangents(CAM)
    pos = np.array([[0.0, 0.0, 15.0]])
    # nadir, heading north: image x (right) = east, image up = north.
    pts = np.array([[15 * tx * 0.99, 0, 0], [15 * tx * 1.01, 0, 0], [0, 15 * ty * 0.99, 0],
                    [0, 15 * ty * 1.01, 0], [0, 0, 20.0]])
    pairs = in_frustum_pairs(pts, np.repeat(pos, len(pts), 0), np.full(len(pts), -90.0), np.zeros(len(pts)), CAM)
    np.testing.assert_array_equal(pairs, [True, False, True, False, False])
