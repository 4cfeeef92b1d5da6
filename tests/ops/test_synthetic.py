"""Synthetic scene generator: determinism, layout rules, mesh hygiene, noise model, demo site contents."""

from pathlib import Path

import numpy as np
import pytest
import shapely

from semplan_ops.core.labels import BUILDING, GROUND, VEGETATION, WATER
from semplan_ops.core.mesh_io import load_mesh
from semplan_ops.core.params import PlanParams, SynthParams
from semplan_ops.synthetic.buildings import SUBURB_KINDS
from semplan_ops.synthetic.generator import BUILDING_KINDS, building_scene, generate_site, write_site
from semplan_ops.core.errors import ParameterError

DEMO = Path(__file__).resolve().parents[2] / "data" / "sites" / "demo"
SMALL = SynthParams(size_m=130.0, n_buildings=3, n_trees=12, n_cars=3)


@pytest.fixture(scope="module")
def site():
    return generate_site(1)


def _edge_lengths(vertices, faces):
    v = vertices[faces]
    return np.linalg.norm(v[:, [1, 2, 0]] - v, axis=2)


def _noise_free(kind, seed=0):
    size = 100.0 if kind in ("hall", "block", "row") else 60.0
    return building_scene(kind, seed, SynthParams(size_m=size, n_buildings=1, n_trees=0, n_water=0, n_roads=0,
                                                  n_cars=0, terrain_amplitude_m=0.5, noise_m=0.0))


def test_same_seed_gives_identical_arrays_and_other_seed_differs():
    a, b, c = generate_site(7, SMALL), generate_site(7, SMALL), generate_site(8, SMALL)
    for name in ("vertices", "faces", "face_colors", "labels", "face_building", "face_facet"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert a.vertices.shape != c.vertices.shape or not np.array_equal(a.vertices, c.vertices)


def test_site_has_all_classes_buildings_and_a_tower(site):
    assert set(np.unique(site.labels)) == {GROUND, VEGETATION, BUILDING, WATER}
    kinds = [b.kind for b in site.buildings]
    assert len(kinds) == 6 and set(kinds) == set(SUBURB_KINDS)
    assert max(b.ridge_height for b in site.buildings) >= 30.0
    assert {b.roof for b in site.buildings} == {"flat", "gable", "hipped"}
    lo, hi = site.vertices.min(axis=0), site.vertices.max(axis=0)
    assert np.allclose(hi[:2] - lo[:2], 200.0, atol=0.5)


def test_buildings_keep_gaps_and_nothing_grows_inside_them(site):
    fps = [b.footprint for b in site.buildings]
    border = shapely.box(*site.bounds).exterior
    for i, f in enumerate(fps):
        assert f.distance(border) >= 15.0
        for g in fps[i + 1:]:
            assert f.distance(g) >= 15.0
    cen = site.vertices[site.faces].mean(axis=1)
    union = shapely.union_all(fps)
    inside = shapely.contains_xy(union.buffer(1.0), cen[:, 0], cen[:, 1])
    # Within a footprint (plus 1 m) only building faces and the ground along the wall foot exist.
    assert not np.isin(site.labels[inside], [VEGETATION, WATER]).any()
    assert not (shapely.contains_xy(union.buffer(-0.05), cen[:, 0], cen[:, 1]) & (site.labels != BUILDING)).any()
    # Water faces lie inside the true water outlines, at one flat level below the surrounding ground.
    water = site.labels == WATER
    assert shapely.contains_xy(shapely.union_all(site.water_bodies).buffer(0.5), cen[water, 0], cen[water, 1]).all()
    assert np.ptp(cen[water, 2]) < 1e-9


def test_surface_is_one_stitched_manifold_without_degenerate_faces(site):
    v, f = site.vertices, site.faces
    area = 0.5 * np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1)
    assert area.min() > 1e-3
    assert (f[:, 0] != f[:, 1]).all() and (f[:, 1] != f[:, 2]).all() and (f[:, 0] != f[:, 2]).all()
    # Directed edges: each appears once (consistent winding); undirected: at most two faces.
    directed = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    assert len(np.unique(directed, axis=0)) == len(directed)
    und, count = np.unique(np.sort(directed, axis=1), axis=0, return_counts=True)
    assert count.max() == 2
    # Open edges only on the site border: walls are stitched to the ground.
    ends = v[und[count == 1]].reshape(-1, 3)
    on_border = np.isclose(np.abs(ends[:, :2]), 100.0, atol=0.2).any(axis=1)
    assert on_border.all()


def test_edge_lengths_and_facade_subdivision(site):
    e = _edge_lengths(site.vertices, site.faces)
    not_canopy = site.labels != VEGETATION
    assert 0.8 <= np.median(e[not_canopy]) <= 1.3
    assert np.percentile(e[not_canopy], 99) <= 1.7
    assert e[not_canopy].min() >= 0.3
    # The tower's facades are subdivided into rows of about a metre.
    tower = [i for i, b in enumerate(site.buildings) if b.kind == "tower"][0]
    wall = (site.face_building == tower) & (np.abs(_normals(site)[:, 2]) < 0.1)
    assert wall.sum() > 2 * site.buildings[tower].ridge_height * 40


def _normals(s):
    v = s.vertices[s.faces]
    n = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
    return n / np.linalg.norm(n, axis=1, keepdims=True)


def test_vertex_noise_has_the_requested_spread():
    s = building_scene("box", 3)
    roof = (s.face_building == 0) & (_normals(s)[:, 2] > 0.9)
    z = s.vertices[np.unique(s.faces[roof])][:, 2]
    assert 0.02 <= z.std() <= 0.04  # noise_m = 0.03 on a flat roof
    assert abs(z.mean() - s.buildings[0].eave_z) < 0.01


