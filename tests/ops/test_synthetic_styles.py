"""Site styles of the synthetic generator: every style makes one stitched 2.5D sheet with vertical walls and
consistent labels, holds its own layout rules (yard, street width, slope, river width, basin), and is
reproducible; domain randomisation varies the looks reproducibly; UTM output keeps the origin."""

from dataclasses import replace

import numpy as np
import pytest
import shapely

from semplan_ops.core.errors import ParameterError
from semplan_ops.core.geodesy import LocalGeoref
from semplan_ops.core.labels import BUILDING, GROUND, VEGETATION, WATER
from semplan_ops.core.mesh_io import load_mesh
from semplan_ops.core.params import SYNTH_STYLES, PlanParams, SynthParams
from semplan_ops.synthetic.generator import generate_site, write_site
from semplan_ops.synthetic.water import river_widths

_CACHE: dict = {}


def _site(style, seed=0, **kw):
    key = (style, seed, tuple(sorted(kw.items())))
    if key not in _CACHE:
        _CACHE[key] = generate_site(seed, SynthParams(style=style, **kw))
    return _CACHE[key]


def _normals(s):
    v = s.vertices[s.faces]
    n = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
    return n / np.linalg.norm(n, axis=1, keepdims=True)


def _centroids(s):
    return s.vertices[s.faces].mean(axis=1)


def _assert_stitched_sheet(s):
    v, f = s.vertices, s.faces
    area = 0.5 * np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1)
    assert area.min() > 1e-4
    used = np.zeros(len(v), dtype=bool)
    used[f.ravel()] = True
    assert used.all(), "every vertex is used"
    directed = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    assert len(np.unique(directed, axis=0)) == len(directed), "consistent winding"
    und, count = np.unique(np.sort(directed, axis=1), axis=0, return_counts=True)
    assert count.max() == 2
    ends = v[und[count == 1]].reshape(-1, 3)
    assert np.isclose(np.abs(ends[:, :2]), s.bounds[2], atol=0.3).any(axis=1).all(), "open only on the border"


@pytest.mark.parametrize("style", SYNTH_STYLES)
@pytest.mark.parametrize("seed", [0, 5])
def test_every_style_makes_one_stitched_sheet_with_consistent_labels(style, seed):
    s = _site(style, seed)
    assert s.style == style and len(s.buildings) >= 4
    _assert_stitched_sheet(s)
    lo, hi = s.vertices.min(axis=0), s.vertices.max(axis=0)
    assert np.allclose(hi[:2] - lo[:2], 200.0, atol=0.5)
    labels = set(np.unique(s.labels).tolist())
    assert {GROUND, VEGETATION, BUILDING} <= labels
    assert (WATER in labels) == bool(s.waters) and (style in ("suburb", "street") or s.waters)
    cen, n = _centroids(s), _normals(s)
    # Building faces: inside their footprint (plus noise), either vertical walls or roofs facing up.
    b = s.face_building
    assert (s.labels[b >= 0] == BUILDING).all() and (b[s.labels == BUILDING] >= 0).all()
    for i, t in enumerate(s.buildings):
        mine = b == i
        assert mine.any(), f"building {i} ({t.kind}) has faces"
        assert shapely.contains_xy(t.footprint.buffer(0.2), cen[mine, 0], cen[mine, 1]).all()
        wall = mine & (np.abs(n[:, 2]) < 0.3)
        assert wall.sum() > 0.2 * mine.sum()
        assert (n[mine, 2] < -0.3).mean() < 2e-3  # only noise tilts a few small wall faces
        assert np.ptp(s.vertices[s.faces[wall]][..., 2]) > 0.8 * t.eave_height
    # Water: flat, below the ground around it, inside its outline.
    for w in s.waters:
        inside = (s.labels == WATER) & shapely.contains_xy(w.outline.buffer(0.5), cen[:, 0], cen[:, 1])
        assert inside.any()
        z = s.vertices[s.faces[inside]][..., 2]
        assert np.ptp(z) < 1e-9
        ring = w.outline.buffer(4.0).difference(w.outline.buffer(1.5))
        around = (s.labels == GROUND) & shapely.contains_xy(ring, cen[:, 0], cen[:, 1])
        assert np.median(cen[around, 2]) > z.max() + 0.25
    water = s.labels == WATER
    assert shapely.contains_xy(shapely.union_all(s.water_bodies).buffer(0.5), cen[water, 0], cen[water, 1]).all() \
        if s.waters else not water.any()


