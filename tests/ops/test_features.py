"""Segment features (§3.3.2) on hand-made meshes with known answers."""

import numpy as np
import pandas as pd
import pytest

from semplan_ops.segmentation import features as feat
from semplan_ops.segmentation.features import FEATURE_COLUMNS, rgb_to_hsv, segment_features
from semplan_ops.core.params import FeatureParams
from semplan_ops.core.errors import InputError


def grid(nx, ny, sx, sy, origin=(0.0, 0.0, 0.0), axes="xy"):
    """Regular triangulated rectangle sx x sy m with nx x ny cells in the plane of `axes` -> (V, 3), (F, 3)."""
    u, v = np.meshgrid(np.linspace(0, sx, nx + 1), np.linspace(0, sy, ny + 1), indexing="ij")
    pts = np.zeros((u.size, 3))
    a, b = "xyz".index(axes[0]), "xyz".index(axes[1])
    pts[:, a], pts[:, b] = u.ravel(), v.ravel()
    pts += origin
    idx = np.arange(u.size).reshape(nx + 1, ny + 1)
    p, q, r, s = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    return pts, np.concatenate([np.column_stack([p, q, r]), np.column_stack([p, r, s])])


def assemble(*parts):
    """Concatenate (vertices, faces, colour (3,)) parts; each part is one segment."""
    vs, fs, cs, seg, off = [], [], [], [], 0
    for i, (v, f, c) in enumerate(parts):
        vs.append(v)
        fs.append(f + off)
        cs.append(np.tile(np.asarray(c, float), (len(f), 1)))
        seg.append(np.full(len(f), i))
        off += len(v)
    return np.vstack(vs), np.vstack(fs), np.vstack(cs), np.concatenate(seg)


@pytest.fixture(scope="module")
def scene():
    """Flat 60 x 60 m grey ground (seg 0), a green 10 x 10 m lawn at z 0 (seg 1), a 20 x 8 m red roof at
    z 9 m (seg 2) and a 20 m long, 9 m high wall in the xz plane (seg 3)."""
    ground = grid(30, 30, 60.0, 60.0) + ((0.5, 0.5, 0.5),)
    lawn = grid(10, 10, 10.0, 10.0, origin=(5.0, 5.0, 0.0)) + ((0.0, 1.0, 0.0),)
    roof = grid(20, 8, 20.0, 8.0, origin=(30.0, 30.0, 9.0)) + ((0.8, 0.1, 0.1),)
    wall = grid(20, 9, 20.0, 9.0, origin=(30.0, 30.0, 0.0), axes="xz") + ((0.6, 0.6, 0.55),)
    v, f, c, s = assemble(ground, lawn, roof, wall)
    table = pd.DataFrame({"segment_id": np.arange(4)})
    return v, f, c, s, table, segment_features(v, f, c, s, table)


def test_42_named_columns_each_documented():
    assert len(FEATURE_COLUMNS) == 42 and len(set(FEATURE_COLUMNS)) == 42
    for name in FEATURE_COLUMNS:
        stem = name.rsplit("_", 1)[0] if "hist" in name else name
        assert stem in feat.__doc__, name


def test_table_shape_dtypes_and_order(scene):
    *_, df = scene
    assert list(df.columns) == ["segment_id"] + FEATURE_COLUMNS
    assert df.shape == (4, 43)
    assert df["segment_id"].tolist() == [0, 1, 2, 3]
    assert all(df[c].dtype == np.float64 for c in FEATURE_COLUMNS)
    assert np.isfinite(df[FEATURE_COLUMNS].to_numpy()).all()


def test_area_height_density(scene):
    *_, df = scene
    np.testing.assert_allclose(df["area"], [3600.0, 100.0, 160.0, 180.0])
    np.testing.assert_allclose(df["mean_height"], [0.0, 0.0, 9.0, 4.5], atol=1e-9)
    np.testing.assert_allclose(df["triangle_density"], [1800 / 3600, 200 / 100, 320 / 160, 360 / 180])
    # Local ground is the flat ground at z 0 under everything.
    np.testing.assert_allclose(df["relative_elevation"], [0.0, 0.0, 9.0, 4.5], atol=1e-9)