@pytest.mark.parametrize("kind", BUILDING_KINDS)
def test_building_scene_facets_are_planar_and_truth_is_watertight(kind):
    s = _noise_free(kind)
    b = s.buildings[0]
    assert len(s.buildings) == 1 and b.kind == kind
    assert b.surface.is_watertight and b.surface.is_volume
    n = _normals(s)
    facets = np.unique(s.face_facet[s.face_facet >= 0])
    n_roof = {"flat": 1, "gable": 2, "hipped": 8 if kind == "block" else 4, "mono-pitch": 1, "dome": 2}[b.roof]
    n_walls = sum(len(r.coords) - 1 for r in [b.footprint.exterior, *b.footprint.interiors])
    assert len(facets) == n_walls + n_roof
    curved = facets[-1] if b.roof == "dome" else None  # the dome's cap is the last roof facet
    for fid in facets[facets != curved]:
        nn = n[s.face_facet == fid]
        assert np.abs(nn - nn[0]).max() < 1e-6, f"facet {fid} of {kind} is not planar"
    top = s.vertices[s.faces[s.face_building == 0]][..., 2].max()
    assert top == pytest.approx(b.ridge_z, abs=1e-6)
    if kind == "tower":
        assert b.ridge_height >= 30.0


def test_truth_volume_matches_the_analytic_volume():
    box_ = _noise_free("box").buildings[0]
    assert box_.surface.volume == pytest.approx(box_.footprint.area * box_.eave_height, rel=1e-6)
    g = _noise_free("gable").buildings[0]
    minx, miny, maxx, maxy = g.footprint.bounds
    prism = (maxx - minx) * (maxy - miny) * (g.ridge_height - g.eave_height) / 2
    assert g.surface.volume == pytest.approx(g.footprint.area * g.eave_height + prism, rel=1e-6)


def test_colours_are_plausible_per_class(site):
    c = site.face_colors
    assert c.dtype == np.float32 and c.min() >= 0 and c.max() <= 1
    water = c[site.labels == WATER].mean(axis=0)
    veg = c[site.labels == VEGETATION].mean(axis=0)
    assert water[2] > water[0] and veg[1] > veg[0] and veg[1] > veg[2]
    roof_means = [c[(site.face_building == i) & (_normals(site)[:, 2] > 0.5)].mean(axis=0)
                  for i in range(len(site.buildings))]
    assert np.ptp(np.array(roof_means), axis=0).max() > 0.1  # roofs differ in colour


def test_cars_are_ground_labelled_boxes_on_roads(site):
    raised = (site.face_building == -1) & (site.face_facet >= 0)
    assert raised.any()
    assert (site.labels[raised] == GROUND).all()


def test_write_site_round_trips_through_load_mesh(tmp_path):
    s = building_scene("hipped", 1)
    out = write_site(s, tmp_path / "one", "one", origin_lat=10.0, origin_lon=20.0, origin_alt=5.0)
    m = load_mesh(out / "mesh.ply")
    assert np.array_equal(m.faces, s.faces)
    assert np.allclose(m.vertices + m.origin, s.vertices, atol=1e-9)
    assert np.array_equal(m.gt_labels, s.labels)
    assert np.abs(m.face_colors - s.face_colors).max() <= 0.5 / 255 + 1e-6
    site_params = PlanParams.from_toml(out / "site.toml").site
    assert (site_params.name, site_params.origin_lat, site_params.origin_lon) == ("one", 10.0, 20.0)


def test_bad_synth_parameters_raise_clear_errors():
    with pytest.raises(ParameterError, match="edge_m"):
        SynthParams(edge_m=0.0)
    with pytest.raises(ParameterError, match="could not place 8 buildings"):
        generate_site(0, SynthParams(size_m=60.0, n_buildings=8))
    with pytest.raises(ParameterError, match="unknown kind"):
        building_scene("igloo")


def test_bundled_demo_is_seed_1_and_within_limits(site):
    path = DEMO / "mesh.ply"
    assert path.stat().st_size <= 6 * 1024 * 1024
    m = load_mesh(path)
    assert np.array_equal(m.faces, site.faces)
    assert np.array_equal(m.gt_labels, site.labels)
    assert np.allclose(m.vertices + m.origin, site.vertices, atol=1e-9)
    demo = PlanParams.from_toml(DEMO / "site.toml").site
    assert demo.name == "demo" and demo.has_georef


def test_planar_facets_stay_within_the_papers_colour_tolerance(site):
    # Region growing (§3.3.1) compares a face's colour with its region's mean at L1 <= 30/255.
    dev = []
    for fid in np.unique(site.face_facet[site.face_facet >= 0]):
        c = site.face_colors[site.face_facet == fid]
        dev.append(np.abs(c - c.mean(axis=0)).sum(axis=1))
    dev = np.concatenate(dev)
    assert np.median(dev) < 0.07 and (dev > 30 / 255).mean() < 0.05


@pytest.mark.parametrize("seed", [11, 12])
def test_small_sites_shrink_plans_to_fit_every_building(seed):
    s = generate_site(seed, SynthParams(size_m=80.0, n_buildings=2, include_tower=False, n_trees=4))
    a, b = (t.footprint for t in s.buildings)
    assert {t.kind for t in s.buildings} == {"L", "U"}
    assert a.distance(b) >= 15.0
    assert all(t.footprint.distance(shapely.box(*s.bounds).exterior) >= 15.0 for t in s.buildings)
