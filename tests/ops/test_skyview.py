"""Sky-view ratio against an analytic oracle, and the raising of low building views (§3.5.2)."""

import numpy as np
import pandas as pd
import pytest
import trimesh
from scipy.integrate import quad

from semplan_ops.viewpoints.camera import direction_from_pitch_yaw, pitch_yaw_from_direction
from semplan_ops.core.params import SafetyParams, SkyViewParams
from semplan_ops.viewpoints.reconstructability import MeshRaycaster
from semplan_ops.safety.shell import ShellCollider, build_dsm_shell, sight_lines_blocked
from semplan_ops.safety.skyview import (HeightBound, fisheye_directions, raise_low_views, safety_summary,
    sky_view_ratio)
from semplan_ops.core.errors import InputError

WALL_ORACLE = {15: 0.9001, 30: 0.8101, 45: 0.7272, 60: 0.6490, 75: 0.5738}


def _box(extents, centre):
    b = trimesh.creation.box(extents=extents)
    b.apply_translation(centre)
    return b


def _wall_fraction(beta_deg):
    """Equidistant-fisheye sky fraction beside an infinite wall whose top is at elevation beta."""
    tb = np.tan(np.radians(beta_deg))
    integral = quad(lambda p: (np.pi / 2 - np.arctan(tb * np.cos(p))) ** 2, -np.pi / 2, np.pi / 2)[0]
    return 0.5 + 2 / np.pi ** 3 * integral


def test_wall_oracle_formula_values():
    for beta, value in WALL_ORACLE.items():
        assert _wall_fraction(beta) == pytest.approx(value, abs=5e-5)


@pytest.mark.parametrize("beta", sorted(WALL_ORACLE))
def test_sky_ratio_beside_infinite_wall_matches_oracle(beta):
    # A 20 km long wall 10 m away whose top is at elevation beta; it reaches far below the camera.
    h = 10.0 * np.tan(np.radians(beta))
    wall = _box([2.0, 2e4, h + 50.0], [11.0, 0.0, (h - 50.0) / 2])
    ratio = sky_view_ratio(MeshRaycaster(wall.vertices, wall.faces), np.zeros((1, 3)), 256)
    assert ratio[0] == pytest.approx(WALL_ORACLE[beta], abs=0.01)


def test_fisheye_is_equidistant_upper_hemisphere():
    d = fisheye_directions(64)
    assert len(d) == pytest.approx(np.pi / 4 * 64 ** 2, rel=0.02)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0)
    assert d[:, 2].min() >= -1e-12
    # Equal radii bands hold equal zenith-angle bands: half the pixels lie within r <= 1/sqrt(2),
    # i.e. zenith angle <= 90/sqrt(2) deg.
    theta = np.degrees(np.arccos(np.clip(d[:, 2], -1, 1)))
    assert np.mean(theta <= 90 / np.sqrt(2)) == pytest.approx(0.5, abs=0.01)


def test_open_sky_and_enclosure():
    ground = _box([100, 100, 1], [0, 0, -0.5])
    rc = MeshRaycaster(ground.vertices, ground.faces)
    assert sky_view_ratio(rc, [[0.0, 0.0, 5.0]], 128)[0] == 1.0
    # Inside a closed box every ray hits a wall or the ceiling.
    hall = trimesh.util.concatenate([ground, _box([40, 40, 40], [0, 0, 10])])
    assert sky_view_ratio(MeshRaycaster(hall.vertices, hall.faces), [[0.0, 0.0, 5.0]], 128)[0] == 0.0


def _canyon():
    """Figure 13-like street: facade building (x in [0, 20], 40 m wide, 30 m tall) with a 20 m tall
    building across a 20 m street (x in [-40, -20]); ground top at z = 0."""
    parts = [_box([120, 120, 1], [0, 0, -0.5]), _box([20, 40, 30], [10, 0, 15]), _box([20, 40, 20], [-30, 0, 10])]
    return trimesh.util.concatenate(parts)


@pytest.fixture(scope="module")
def canyon():
    mesh = _canyon()
    shell = build_dsm_shell(mesh.vertices, mesh.faces, 1.0)
    return mesh, MeshRaycaster(mesh.vertices, mesh.faces), ShellCollider(shell)


def _facade_views(heights, distance=6.67, building_id=0):
    n = len(heights)
    samples = np.column_stack([np.zeros(n), np.zeros(n), heights])
    pos = samples + [-distance, 0.0, 0.0]
    pitch, yaw = pitch_yaw_from_direction(samples - pos)
    return pd.DataFrame({
        "view_id": np.arange(n), "x": pos[:, 0], "y": pos[:, 1], "z": pos[:, 2], "pitch_deg": pitch,
        "yaw_deg": yaw, "target_x": samples[:, 0], "target_y": samples[:, 1], "target_z": samples[:, 2],
        "target_nx": -1.0, "target_ny": 0.0, "target_nz": 0.0, "class": "building",
        "building_id": building_id, "distance_m": distance, "safety_status": "unchanged"})


