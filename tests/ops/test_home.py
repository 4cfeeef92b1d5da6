"""Home (take-off) point selection."""

import numpy as np
import pytest

from semplan_ops.route.sorties import home_point
from semplan_ops.safety.shell import build_dsm_shell
from semplan_ops.synthetic.generator import building_scene
from semplan_ops.core.errors import InfeasiblePlanError


@pytest.fixture(scope="module")
def scene():
    site = building_scene("box", seed=3)
    shell = build_dsm_shell(site.vertices, site.faces, 1.0)
    return site, shell


def test_default_home_is_open_ground_nearest_the_centre(scene):
    site, shell = scene
    home = home_point(site.vertices, site.faces, site.labels, shell)
    footprint = site.buildings[0].footprint
    from shapely.geometry import Point

    # the building stands on the centre: home is outside it by at least the open radius, on the ground
    assert footprint.distance(Point(home[:2])) >= 4.0
    assert footprint.distance(Point(home[:2])) < 15.0
    assert abs(home[2] - site.vertices[:, 2].min()) < 1.5


def test_takeoff_given_in_the_input_frame(scene):
    site, shell = scene
    origin = np.array([1000.0, 2000.0, 0.0])
    home = home_point(site.vertices, site.faces, site.labels, shell, takeoff=(1025.0, 2025.0), origin=origin)
    assert home[:2].tolist() == [25.0, 25.0]
    i = int((25.0 - shell.origin_xy[0]) // shell.cell_size)
    j = int((25.0 - shell.origin_xy[1]) // shell.cell_size)
    assert home[2] == pytest.approx(shell.elevation[i, j])
    home3 = home_point(site.vertices, site.faces, site.labels, shell, takeoff=(1025.0, 2025.0, 7.0), origin=origin)
    assert home3.tolist() == [25.0, 25.0, 7.0]


def test_no_ground_is_a_clear_error(scene):
    site, shell = scene
    with pytest.raises(InfeasiblePlanError, match=r"\[site\] takeoff"):
        home_point(site.vertices, site.faces, np.full(len(site.faces), 3), shell)


def test_takeoff_on_a_roof_is_rejected(scene):
    site, shell = scene
    centre = site.buildings[0].footprint.centroid
    with pytest.raises(InfeasiblePlanError, match=r"\[site\] takeoff .* building"):
        home_point(site.vertices, site.faces, site.labels, shell, takeoff=(centre.x, centre.y))


def test_landing_rows_are_the_sortie_ends_at_home():
    from semplan_ops.route.rows import HOME_TOLERANCE_M, landing_rows

    home = np.array([1.0, 2.0, 0.0])
    xyz = np.array([[1.0, 2.0, 20.0], [5.0, 5.0, 30.0], home + [0.0, 0.0, 0.4 * HOME_TOLERANCE_M],
                    [1.0, 2.0, 20.0], home, [9.0, 9.0, 30.0]])
    sortie = np.array([1, 1, 1, 2, 2, 2])
    # sortie 1 lands at home; in sortie 2 home is passed mid-sortie and the last row is elsewhere
    assert landing_rows(xyz, sortie, home).tolist() == [False, False, True, False, False, False]