@pytest.mark.parametrize("style", SYNTH_STYLES)
def test_noise_free_sheet_is_2_5d_with_vertical_walls(style):
    s = _site(style, 1, noise_m=0.0)
    n = _normals(s)
    assert n[:, 2].min() > -1e-6, "no face looks down: no undersides, no overhangs"
    curved = np.isin(s.face_building, [i for i, b in enumerate(s.buildings) if b.roof == "dome"])
    steep = (s.face_building >= 0) & ~curved & (np.abs(n[:, 2]) < 0.2)
    assert steep.any() and np.abs(n[steep, 2]).max() < 1e-6, "walls are exactly vertical"


def test_courtyard_has_a_closed_block_round_a_small_yard_and_small_two_storey_houses():
    for seed in (0, 5):
        s = _site("courtyard", seed)
        block, houses = s.buildings[0], s.buildings[1:]
        assert block.kind == "block" and len(block.footprint.interiors) == 1
        yard = shapely.Polygon(block.footprint.interiors[0])
        minx, miny, maxx, maxy = shapely.affinity.rotate(yard, -_angle(yard), origin="centroid").bounds
        assert 14.0 - 1e-6 <= min(maxx - minx, maxy - miny) and max(maxx - minx, maxy - miny) <= 20.0 + 1e-6
        assert 14.5 <= block.eave_height <= 15.5
        assert len(houses) + s.dropped.get("houses", 0) == 7 and len(houses) >= 5
        for h in houses:
            assert h.kind == "house" and h.footprint.area <= 70.0 + 1e-6 and 5.5 <= h.eave_height <= 6.5
            assert h.roof in ("gable", "hipped") and 4.0 <= h.footprint.distance(block.footprint) <= 12.0
        # The yard is open ground (no building face inside it) and walls face into it.
        cen = _centroids(s)
        in_yard = shapely.contains_xy(yard.buffer(-0.5), cen[:, 0], cen[:, 1])
        assert in_yard.any() and not (s.labels[in_yard] == BUILDING).any()


def _angle(poly):
    """Direction (deg) of the first edge of a polygon's exterior."""
    (x0, y0), (x1, y1) = poly.exterior.coords[:2]
    return np.degrees(np.arctan2(y1 - y0, x1 - x0))


def test_crowns_reach_over_house_roofs_without_breaking_the_sheet():
    s = _site("courtyard", 0)
    cen = _centroids(s)
    covered = 0
    for h in s.buildings[1:]:
        inside = shapely.contains_xy(h.footprint.buffer(-0.3), cen[:, 0], cen[:, 1])
        veg = inside & (s.labels == VEGETATION)
        covered += veg.any()
        assert (cen[veg, 2] > h.base_z + h.eave_height - 0.5).all(), "the crown lies over the roof"
        assert (s.face_building[veg] == -1).all()
    assert covered >= 1


def test_street_rows_face_each_other_across_8_to_10_m():
    for seed in (0, 5):
        s = _site("street", seed)
        fps = [b.footprint for b in s.buildings]
        assert all(b.kind == "row" and 14.5 <= b.eave_height <= 15.5 for b in s.buildings)
        nearest = [min(f.distance(g) for g in fps if g is not f) for f in fps]
        assert min(nearest) >= 8.0 - 1e-6 and max(nearest) <= 10.0 + 1e-6
        assert all(8.0 <= w <= 10.0 for w in (r.minimum_rotated_rectangle for r in s.road_strips)
                   for w in [min(_rect_sides(w))])


def _rect_sides(rect):
    x, y = np.asarray(rect.exterior.coords).T
    return np.hypot(np.diff(x), np.diff(y))[:2]


def test_campus_has_l_u_blocks_a_domed_tower_a_gabled_hall_and_a_pond_beside_a_building():
    for seed in (0, 5):
        s = _site("campus", seed)
        kinds = {b.kind: b for b in s.buildings}
        assert {"L", "U", "hall", "domed_tower", "slab"} <= set(kinds)
        assert kinds["hall"].roof == "gable" and kinds["domed_tower"].roof == "dome"
        assert 33.0 <= kinds["domed_tower"].ridge_height <= 37.0
        pond = s.waters[0]
        assert pond.kind == "pond" and min(b.footprint.distance(pond.outline) for b in s.buildings) <= 10.0


def test_riverside_rises_20_m_beside_a_river_18_to_26_m_wide_with_mono_pitch_sheds():
    for seed in (0, 5):
        s = _site("riverside", seed)
        ground = s.labels == GROUND
        z = _centroids(s)[ground, 2]
        assert 17.0 <= np.percentile(z, 99.5) - np.percentile(z, 0.5) <= 24.0
        river = s.waters[0]
        assert river.kind == "river"
        # Widths across the flow, away from the clipped ends.
        flow = _flow_direction(river.outline)
        w = river_widths(river.outline, flow, shapely.box(*s.bounds).buffer(-0.5))
        # Cuts across the estimated mean flow are within ~3 % of the local width where the river meanders.
        assert len(w) > 20 and 18.0 * 0.97 <= w.min() and w.max() <= 26.0 * 1.03 and np.ptp(w) > 2.0
        sheds = [b for b in s.buildings if b.kind == "shed"]
        assert len(sheds) >= 2 and all(b.roof == "mono-pitch" and b.ridge_height > b.eave_height for b in sheds)
        assert all(4.0 <= b.footprint.distance(river.outline) <= 10.0 for b in sheds)
        slab = [b for b in s.buildings if b.kind == "slab"]
        assert slab and slab[0].eave_height >= 18.0


