"""DSM safety shell: grid construction, fcl agreement of the collision queries, viewpoint adjustment."""

import fcl
import numpy as np
import pandas as pd
import pytest
import trimesh

from semplan_ops.viewpoints.camera import direction_from_pitch_yaw, pitch_yaw_from_direction
from semplan_ops.core.params import SafetyParams
from semplan_ops.viewpoints.reconstructability import MeshRaycaster
from semplan_ops.safety.shell import (ShellCollider, adjust_viewpoints, build_dsm_shell, dsm_footprint, grow_dsm,
                                      sight_lines_blocked)
from semplan_ops.core.errors import InputError, ParameterError


def _box(extents, centre):
    b = trimesh.creation.box(extents=extents)
    b.apply_translation(centre)
    return b


def _site():
    """60 x 60 m ground slab (top z = 0) with two boxes off the 1 m grid lines: 10.3 x 10.3 x 20 m, 8 x 14 x 12 m."""
    parts = [_box([60, 60, 1], [30, 30, -0.5]),
             _box([10.3, 10.3, 20], [20.35, 30.35, 10]),
             _box([8.0, 14.0, 12], [42.6, 30.4, 6])]
    return trimesh.util.concatenate(parts)


@pytest.fixture(scope="module")
def site():
    mesh = _site()
    shell = build_dsm_shell(mesh.vertices, mesh.faces, 1.0)
    return mesh, shell, ShellCollider(shell)


def _views(pos, samples, normals=None):
    pos, samples = np.asarray(pos, float), np.asarray(samples, float)
    pitch, yaw = pitch_yaw_from_direction(samples - pos)
    normals = np.zeros_like(pos) + [0, 0, 1] if normals is None else np.asarray(normals, float)
    return pd.DataFrame({
        "view_id": np.arange(len(pos)), "x": pos[:, 0], "y": pos[:, 1], "z": pos[:, 2],
        "pitch_deg": pitch, "yaw_deg": yaw, "target_x": samples[:, 0], "target_y": samples[:, 1],
        "target_z": samples[:, 2], "target_nx": normals[:, 0], "target_ny": normals[:, 1],
        "target_nz": normals[:, 2], "class": "building", "building_id": 0,
        "distance_m": np.linalg.norm(pos - samples, axis=1)})


def test_dsm_of_box_is_box_top_over_footprint_and_ground_outside(site):
    _, shell, _ = site
    assert shell.base_z == pytest.approx(-1.0)
    assert shell.shape == (60, 60)
    lo, hi = shell.cell_boxes()
    cx = shell.origin_xy[0] + (np.arange(60) + 0.5)
    cy = shell.origin_xy[1] + (np.arange(60) + 0.5)
    # Box 1 covers x in [15.2, 25.5], y in [25.2, 35.5]: cells overlapping that footprint hold its top.
    ix = (cx + 0.5 > 15.2) & (cx - 0.5 < 25.5)
    iy = (cy + 0.5 > 25.2) & (cy - 0.5 < 35.5)
    np.testing.assert_allclose(shell.elevation[np.ix_(ix, iy)], 20.0, atol=1e-4)
    box2 = np.ix_((cx + 0.5 > 38.6) & (cx - 0.5 < 46.6), (cy + 0.5 > 23.4) & (cy - 0.5 < 37.4))
    np.testing.assert_allclose(shell.elevation[box2], 12.0, atol=1e-4)
    covered = np.zeros((60, 60), bool)
    covered[np.ix_(ix, iy)] = True
    covered[box2] = True
    np.testing.assert_allclose(shell.elevation[~covered], 0.0, atol=1e-4)
    assert len(lo) == 3600 and np.all(hi[:, 2] > lo[:, 2])


def test_holes_take_the_nearest_observed_elevation():
    # Two boxes on no ground, x in [0, 4.2] and [14.1, 18.1]: 0.5 m cells 9..27 lie over nothing. Unknown
    # space is not free space: each hole cell takes the top of the nearest observed cell.
    parts = trimesh.util.concatenate([_box([4.2, 4, 6], [2.1, 2, 3]), _box([4, 4, 3], [16.1, 2, 1.5])])
    shell = build_dsm_shell(parts.vertices, parts.faces, 0.5)
    assert shell.base_z == 0.0 and shell.shape == (37, 8)
    np.testing.assert_allclose(shell.elevation[:9], 6.0, atol=1e-4)
    np.testing.assert_allclose(shell.elevation[9:18], 6.0, atol=1e-4)
    np.testing.assert_allclose(shell.elevation[19:28], 3.0, atol=1e-4)
    np.testing.assert_allclose(shell.elevation[28:], 3.0, atol=1e-4)
    assert ShellCollider(shell).n_boxes == 37 * 8