def test_eigen_features(scene):
    *_, df = scene
    np.testing.assert_allclose(df["verticality"], [0.0, 0.0, 0.0, 1.0], atol=1e-9)
    np.testing.assert_allclose(df["sphericity"], 0.0, atol=1e-9)
    np.testing.assert_allclose(df["curvature"], 0.0, atol=1e-9)
    # Square segments have l1 = l2; the 20 x 8 roof is elongated: linearity = 1 - (8/20)^2 for a uniform rectangle.
    np.testing.assert_allclose(df["linearity"][:2], 0.0, atol=1e-9)
    assert df["linearity"][2] == pytest.approx(1 - (8 / 20) ** 2)


def test_rough_segment_has_curvature():
    v, f = grid(10, 10, 10.0, 10.0)
    v[:, 2] = np.random.default_rng(1).normal(0.0, 1.0, len(v))
    df = segment_features(v, f, np.full((len(f), 3), 0.5), np.zeros(len(f), int), pd.DataFrame({"segment_id": [0]}))
    assert df["curvature"][0] > 0.01 and df["sphericity"][0] > 0.03 and df["verticality"][0] < 0.1


def test_colour_features(scene):
    *_, df = scene
    lawn = df.iloc[1]
    assert lawn["hue_hist_05"] == pytest.approx(1.0)  # pure green: hue 1/3 -> bin 5 of 15
    assert lawn["mean_hue"] == pytest.approx(1 / 3)
    assert lawn["var_hue"] == pytest.approx(0.0, abs=1e-12)
    # Against the tile (area-weighted medians: the grey ground, 3600 of 4040 m^2: value 0.5, saturation 0,
    # excess green 0): the lawn is twice as bright, fully saturated and 2 greener.
    assert lawn["value_rel"] == pytest.approx(2.0) and lawn["saturation_rel"] == pytest.approx(1.0)
    assert lawn["greenness_rel"] == pytest.approx(2.0)
    grey = df.iloc[0]
    assert grey["value_rel"] == pytest.approx(1.0) and grey["saturation_rel"] == pytest.approx(0.0)
    assert grey["greenness_rel"] == pytest.approx(0.0)
    np.testing.assert_allclose(df[[c for c in df.columns if c.startswith("hue_hist_")]].sum(axis=1), 1.0)


def test_hue_is_circular_and_histograms_area_weighted():
    # Half of the area just above red (hue ~0.01), half just below (hue ~0.99): the mean is red, not cyan.
    v, f = grid(2, 1, 2.0, 1.0)
    colors = np.array([[1.0, 0.06, 0.0], [1.0, 0.06, 0.0], [1.0, 0.0, 0.06], [1.0, 0.0, 0.06]])
    hsv = rgb_to_hsv(colors)
    assert hsv[0, 0] == pytest.approx(0.01) and hsv[2, 0] == pytest.approx(0.99)
    df = segment_features(v, f, colors, np.zeros(len(f), int), pd.DataFrame({"segment_id": [0]}))
    assert min(df["mean_hue"][0], 1 - df["mean_hue"][0]) < 1e-9
    assert df["var_hue"][0] < 0.01
    assert df["hue_hist_00"][0] == pytest.approx(0.5) and df["hue_hist_14"][0] == pytest.approx(0.5)


def test_medial_radius_of_a_square_and_a_strip():
    sq = grid(20, 20, 20.0, 20.0) + ((0.5, 0.5, 0.5),)
    strip = grid(40, 2, 40.0, 2.0, origin=(0.0, 30.0, 0.0)) + ((0.5, 0.5, 0.5),)
    v, f, c, s = assemble(sq, strip)
    df = segment_features(v, f, c, s, pd.DataFrame({"segment_id": [0, 1]}))
    # Largest centroid-to-boundary distance ~ half the side (10 m) and ~ half the width (1 m).
    assert df["medial_radius"][0] == pytest.approx(10.0, abs=0.8)
    assert df["medial_radius"][1] == pytest.approx(1.0, abs=0.6)