def _flow_direction(outline):
    rect = outline.minimum_rotated_rectangle
    c = np.asarray(rect.exterior.coords)
    edges = np.diff(c, axis=0)[:2]
    d = edges[np.argmax(np.linalg.norm(edges, axis=1))]
    return d / np.linalg.norm(d)


def test_harbour_basin_lies_below_the_quays_beside_warehouses():
    for seed in (0, 5):
        s = _site("harbour", seed)
        basin = s.waters[0]
        assert basin.kind == "basin" and basin.drop >= 1.5
        near = [b for b in s.buildings if 4.0 <= b.footprint.distance(basin.outline) <= 8.0]
        assert len(near) >= 3


def test_same_seed_same_mesh_plain_and_randomised():
    for style, rnd in (("courtyard", False), ("riverside", True)):
        a = generate_site(3, SynthParams(style=style, randomise=rnd, size_m=120.0))
        b = generate_site(3, SynthParams(style=style, randomise=rnd, size_m=120.0))
        for name in ("vertices", "faces", "face_colors", "labels", "face_building", "face_facet"):
            assert np.array_equal(getattr(a, name), getattr(b, name)), (style, rnd, name)
    c = generate_site(4, SynthParams(style="riverside", randomise=True, size_m=120.0))
    assert c.vertices.shape != a.vertices.shape or not np.array_equal(c.vertices, a.vertices)


def test_randomise_varies_resolution_palette_water_and_crowns_reproducibly():
    small = dict(style="courtyard", size_m=120.0)
    plain = generate_site(2, SynthParams(**small))
    sites = [generate_site(seed, SynthParams(**small, randomise=True)) for seed in (2, 3, 4, 6)]
    edges = [s.params.edge_m for s in sites]
    assert all(0.5 <= e <= 2.0 for e in edges) and np.ptp(edges) > 0.2
    assert all(0.0 <= s.params.noise_m <= min(0.08, 0.1 * s.params.edge_m) for s in sites)
    # The layout is the plain site's: same buildings at the same places.
    assert [b.kind for b in sites[0].buildings] == [b.kind for b in plain.buildings]
    assert sites[0].buildings[0].footprint.equals_exact(plain.buildings[0].footprint, 1e-9)
    assert len({s.waters[0].colour for s in sites}) >= 2
    assert len({t.shape for s in sites for t in s.trees}) >= 2
    roof_means = [s.face_colors[(s.labels == BUILDING) & (_normals(s)[:, 2] > 0.9)].mean(axis=0) for s in sites]
    assert np.ptp(np.array(roof_means), axis=0).max() > 0.05
    for s in sites:
        _assert_stitched_sheet(s)


def test_utm_output_keeps_the_origin_on_earth(tmp_path):
    s = _site("harbour", 0)
    out = write_site(s, tmp_path / "h", "h", origin_lat=60.1699, origin_lon=24.9384, origin_alt=10.0, utm=True)
    m = load_mesh(out / "mesh.ply")
    site = PlanParams.from_toml(out / "site.toml").site
    assert site.crs == "EPSG:32635" and m.origin[0] > 3e5 and m.origin[1] > 6e6
    assert np.array_equal(m.gt_labels, s.labels)
    geo = LocalGeoref.from_site(site, m.origin)
    # The file holds LOCAL + the origin's UTM coordinates, so LOCAL (0, 0, 0) sits at the origin.
    local0 = m.vertices[0] - s.vertices[0]
    lat, lon, alt = geo.to_wgs84(local0[None])
    assert abs(lat[0] - 60.1699) < 1e-7 and abs(lon[0] - 24.9384) < 1e-7 and abs(alt[0] - 10.0) < 1e-6


def test_style_parameter_is_validated():
    with pytest.raises(ParameterError, match="style"):
        SynthParams(style="igloo")
    with pytest.raises(ParameterError, match="terrain_rise_m"):
        SynthParams(terrain_rise_m=-1.0)
    with pytest.raises(ParameterError, match="courtyard site"):
        generate_site(0, replace(SynthParams(style="courtyard"), size_m=40.0))