def test_grid_box_test_agrees_with_fcl(site):
    _, _, collider = site
    rng = np.random.default_rng(1)
    centres = rng.uniform([-8, -8, -6], [68, 68, 28], (600, 3))
    for half in (0.7, 5.0):
        grid = collider.boxes_collide(centres, half)
        ref = collider.boxes_collide(centres, half, backend="fcl")
        np.testing.assert_array_equal(grid, ref)
        assert 0.05 < grid.mean() < 0.95


def test_segments_blocked_matches_dense_sampling(site):
    _, shell, collider = site
    rng = np.random.default_rng(2)
    a = rng.uniform([-5, -5, 0.5], [65, 65, 25], (800, 3))
    b = rng.uniform([-5, -5, 0.5], [65, 65, 25], (800, 3))
    blocked = collider.segments_blocked(a, b)
    t = np.linspace(0, 1, 3001)
    pts = (a[:, None] + t[None, :, None] * (b - a)[:, None]).reshape(-1, 3)
    ref = collider.point_inside(pts).reshape(len(a), -1).any(axis=1)
    np.testing.assert_array_equal(blocked, ref)
    assert 0.1 < blocked.mean() < 0.9


def test_segments_on_grid_lines_vertical_and_axis_parallel_match_dense_sampling(site):
    _, shell, collider = site
    rng = np.random.default_rng(5)
    d, (ox, oy) = shell.cell_size, shell.origin_xy
    # ends on grid lines and corners, vertical segments, segments along x and along y
    a = rng.uniform([-5, -5, 0.5], [65, 65, 25], (600, 3))
    b = rng.uniform([-5, -5, 0.5], [65, 65, 25], (600, 3))
    a[:200, :2] = np.round((a[:200, :2] - (ox, oy)) / d) * d + (ox, oy)
    b[:200, :2] = np.round((b[:200, :2] - (ox, oy)) / d) * d + (ox, oy)
    b[200:300, :2] = a[200:300, :2]
    b[300:400, 1] = a[300:400, 1]
    b[400:500, 0] = a[400:500, 0]
    blocked = collider.segments_blocked(a, b)
    t = np.linspace(0, 1, 3001)
    pts = (a[:, None] + t[None, :, None] * (b - a)[:, None]).reshape(-1, 3)
    ref = collider.point_inside(pts).reshape(len(a), -1).any(axis=1)
    for part in (slice(0, 200), slice(200, 300), slice(300, 400), slice(400, 500)):
        assert 0.0 < blocked[part].mean() < 1.0
    np.testing.assert_array_equal(blocked, ref)


def test_segment_clearance_is_conservative(site):
    _, _, collider = site
    rng = np.random.default_rng(3)
    a = rng.uniform([-5, -5, 2], [65, 65, 30], (400, 3))
    b = rng.uniform([-5, -5, 2], [65, 65, 30], (400, 3))
    t = np.linspace(0, 1, 801)
    pts = (a[:, None] + t[None, :, None] * (b - a)[:, None]).reshape(-1, 3)
    dist = collider.clearance(pts).reshape(len(a), -1).min(axis=1)
    for c in (1.0, 3.0):
        free = ~collider.segments_blocked(a, b, clearance=c)
        assert free.sum() > 20
        assert np.all(dist[free] >= c - 1e-6)
    # Over the 20 m box top: blocked within 1 m, free with 0.3 m clearance at 0.5 m above it.
    seg_a, seg_b = np.array([[10.0, 30.0, 20.5]]), np.array([[30.0, 30.0, 20.5]])
    assert collider.segments_blocked(seg_a, seg_b, clearance=1.0)[0]
    assert not collider.segments_blocked(seg_a, seg_b, clearance=0.3)[0]