def test_multiscale_elevation_sees_surroundings():
    # A 4 x 4 m platform at 6 m in the middle of a flat 100 x 100 m ground.
    ground = grid(50, 50, 100.0, 100.0) + ((0.5, 0.5, 0.5),)
    top = grid(4, 4, 4.0, 4.0, origin=(48.0, 48.0, 6.0)) + ((0.5, 0.5, 0.5),)
    v, f, c, s = assemble(ground, top)
    df = segment_features(v, f, c, s, pd.DataFrame({"segment_id": [0, 1]}))
    e10, e20, e40 = (df[f"elevation_rel_{r}m"][1] for r in (10, 20, 40))
    # The platform is ~6 m above its surroundings; the bigger the disc, the less its own area counts.
    assert 4.5 < e10 < e20 < e40 < 6.0
    assert df["relative_elevation"][1] == pytest.approx(6.0)


def test_relative_elevation_follows_a_slope():
    # Ground rising 10 % towards +x; a 6 x 6 m roof 6 m above the ground under it.
    ground = list(grid(50, 50, 100.0, 100.0)) + [(0.5, 0.5, 0.5)]
    ground[0] = ground[0].copy()
    ground[0][:, 2] = 0.1 * ground[0][:, 0]
    roof = grid(6, 6, 6.0, 6.0, origin=(47.0, 47.0, 0.1 * 50.0 + 6.0)) + ((0.5, 0.5, 0.5),)
    v, f, c, s = assemble(tuple(ground), roof)
    df = segment_features(v, f, c, s, pd.DataFrame({"segment_id": [0, 1]}))
    # A plain neighbourhood minimum would put the ground 2 m (10 % of the 20 m radius) too low.
    assert df["relative_elevation"][1] == pytest.approx(6.0, abs=0.3)
    assert df["relative_elevation"][0] == pytest.approx(0.0, abs=0.3)


def test_renumbering_segments_permutes_rows(scene):
    v, f, c, s, table, df = scene
    perm = np.array([2, 0, 3, 1])
    df2 = segment_features(v, f, c, perm[s], pd.DataFrame({"segment_id": [3, 2, 1, 0]}))
    assert df2["segment_id"].tolist() == [3, 2, 1, 0]
    for old in range(4):
        row = df2[df2["segment_id"] == perm[old]][FEATURE_COLUMNS].to_numpy()[0]
        np.testing.assert_allclose(row, df.iloc[old][FEATURE_COLUMNS].to_numpy(), atol=1e-9)


def test_parameters_change_columns(scene):
    v, f, c, s, table, _ = scene
    params = FeatureParams(hue_bins=6, multiscale_radii_m=(5.0, 15.0))
    df = segment_features(v, f, c, s, table, params)
    assert df.shape[1] == 1 + 42 - 15 + 6 - 3 + 2
    assert "hue_hist_05" in df.columns and "elevation_rel_15m" in df.columns


def test_inconsistent_inputs_raise(scene):
    v, f, c, s, table, _ = scene
    with pytest.raises(InputError, match="not in the segment table"):
        segment_features(v, f, c, s, table.iloc[:3])
    with pytest.raises(InputError, match="no faces"):
        segment_features(v, f, c, s, pd.DataFrame({"segment_id": np.arange(5)}))
    with pytest.raises(InputError, match="face_colors"):
        segment_features(v, f, c[:-1], s, table)