def test_figure13_ratios_increase_with_height_and_low_view_is_raised(canyon):
    _, rc, collider = canyon
    views = _facade_views([10.0, 15.0, 20.0])
    ratios = sky_view_ratio(rc, views[["x", "y", "z"]].to_numpy(), 256)
    assert ratios[0] < 0.5 < ratios[1] < ratios[2]
    # Only views below half the 30 m building (15 m) are checked.
    out = raise_low_views(views, {0: (0.0, 30.0)}, rc, collider, SkyViewParams(), SafetyParams())
    assert list(out.sky_status) == ["raised", "not checked", "not checked"]
    low = out.iloc[0]
    assert low.sky_ratio_before == pytest.approx(ratios[0])
    assert low.sky_ratio_after >= 0.5
    assert low.raise_m > 0 and low.raise_m % 2.0 == 0.0
    assert low.z == pytest.approx(10.0 + low.raise_m) and (low.x, low.y) == (views.x[0], views.y[0])
    # The raise stopped at the first passing step.
    prev = sky_view_ratio(rc, [[low.x, low.y, low.z - 2.0]], 256)[0]
    assert low.raise_m == 2.0 or prev < 0.5
    assert sky_view_ratio(rc, [[low.x, low.y, low.z]], 256)[0] == pytest.approx(low.sky_ratio_after)
    # Still aimed at the sample, and safe against the shell.
    axis = direction_from_pitch_yaw(low.pitch_deg, low.yaw_deg)[0]
    ray = np.array([0.0, 0.0, 10.0]) - [low.x, low.y, low.z]
    np.testing.assert_allclose(axis, ray / np.linalg.norm(ray), atol=1e-9)
    pos = out[["x", "y", "z"]].to_numpy()
    assert not collider.boxes_collide(pos, 5.0, backend="fcl").any()
    assert not sight_lines_blocked(collider, pos, out[["target_x", "target_y", "target_z"]].to_numpy()).any()


def test_view_that_never_passes_is_kept_at_best_ratio_and_flagged(canyon):
    _, rc, collider = canyon
    views = _facade_views([10.0])
    # A 30 deg viewing-angle limit allows raises up to 6.67 tan 30 = 3.85 m: one 2 m step.
    params = SkyViewParams(max_view_angle_deg=30.0, min_ratio=0.9)
    out = raise_low_views(views, {0: (0.0, 30.0)}, rc, collider, params, SafetyParams()).iloc[0]
    assert out.sky_status == "low"
    assert out.raise_m == 2.0
    assert out.sky_ratio_after == pytest.approx(sky_view_ratio(rc, [[out.x, out.y, 12.0]], 256)[0])
    assert out.sky_ratio_before < out.sky_ratio_after < 0.9