def test_clearance_matches_fcl_distance(site):
    _, _, collider = site
    rng = np.random.default_rng(4)
    pts = np.vstack([rng.uniform([-5, -5, 0.2], [65, 65, 30], (300, 3)),
                     [[20.0, 30.0, 80.0], [-40.0, 30.0, -0.5]]])  # beyond the 10 m grid window
    got = collider.clearance(pts)
    outside = ~collider.point_inside(pts)
    ref = collider._distance_fcl(pts[outside])
    np.testing.assert_allclose(got[outside], ref, atol=1e-6)
    assert np.all(got[~outside] == 0.0)
    assert got[-2] == pytest.approx(60.0, abs=1e-6) and got[-1] == pytest.approx(40.0, abs=1e-6)


def test_min_clearance_is_the_smallest_clearance(site):
    _, _, collider = site
    rng = np.random.default_rng(5)
    pts = rng.uniform([-5, -5, 0.2], [65, 65, 60], (500, 3))
    ref = collider.clearance(pts)
    assert collider.min_clearance(pts) == (pytest.approx(ref.min(), abs=1e-9), int(np.argmin(ref)))
    # every point beyond the 10 m grid window: the exact distance comes from fcl
    high = np.array([[20.0, 30.0, 80.0], [20.0, 30.0, 45.0], [-40.0, 30.0, 60.0]])
    assert collider.min_clearance(high) == (pytest.approx(25.0, abs=1e-6), 1)
    with pytest.raises(InputError, match="no points"):
        collider.min_clearance(np.zeros((0, 3)))


def test_point_inside(site):
    _, _, collider = site
    pts = np.array([[20.0, 30.0, 19.0], [20.0, 30.0, 21.0], [5.0, 5.0, -0.5], [5.0, 5.0, 0.5], [-3.0, 30.0, 1.0]])
    np.testing.assert_array_equal(collider.point_inside(pts), [True, False, True, False, False])


def _fcl_box_hits(collider, pos, half):
    """Reference collision through fcl's manager directly, independent of ShellCollider's queries."""
    box = fcl.CollisionObject(fcl.Box(2 * half, 2 * half, 2 * half), fcl.Transform())
    out = []
    for p in pos:
        box.setTransform(fcl.Transform(p))
        data = fcl.CollisionData(request=fcl.CollisionRequest())
        collider.manager.collide(box, data, fcl.defaultCollisionCallback)
        out.append(data.result.is_collision)
    return np.array(out)


def test_adjusted_views_are_collision_free_and_see_their_samples(site):
    mesh, _, collider = site
    rng = np.random.default_rng(5)
    # Facade samples on the west and east faces of box 1, views 8-20 m out, plus roof and ground views.
    n = 120
    y = rng.uniform(26, 34, n)
    z = rng.uniform(1, 19, n)
    west = rng.random(n) < 0.5
    samples = np.column_stack([np.where(west, 15.2, 25.5), y, z])
    normals = np.column_stack([np.where(west, -1.0, 1.0), np.zeros(n), np.zeros(n)])
    dist = rng.uniform(8, 20, n)
    views = samples + normals * dist[:, None] + rng.normal(0, [0, 2, 3], (n, 3))
    roof_s = np.column_stack([rng.uniform(16, 24, 30), rng.uniform(26, 34, 30), np.full(30, 20.0)])
    roof_v = roof_s + [0, 0, 15] + rng.normal(0, 6, (30, 3))
    ground_s = np.column_stack([rng.uniform(2, 58, 50), rng.uniform(2, 58, 50), np.zeros(50)])
    ground_v = ground_s + rng.uniform([-15, -15, 3], [15, 15, 25], (50, 3))
    df = _views(np.vstack([views, roof_v, ground_v]), np.vstack([samples, roof_s, ground_s]))
    out = adjust_viewpoints(df, collider, SafetyParams())
    assert len(out) == len(df)
    assert set(out.safety_status) == {"unchanged", "moved", "dropped"}
    kept = out.safety_status != "dropped"
    pos = out.loc[kept, ["x", "y", "z"]].to_numpy()
    smp = out.loc[kept, ["target_x", "target_y", "target_z"]].to_numpy()
    assert not _fcl_box_hits(collider, pos, 5.0).any()
    assert not sight_lines_blocked(collider, pos, smp).any()
    # The mesh itself (not the shell) must not hide the sample either.
    assert not MeshRaycaster(mesh.vertices, mesh.faces).occluded(pos, smp, eps=0.1).any()
    assert np.all(out.loc[kept, "clearance_m"] >= 5.0 - 1e-9)
    unchanged = out.safety_status == "unchanged"
    np.testing.assert_array_equal(out.loc[unchanged, ["x", "y", "z"]].to_numpy(),
                                  df.loc[unchanged, ["x", "y", "z"]].to_numpy())
    assert (out.loc[unchanged, "safety_reason"] == "").all()
    assert set(out.loc[out.safety_status == "moved", "safety_reason"]) <= {"box collides", "line of sight blocked"}
    assert (out.loc[out.safety_status == "dropped", "safety_reason"] == "no free pose within 60 deg").all()