def _terrain_with_basin_and_block():
    """One connected 40 x 40 m grid (1 m cells): a 10 x 10 m basin 0.5 m deep (segment 1), a 10 x 10 m
    block 6 m high (its top is segment 2), everything else segment 0 (ground and the block's walls)."""
    v, f = grid(40, 40, 40.0, 40.0)
    x, y = v[:, 0], v[:, 1]
    basin = (x > 5) & (x < 15) & (y > 5) & (y < 15)
    block = (x > 25) & (x < 35) & (y > 25) & (y < 35)
    v[basin, 2] = -0.5
    v[block, 2] = 6.0
    seg = np.where(basin[f].all(axis=1), 1, np.where(block[f].all(axis=1), 2, 0))
    return v, f, seg


def test_rim_features_see_a_basin_and_a_roof():
    v, f, seg = _terrain_with_basin_and_block()
    df = segment_features(v, f, np.full((len(f), 3), 0.4), seg, pd.DataFrame({"segment_id": [0, 1, 2]}))
    basin, roof = df.iloc[1], df.iloc[2]
    # Water-like: its surroundings rise from its whole rim, gently (banks, not walls).
    assert 0.1 < basin["rim_rise"] < 0.5 and basin["rim_higher_fraction"] == pytest.approx(1.0)
    assert basin["rim_wall_down_fraction"] == 0.0 and basin["z_std"] < 1e-9
    # Roof-like: walls fall from its whole rim.
    assert roof["rim_rise"] < -1.0 and roof["rim_wall_down_fraction"] == pytest.approx(1.0)
    assert roof["rim_higher_fraction"] == 0.0


def test_relative_elevation_of_the_basin_and_block():
    v, f, seg = _terrain_with_basin_and_block()
    df = segment_features(v, f, np.full((len(f), 3), 0.4), seg, pd.DataFrame({"segment_id": [0, 1, 2]}))
    assert df["relative_elevation"][2] == pytest.approx(6.0, abs=0.1)
    assert abs(df["relative_elevation"][1]) < 0.6
    # Segment 0 holds the block's walls too (mean height > 0), over ground level 0.
    assert df["relative_elevation"][0] == pytest.approx(df["mean_height"][0], abs=0.05)


def test_tile_normalised_colours_ignore_exposure():
    v, f, seg = _terrain_with_basin_and_block()
    rng = np.random.default_rng(0)
    colours = np.where(seg[:, None] == 1, 0.15, 0.55) + rng.normal(0, 0.03, (len(f), 3))
    table = pd.DataFrame({"segment_id": [0, 1, 2]})
    bright = segment_features(v, f, np.clip(colours, 0, 1), seg, table)
    dark = segment_features(v, f, np.clip(colours * 0.6, 0, 1), seg, table)
    for col in ("value_rel", "texture_var_rel", "saturation_rel"):
        np.testing.assert_allclose(dark[col], bright[col], atol=0.05)
    assert bright["value_rel"][1] < 0.4  # the basin is dark for its tile


def test_level_region_joins_a_basin_split_into_two_segments():
    v, f, seg = _terrain_with_basin_and_block()
    west = (seg == 1) & (v[f][:, :, 0].mean(axis=1) < 10.0)
    seg = np.where(west, 3, seg)
    df = segment_features(v, f, np.full((len(f), 3), 0.4), seg, pd.DataFrame({"segment_id": [0, 1, 2, 3]}))
    halves = df.iloc[[1, 3]]
    # Each half's own rim is half water (its other half): the level region's rim is all bank.
    assert (halves["rim_higher_fraction"] < 0.8).all()
    np.testing.assert_allclose(halves["level_rim_higher_fraction"], 1.0)
    np.testing.assert_allclose(halves["level_area"], halves["area"].sum())
    assert (halves["level_rim_rise"] > 0.1).all() and (halves["level_z_std"] < 1e-9).all()
    # The block's flat top is level too, but its rim falls; sloped or vertical faces have no level region.
    assert df["level_rim_rise"][2] < -1.0 and df["level_rim_higher_fraction"][2] == 0.0
