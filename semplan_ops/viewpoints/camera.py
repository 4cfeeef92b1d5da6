"""Camera model: GSD of a distance, image footprint, angle convention, frustum test.

The one place where the camera-angle convention is written (DESIGN.md "Frames and conventions"):

- `pitch_deg`: gimbal pitch, 0 = horizontal, -90 = straight down, +ve = up (DJI convention);
- `yaw_deg`: heading, degrees clockwise from north (+y), in [0, 360);
- roll 0, landscape: the image width runs along the camera's right vector, which is horizontal.

The paper's pitch = acos(n_z), yaw = atan(n_y / n_x) of a target normal n are converted here: a view
at s + d n looks along -n, so its optical axis is -n and `pitch_yaw_from_direction(-n)` gives the angles.
"""

from __future__ import annotations

import math

import numpy as np

from semplan_ops.core.params import CameraParams

#: Below this horizontal component (of a unit axis) the heading is undefined and the fallback yaw is used.
_VERTICAL_EPS = 1e-9


def gsd_from_distance(distance_m, camera: CameraParams = CameraParams()):
    """Ground sample distance (m/pixel) at a photography distance (m): GSD = d * pixel_size / f."""
    return np.asarray(distance_m, dtype=np.float64) * camera.pixel_size_m / camera.focal_length_m


def footprint_m(distance_m, camera: CameraParams = CameraParams()) -> tuple[np.ndarray, np.ndarray]:
    """Image footprint (width_m, height_m) on a fronto-parallel plane at distance_m."""
    gsd = gsd_from_distance(distance_m, camera)
    return gsd * camera.width_px, gsd * camera.height_px


def half_fov_tangents(camera: CameraParams = CameraParams()) -> tuple[float, float]:
    """tan of the horizontal and vertical half fields of view."""
    return (camera.width_px * camera.pixel_size_m / 2 / camera.focal_length_m,
            camera.height_px * camera.pixel_size_m / 2 / camera.focal_length_m)


def pitch_yaw_from_direction(direction, fallback_yaw_deg=0.0) -> tuple[np.ndarray, np.ndarray]:
    """Optical-axis directions (N, 3) -> (pitch_deg (N,), yaw_deg (N,)) in the output convention.

    Straight up/down axes have no heading; they take `fallback_yaw_deg` (scalar or (N,)), e.g. the
    strip heading, which fixes how the landscape image lies on the ground.
    """
    d = np.atleast_2d(np.asarray(direction, dtype=np.float64))
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    pitch = np.degrees(np.arcsin(np.clip(d[:, 2], -1.0, 1.0)))
    horizontal = np.hypot(d[:, 0], d[:, 1])
    yaw = np.degrees(np.arctan2(d[:, 0], d[:, 1]))
    yaw = np.where(horizontal > _VERTICAL_EPS, yaw, np.broadcast_to(fallback_yaw_deg, yaw.shape))
    return pitch, np.mod(yaw, 360.0)


def direction_from_pitch_yaw(pitch_deg, yaw_deg) -> np.ndarray:
    """(pitch_deg (N,), yaw_deg (N,)) -> unit optical axes (N, 3)."""
    p = np.radians(np.atleast_1d(np.asarray(pitch_deg, dtype=np.float64)))
    y = np.radians(np.atleast_1d(np.asarray(yaw_deg, dtype=np.float64)))
    return np.stack([np.cos(p) * np.sin(y), np.cos(p) * np.cos(y), np.sin(p)], axis=1)


def camera_basis(pitch_deg, yaw_deg) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Camera frames for (N,) angles: forward (optical axis), right (image +x, horizontal), up (image -y).

    Each is (N, 3), unit length; right = heading rotated 90 deg clockwise, up = right x forward.
    """
    forward = direction_from_pitch_yaw(pitch_deg, yaw_deg)
    y = np.radians(np.atleast_1d(np.asarray(yaw_deg, dtype=np.float64)))
    right = np.stack([np.cos(y), -np.sin(y), np.zeros_like(y)], axis=1)
    up = np.cross(right, forward)
    return forward, right, up


def plane_view_pose(n: np.ndarray, camera: CameraParams, nadir_tolerance_deg: float):
    """Camera pose class of a target plane with unit normal n (3,), viewed along -n: (nadir, pitch_deg,
    yaw_deg, strip_axis (3,) or None, in_gimbal).

    Planes within nadir_tolerance_deg of horizontal are nadir (pitch -90, yaw free: None, no axis); the
    others get the pitch/yaw of -n and the strip axis = the camera's up vector (in the plane, since the
    axis is -n). in_gimbal: the pitch is within the camera's gimbal range.
    """
    if math.degrees(math.acos(min(1.0, n[2]))) <= nadir_tolerance_deg:
        return True, -90.0, None, None, camera.gimbal_pitch_min_deg <= -90.0
    pitch, yaw = pitch_yaw_from_direction(-n)
    _, _, up = camera_basis(pitch, yaw)
    axis = up[0] - np.dot(up[0], n) * n
    ok = camera.gimbal_pitch_min_deg <= pitch[0] <= camera.gimbal_pitch_max_deg
    return False, float(pitch[0]), float(yaw[0]), axis / np.linalg.norm(axis), ok


def in_frustum_pairs(points, positions, pitch_deg, yaw_deg, camera: CameraParams = CameraParams()) -> np.ndarray:
    """Frustum test of matched pairs: point i (N, 3) against view i (positions (N, 3), angles (N,)) -> (N,) bool.

    For candidate pairs from a spatial query (no range limit).
    """
    rel = np.asarray(points, dtype=np.float64) - np.asarray(positions, dtype=np.float64)
    return frustum_contains(rel, *camera_basis(pitch_deg, yaw_deg), camera)


def frustum_contains(rel, forward, right, up, camera: CameraParams = CameraParams()) -> np.ndarray:
    """Frustum test of offsets rel = point - camera position (N, 3) in camera frames (each (N, 3), from
    `camera_basis`) -> (N,) bool: in front of the camera and within both half fields of view."""
    z = np.einsum("ij,ij->i", rel, forward)
    x = np.einsum("ij,ij->i", rel, right)
    y = np.einsum("ij,ij->i", rel, up)
    tx, ty = half_fov_tangents(camera)
    return (z > 0) & (np.abs(x) <= tx * z) & (np.abs(y) <= ty * z)


def achieved_gsd_m(views, camera: CameraParams = CameraParams()) -> np.ndarray:
    """GSD (m/px) each view achieves at its final pose: the distance from (x, y, z) to its target
    (target_x, target_y, target_z) times pixel / focal (moved and raised views are farther than planned).
    views: internal viewpoint table (N rows, a DataFrame). Returns (N,) float64."""
    distance = np.linalg.norm(views[["x", "y", "z"]].to_numpy(np.float64)
                              - views[["target_x", "target_y", "target_z"]].to_numpy(np.float64), axis=1)
    return np.asarray(gsd_from_distance(distance, camera), dtype=np.float64)