def test_moved_view_rotates_up_about_its_sample_and_keeps_aim(site):
    _, _, collider = site
    # West facade sample 2 m up, view 8 m out at the same height: its 10 m box hits the ground.
    df = _views([[7.2, 30.0, 2.0]], [[15.2, 30.0, 2.0]], [[-1.0, 0.0, 0.0]])
    out = adjust_viewpoints(df, collider, SafetyParams(rotation_step_deg=2.0)).iloc[0]
    assert out.safety_status == "moved" and out.safety_reason == "box collides"
    offset = np.array([out.x, out.y, out.z]) - [15.2, 30.0, 2.0]
    assert np.linalg.norm(offset) == pytest.approx(8.0)
    assert offset[1] == pytest.approx(0.0) and offset[0] < 0
    elevation = np.degrees(np.arctan2(offset[2], -offset[0]))
    assert elevation == pytest.approx(out.rotation_deg)
    # Smallest free step: box bottom z - 5 must clear the ground top (z = 0): 2 + 8 sin(a) > 5.
    need = np.degrees(np.arcsin(3.0 / 8.0))
    assert need < out.rotation_deg <= need + 2.0 and out.rotation_deg % 2.0 == pytest.approx(0.0)
    axis = direction_from_pitch_yaw(out.pitch_deg, out.yaw_deg)[0]
    np.testing.assert_allclose(axis, -offset / 8.0, atol=1e-9)


def test_blocked_line_of_sight_is_rotated(site):
    _, _, collider = site
    # Ground sample east of box 2 (12 m), view west of box 2 at 6 m: box 2 is in the way, the view box
    # is free. Seeing over box 2's east edge (x <= 47 in the shell) needs elevation >= atan(12 / 5).
    sample = np.array([52.0, 30.4, 0.0])
    df = _views([[32.5, 30.4, 6.0]], [sample])
    out = adjust_viewpoints(df, collider, SafetyParams()).iloc[0]
    assert out.safety_status == "moved" and out.safety_reason == "line of sight blocked"
    pos = np.array([out.x, out.y, out.z])
    assert not sight_lines_blocked(collider, [pos], [sample])[0]
    start = np.degrees(np.arctan2(6.0, 19.5))
    assert start + out.rotation_deg >= np.degrees(np.arctan2(12.0, 5.0))
    assert np.degrees(np.arctan2(pos[2], sample[0] - pos[0])) == pytest.approx(start + out.rotation_deg)


def test_view_inside_building_is_moved_or_dropped(site):
    _, _, collider = site
    inside = [[20.0, 30.0, 10.0], [20.0, 30.0, 18.0], [42.0, 30.0, 6.0]]
    samples = [[15.2, 30.0, 10.0], [20.0, 30.0, 20.0], [38.6, 30.0, 6.0]]
    out = adjust_viewpoints(_views(inside, samples), collider, SafetyParams())
    assert not (out.safety_status == "unchanged").any()
    kept = out.safety_status == "moved"
    assert not collider.point_inside(out.loc[kept, ["x", "y", "z"]].to_numpy()).any()


