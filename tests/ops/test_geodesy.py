"""LocalGeoref: exact ENU and projected-CRS conversions, round trips, true headings, clear errors."""

from __future__ import annotations

import numpy as np
import pyproj
import pytest

from semplan_ops.core.geodesy import LocalGeoref
from semplan_ops.core.params import SiteParams
from semplan_ops.core.errors import ParameterError

GEOD = pyproj.Geod(ellps="WGS84")
#: WGS84 mean radius used for the curvature drop check, m.
R_EARTH = 6_371_000.0


def _spread(n=200, half=3000.0, seed=0):
    rng = np.random.default_rng(seed)
    return np.column_stack([rng.uniform(-half, half, n), rng.uniform(-half, half, n), rng.uniform(-20, 150, n)])


def test_enu_round_trip_within_1cm_with_large_offset():
    origin = np.array([7750.0, 4750.0, 30.0])  # SUM-tile-like offsets of the mesh frame
    g = LocalGeoref.from_site(SiteParams(origin_lat=22.3, origin_lon=114.2, origin_alt=12.0), origin)
    local = _spread() - origin[None] * [1, 1, 0]
    back = g.from_wgs84(*g.to_wgs84(local))
    assert np.abs(back - local).max() < 0.01


def test_enu_origin_maps_to_origin_point_and_north_step_is_true_north():
    origin = np.array([100.0, -50.0, 5.0])
    g = LocalGeoref.from_site(SiteParams(origin_lat=60.17, origin_lon=24.94, origin_alt=10.0), origin)
    # LOCAL = ENU - origin, so ENU (0, 0, 0) is LOCAL -origin and ENU (0, 1000, 0) is 1 km north.
    lat, lon, alt = g.to_wgs84(np.array([-origin, -origin + [0.0, 1000.0, 0.0], -origin + [1000.0, 0.0, 0.0]]))
    assert lat[0] == pytest.approx(60.17, abs=1e-10) and lon[0] == pytest.approx(24.94, abs=1e-10)
    assert alt[0] == pytest.approx(10.0, abs=1e-6)
    az, _, dist = GEOD.inv(lon[0], lat[0], lon[1], lat[1])
    assert dist == pytest.approx(1000.0, abs=0.01) and az == pytest.approx(0.0, abs=1e-6)
    az_e, _, dist_e = GEOD.inv(lon[0], lat[0], lon[2], lat[2])
    assert dist_e == pytest.approx(1000.0, abs=0.01) and az_e == pytest.approx(90.0, abs=0.01)
    # The tangent plane leaves the ellipsoid: 1 km away it is d^2 / (2R) = 7.8 cm higher.
    assert alt[1] - 10.0 == pytest.approx(1000.0 ** 2 / (2 * R_EARTH), abs=0.005)


def test_enu_heading_is_true_north_at_the_origin():
    g = LocalGeoref.from_site(SiteParams(origin_lat=45.0, origin_lon=7.0, origin_alt=300.0), np.zeros(3))
    yaw = np.array([0.0, 45.0, 90.0, 180.0, 270.0, 359.0])
    heading = g.true_heading(np.zeros((len(yaw), 3)), yaw)
    diff = (heading - yaw + 180.0) % 360.0 - 180.0
    assert np.abs(diff).max() < 1e-5
    assert np.isnan(g.true_heading(np.zeros((1, 3)), [np.nan])).all()


def test_crs_round_trip_helsinki_within_1cm():
    origin = np.array([385000.0, 6672000.0, 20.0])  # ETRS-TM35FIN, Helsinki
    g = LocalGeoref.from_site(SiteParams(crs="EPSG:3067"), origin)
    local = _spread(half=5000.0, seed=1)
    lat, lon, alt = g.to_wgs84(local)
    assert (59.9 < lat).all() and (lat < 60.3).all() and (24.7 < lon).all() and (lon < 25.2).all()
    np.testing.assert_allclose(alt, local[:, 2] + 20.0)  # heights pass through unchanged
    assert np.abs(g.from_wgs84(lat, lon, alt) - local).max() < 0.01


def test_crs_central_meridian_and_convergence():
    # EPSG:3067's central meridian is 27 E (false easting 500 km): no convergence there.
    g = LocalGeoref.from_site(SiteParams(crs="EPSG:3067"), np.array([500000.0, 6650000.0, 0.0]))
    lat, lon, _ = g.to_wgs84(np.zeros((1, 3)))
    assert lon[0] == pytest.approx(27.0, abs=1e-9)
    assert g.true_heading(np.zeros((1, 3)), [0.0])[0] % 360.0 == pytest.approx(0.0, abs=1e-4)
    # 115 km west, grid north points east of true north by ~ (lon - 27) sin(lat) degrees.
    west = LocalGeoref.from_site(SiteParams(crs="EPSG:3067"), np.array([385000.0, 6672000.0, 0.0]))
    la, lo, _ = west.to_wgs84(np.zeros((1, 3)))
    expected = (lo[0] - 27.0) * np.sin(np.radians(la[0]))
    heading = west.true_heading(np.zeros((2, 3)), [0.0, 90.0])
    assert (heading[0] + 180.0) % 360.0 - 180.0 == pytest.approx(expected, abs=0.01)
    assert heading[1] == pytest.approx(90.0 + expected, abs=0.01)


def test_missing_georef_names_site_keys():
    with pytest.raises(ParameterError) as err:
        LocalGeoref.from_site(SiteParams(), np.zeros(3))
    msg = str(err.value)
    for key in ("[site]", "origin_lat", "origin_lon", "origin_alt", "crs"):
        assert key in msg
    assert isinstance(err.value, ValueError)


def test_incomplete_enu_names_missing_key():
    with pytest.raises(ParameterError, match=r"\[site\] origin_alt missing"):
        LocalGeoref.from_site(SiteParams(origin_lat=60.0, origin_lon=25.0), np.zeros(3))


def test_unknown_crs_names_site_crs():
    with pytest.raises(ParameterError, match=r"\[site\] crs = 'EPSG:999999': pyproj does not know"):
        LocalGeoref.from_site(SiteParams(crs="EPSG:999999"), np.zeros(3))
    with pytest.raises(ParameterError, match=r"\[site\] crs = 'not a crs'"):
        LocalGeoref.from_site(SiteParams(crs="not a crs"), np.zeros(3))


def test_geographic_crs_rejected():
    with pytest.raises(ParameterError, match=r"\[site\] crs = 'EPSG:4326'.*not a projected CRS in metres"):
        LocalGeoref.from_site(SiteParams(crs="EPSG:4326"), np.zeros(3))


def test_both_georefs_rejected():
    with pytest.raises(ParameterError, match="not both"):
        LocalGeoref.from_site(SiteParams(crs="EPSG:3067", origin_lat=60.0, origin_lon=25.0, origin_alt=0.0),
                              np.zeros(3))


def test_compound_crs_uses_its_projected_part():
    g = LocalGeoref.from_site(SiteParams(crs="EPSG:3067+3900"), np.array([385000.0, 6672000.0, 20.0]))
    plain = LocalGeoref.from_site(SiteParams(crs="EPSG:3067"), np.array([385000.0, 6672000.0, 20.0]))
    pts = _spread(n=10, seed=2)
    np.testing.assert_allclose(np.array(g.to_wgs84(pts)), np.array(plain.to_wgs84(pts)), atol=1e-12)