def test_height_bound_skips_rays_without_changing_ratios(canyon):
    mesh, rc, _ = canyon
    bound = HeightBound.from_mesh(mesh.vertices, mesh.faces, 4.0)
    rng = np.random.default_rng(7)
    pos = np.vstack([rng.uniform([-55, -55, 1], [55, 55, 45], (40, 3)), [[-6.67, 0.0, 10.0], [0.0, 0.0, 31.0]]])
    np.testing.assert_array_equal(sky_view_ratio(rc, pos, 96, bound), sky_view_ratio(rc, pos, 96))
    # The bound is a true upper bound of what the mesh subtends in each azimuth sector, 0 above the
    # mesh top, and lower than the facade's elevation on the side away from it.
    n_sectors = 32
    elev = bound.sector_elevation(pos, n_sectors)
    assert elev.shape == (len(pos), n_sectors)
    assert np.all(elev[-1] == 0.0)
    facade = np.arctan2(20.0, 6.67)
    assert elev[-2, 0] >= facade and elev[-2, n_sectors - 1] >= facade
    assert elev[-2, n_sectors // 2] < facade - 0.3
    pts = np.vstack([mesh.vertices, trimesh.sample.sample_surface(mesh, 20000, seed=3)[0]])
    rel = pts[None, :, :] - pos[:, None, :]
    sector = np.floor(np.arctan2(rel[..., 1], rel[..., 0]) / (2 * np.pi / n_sectors)).astype(int) % n_sectors
    seen = np.arctan2(rel[..., 2], np.hypot(rel[..., 0], rel[..., 1]))
    assert np.all(np.take_along_axis(elev, sector, axis=1) >= seen - 1e-12)
    views = _facade_views([10.0])
    collider = canyon[2]
    with_bound = raise_low_views(views, {0: (0.0, 30.0)}, rc, collider, height_bound=bound)
    pd.testing.assert_frame_equal(with_bound, raise_low_views(views, {0: (0.0, 30.0)}, rc, collider))


def test_sector_bound_keeps_ratios_beside_thin_poles_and_on_cell_borders():
    # 0.2 m poles on the corners and edges of 4 m bound cells and at random; views on cell borders,
    # close beside the poles, at a pole's foot and just below a pole's top.
    rng = np.random.default_rng(11)
    spots = np.vstack([[(-8.0, -8.0), (0.0, 0.0), (4.0, 0.0), (0.0, 6.0), (8.1, -3.9), (-12.0, 12.0)],
                       rng.uniform(-20, 20, (24, 2))])
    heights = rng.uniform(4, 30, len(spots))
    mesh = trimesh.util.concatenate([_box([60, 60, 1], [0, 0, -0.5])] + [
        _box([0.2, 0.2, h], [x, y, h / 2]) for (x, y), h in zip(spots, heights)])
    rc = MeshRaycaster(mesh.vertices, mesh.faces)
    bound = HeightBound.from_mesh(mesh.vertices, mesh.faces, 4.0)
    border = bound.origin_xy + 4.0 * np.array([[7, 7], [8, 8], [7, 9], [9, 7]])
    near = np.repeat(spots, 3, axis=0) + rng.uniform(-3, 3, (3 * len(spots), 2))
    pos = np.vstack([np.column_stack([border, np.full(len(border), 3.0)]),
                     np.column_stack([near, rng.uniform(0.2, 12, len(near))]),
                     [[-8.0, -8.0, 12.0 - 1e-4], [0.0, 0.2, 29.0], [8.1, -3.9, 0.5]]])
    np.testing.assert_array_equal(sky_view_ratio(rc, pos, 128, bound), sky_view_ratio(rc, pos, 128))


def test_views_that_are_not_checked(canyon):
    _, rc, collider = canyon
    views = _facade_views([10.0, 10.0, 10.0, 10.0])
    views.loc[1, "class"] = "ground"
    views.loc[1, "building_id"] = -1
    views.loc[2, "safety_status"] = "dropped"
    views.loc[3, "building_id"] = 7
    heights = pd.DataFrame({"building_id": [0, 7], "base_z": [0.0, 0.0], "top_z": [30.0, 18.0]})
    out = raise_low_views(views, heights, rc, collider)
    assert list(out.sky_status) == ["raised", "not checked", "not checked", "not checked"]
    assert np.isnan(out.sky_ratio_before[1:]).all() and (out.raise_m[1:] == 0).all()
    np.testing.assert_array_equal(out.loc[1:, ["x", "y", "z"]].to_numpy(), views.loc[1:, ["x", "y", "z"]].to_numpy())


def test_safety_summary_counts_and_histogram(canyon):
    _, rc, collider = canyon
    views = _facade_views([10.0, 10.0, 15.0])
    views.loc[1, "safety_status"] = "dropped"
    views["clearance_m"] = [1.67, 0.0, 1.67]
    out = raise_low_views(views, {0: (0.0, 30.0)}, rc, collider)
    assert out.clearance_m[0] == pytest.approx(collider.clearance([[out.x[0], out.y[0], out.z[0]]])[0])
    summary = safety_summary(out, bins=4)
    assert summary["n_views"] == 3 and summary["n_dropped"] == 1 and summary["n_unchanged"] == 2
    assert summary["n_sky_raised"] == 1 and summary["n_sky_not_checked"] == 2
    assert summary["min_clearance_m"] == pytest.approx(min(out.clearance_m[0], 1.67))
    assert summary["sky_histogram"]["before"] == [0, 1, 0, 0] and summary["sky_histogram"]["after"] == [0, 0, 1, 0]


def test_bad_inputs(canyon):
    _, rc, collider = canyon
    with pytest.raises(InputError, match="building ids"):
        raise_low_views(_facade_views([10.0], building_id=3), {0: (0.0, 30.0)}, rc, collider)
    with pytest.raises(InputError, match="resolution"):
        sky_view_ratio(rc, np.zeros((1, 3)), 1)
    with pytest.raises(InputError, match="positions"):
        sky_view_ratio(rc, np.zeros((2, 2)))
    with pytest.raises(InputError, match="missing columns"):
        raise_low_views(pd.DataFrame({"x": [1.0]}), {}, rc, collider)