def test_bad_inputs_raise_clear_errors(site):
    mesh, _, collider = site
    with pytest.raises(ParameterError, match="d_safe"):
        SafetyParams(d_safe=0.0)
    with pytest.raises(ParameterError, match="cell_size_m"):
        SafetyParams(cell_size_m=6.0)
    for bad in (0.05, 5.5, float("nan")):
        with pytest.raises(InputError, match="cell_size"):
            build_dsm_shell(mesh.vertices, mesh.faces, bad)
    wall = np.array([[0.0, 0.0, 0.0], [10.0, 0.0, 0.0], [5.0, 0.0, 8.0]])
    with pytest.raises(InputError, match="no horizontal extent"):
        build_dsm_shell(wall, np.array([[0, 1, 2]]), 1.0)
    with pytest.raises(InputError, match="half_size"):
        collider.boxes_collide(np.zeros((1, 3)), 0.0)
    with pytest.raises(InputError, match="missing columns"):
        adjust_viewpoints(pd.DataFrame({"x": [0.0]}), collider)


def test_courtyard_facade_view_moves_closer_instead_of_being_dropped():
    """A U-shaped courtyard 10 m wide between 30 m wings: a 15 m facade view has no free pose within
    60 deg at 15 m, but has one closer in; with the paper's rule only (no closer factors) it is dropped."""
    import trimesh

    from semplan_ops.core.params import SafetyParams

    ground = trimesh.creation.box(extents=(120, 120, 1.0))
    ground.apply_translation((0, 0, -0.5))
    wings = [trimesh.creation.box(extents=(10, 40, 30)), trimesh.creation.box(extents=(10, 40, 30))]
    wings[0].apply_translation((-10, 0, 15))
    wings[1].apply_translation((10, 0, 15))
    back = trimesh.creation.box(extents=(30, 10, 30))
    back.apply_translation((0, 25, 15))
    mesh = trimesh.util.concatenate([ground, *wings, back])
    collider = ShellCollider(build_dsm_shell(mesh.vertices, mesh.faces, 0.5))
    sample = np.array([-5.0, 0.0, 6.0])          # inner face of the west wing, facing +x
    view = sample + np.array([15.0, 0.0, 0.0])   # lands inside the east wing
    views = pd.DataFrame({"view_id": [0], "x": [view[0]], "y": [view[1]], "z": [view[2]], "pitch_deg": [0.0],
                          "yaw_deg": [270.0], "target_x": [sample[0]], "target_y": [sample[1]],
                          "target_z": [sample[2]]})
    out = adjust_viewpoints(views, collider, SafetyParams(d_safe=3.0))
    assert out.safety_status.iloc[0] == "moved" and out.distance_factor.iloc[0] < 1.0
    p = out[["x", "y", "z"]].to_numpy()
    assert not collider.boxes_collide(p, 3.0, backend="fcl")[0]
    assert np.linalg.norm(p[0] - sample) == pytest.approx(15.0 * out.distance_factor.iloc[0])
    paper = adjust_viewpoints(views, collider, SafetyParams(d_safe=3.0, closer_distance_factors=()))
    assert paper.safety_status.iloc[0] == "dropped"


def test_dsm_footprint_slack_and_growth():
    # box-to-box within 1 m on 1 m cells: the 5x5 block but its corners (1.41 m away)
    fp = dsm_footprint(1.0, 1.0)
    assert fp.shape == (5, 5) and fp.sum() == 21 and fp[2, 0] and fp[0, 1] and not fp[0, 0]
    # centre-to-centre (slack 0) within 1 cell: the plus sign
    assert dsm_footprint(1.0, 1.0, slack_cells=0).sum() == 5
    elev = np.zeros((5, 5))
    elev[2, 2] = 10.0
    grown = grow_dsm(elev, dsm_footprint(1.0, 1.0, reach_cells=1), pad_cells=2)
    assert grown.shape == (9, 9)
    assert grown[4, 4] == 10 and grown[3, 3] == 10 and grown[2, 2] == 0 and grown[1, 1] == 0
    assert grown[0, 0] == -np.inf  # padding beyond the footprint's reach stays empty
    # "nearest": the border continues outwards, so an edge maximum is not diluted by -inf
    edge = grow_dsm(np.arange(9.0).reshape(3, 3), np.ones((3, 3), bool), edge="nearest")
    assert edge[2, 2] == 8 and edge[0, 0] == 4
    with pytest.raises(ValueError, match="edge"):
        grow_dsm(elev, fp, edge="wrap")
