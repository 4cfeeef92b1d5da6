"""Geo-reference of the LOCAL frame: LOCAL metres <-> WGS84 latitude/longitude/altitude (pyproj).

The site's `[site]` section gives one of two geo-references (DESIGN.md "Frames and conventions"):

- `origin_lat`, `origin_lon`, `origin_alt`: the mesh (input) frame is local East-North-Up metres about
  that point. The conversion is exact ENU: geodetic -> ECEF (pyproj, EPSG:4979 -> EPSG:4978), then the
  ENU rotation at the origin; no map projection is involved, so heights include the Earth's curvature
  (a point 1 km east at ENU z = 0 is 7.8 cm below the origin's altitude). `origin_alt` is used as an
  ellipsoidal height for the ECEF step and all output altitudes are on the same datum as `origin_alt`
  (give it AMSL and the altitudes are AMSL to within the geoid's centimetre-level slope over a site).
- `crs` (e.g. "EPSG:3067"): the mesh frame is that projected CRS (x east, y north, metres). x, y are
  transformed to EPSG:4326 with `always_xy=True`; z is taken as the height the mesh carries (orthometric,
  e.g. N2000, for a compound CRS such as "EPSG:3067+3900") and passed through unchanged.

LOCAL = input frame minus the mesh origin (`ProxyMesh.origin`); every function here takes and returns
LOCAL coordinates, adding the origin back internally in float64.

Headings: the route's yaw is degrees clockwise from the frame's +y axis. For a projected CRS that is grid
north, which differs from true north by the meridian convergence (about 1 degree 100 km off the central
meridian of ETRS-TM35FIN); for ENU it is true north at the origin and differs elsewhere by the ENU
plane's own convergence (< 0.01 degree per km at mid latitudes). `true_heading` removes both the same
way: it maps a 1 m step along the yaw direction to WGS84 and takes the geodesic azimuth of that step.
"""

from __future__ import annotations

import numpy as np
import pyproj

from semplan_ops.core.params import SiteParams
from semplan_ops.core.errors import ParameterError

#: Length (m) of the step along a heading used to measure its true azimuth.
_HEADING_STEP_M = 1.0

_GEOD = pyproj.Geod(ellps="WGS84")


_MISSING = ("the site has no geo-reference, so mission files cannot be written: set [site] origin_lat, "
            "origin_lon and origin_alt (mesh in local ENU metres about that point) or [site] crs "
            "(mesh in a projected CRS, e.g. crs = \"EPSG:3067\") in site.toml")


class LocalGeoref:
    """LOCAL metric frame <-> WGS84. Build with `LocalGeoref.from_site`; `kind` is "enu" or "crs"."""

    def __init__(self, kind: str, origin, *, crs: str = "", lat0: float = 0.0, lon0: float = 0.0,
                 alt0: float = 0.0):
        self.kind = kind
        self.origin = np.asarray(origin, dtype=np.float64).reshape(3)
        self.crs = crs
        self.lat0, self.lon0, self.alt0 = float(lat0), float(lon0), float(alt0)
        if kind == "enu":
            self._geo_to_ecef = pyproj.Transformer.from_crs("EPSG:4979", "EPSG:4978", always_xy=True)
            self._ecef_to_geo = pyproj.Transformer.from_crs("EPSG:4978", "EPSG:4979", always_xy=True)
            self._ecef0 = np.array(self._geo_to_ecef.transform(self.lon0, self.lat0, self.alt0), dtype=np.float64)
            phi, lam = np.radians(self.lat0), np.radians(self.lon0)
            # Rows: east, north, up unit vectors in ECEF; ecef = ecef0 + enu @ R.
            self._rot = np.array([
                [-np.sin(lam), np.cos(lam), 0.0],
                [-np.sin(phi) * np.cos(lam), -np.sin(phi) * np.sin(lam), np.cos(phi)],
                [np.cos(phi) * np.cos(lam), np.cos(phi) * np.sin(lam), np.sin(phi)],
            ])
        elif kind == "crs":
            horizontal = _horizontal_crs(crs)
            self._to_geo = pyproj.Transformer.from_crs(horizontal, "EPSG:4326", always_xy=True)
            self._from_geo = pyproj.Transformer.from_crs("EPSG:4326", horizontal, always_xy=True)
        else:
            raise ParameterError(f"unknown geo-reference kind {kind!r}; expected 'enu' or 'crs'")

    @classmethod
    def from_site(cls, site: SiteParams, origin) -> "LocalGeoref":
        """Geo-reference from `[site]` and the mesh origin (3,) float64 (input frame = LOCAL + origin).

        Raises ParameterError naming the `[site]` keys when there is no geo-reference, when it is
        incomplete or ambiguous, or when `crs` is not a projected metric CRS pyproj knows.
        """
        origin = np.asarray(origin, dtype=np.float64).reshape(3)
        has_enu = site.origin_lat is not None or site.origin_lon is not None or site.origin_alt is not None
        if site.crs and has_enu:
            raise ParameterError(f"[site] crs = {site.crs!r} and [site] origin_lat/origin_lon/origin_alt are both "
                              "set: give either crs (projected mesh) or origin_lat/origin_lon/origin_alt "
                              "(local ENU mesh), not both")
        if site.crs:
            return cls("crs", origin, crs=site.crs)
        if not has_enu:
            raise ParameterError(_MISSING)
        missing = [k for k in ("origin_lat", "origin_lon", "origin_alt") if getattr(site, k) is None]
        if missing:
            raise ParameterError(f"[site] {', '.join(missing)} missing: a local ENU geo-reference needs "
                              "origin_lat, origin_lon and origin_alt (degrees, degrees, metres)")
        return cls("enu", origin, lat0=site.origin_lat, lon0=site.origin_lon, alt0=site.origin_alt)

    def to_wgs84(self, local) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """LOCAL points (N,3) m -> (lat (N,), lon (N,), alt (N,)): degrees, degrees, metres."""
        p = np.asarray(local, dtype=np.float64).reshape(-1, 3) + self.origin
        if self.kind == "enu":
            ecef = self._ecef0 + p @ self._rot
            lon, lat, alt = self._ecef_to_geo.transform(ecef[:, 0], ecef[:, 1], ecef[:, 2])
            return np.asarray(lat), np.asarray(lon), np.asarray(alt)
        lon, lat = self._to_geo.transform(p[:, 0], p[:, 1])
        return np.asarray(lat), np.asarray(lon), p[:, 2].copy()

    def from_wgs84(self, lat, lon, alt) -> np.ndarray:
        """(lat (N,), lon (N,), alt (N,)) degrees/degrees/metres -> LOCAL points (N,3) m."""
        lat = np.asarray(lat, dtype=np.float64).ravel()
        lon = np.asarray(lon, dtype=np.float64).ravel()
        alt = np.asarray(alt, dtype=np.float64).ravel()
        if self.kind == "enu":
            ecef = np.column_stack(self._geo_to_ecef.transform(lon, lat, alt))
            p = (ecef - self._ecef0) @ self._rot.T
        else:
            x, y = self._from_geo.transform(lon, lat)
            p = np.column_stack([x, y, alt])
        return p - self.origin

    def true_heading(self, local, yaw_deg) -> np.ndarray:
        """True heading (N,) degrees clockwise from north in [0, 360) of frame yaws (N,) at LOCAL points (N,3).

        The frame yaw is measured clockwise from +y (grid north for a CRS, ENU north otherwise); NaN stays NaN.
        """
        p = np.asarray(local, dtype=np.float64).reshape(-1, 3)
        yaw = np.broadcast_to(np.asarray(yaw_deg, dtype=np.float64), (len(p),))
        ok = np.isfinite(yaw)
        out = np.full(len(p), np.nan)
        if not ok.any():
            return out
        y = np.radians(yaw[ok])
        q = p[ok] + _HEADING_STEP_M * np.column_stack([np.sin(y), np.cos(y), np.zeros(len(y))])
        lat0, lon0, _ = self.to_wgs84(p[ok])
        lat1, lon1, _ = self.to_wgs84(q)
        az, _, _ = _GEOD.inv(lon0, lat0, lon1, lat1)
        out[ok] = np.mod(az, 360.0)
        return out


def _horizontal_crs(crs: str) -> pyproj.CRS:
    """The projected (horizontal) part of `[site] crs`; ParameterError when pyproj does not know it or it is not metric."""
    try:
        parsed = pyproj.CRS.from_user_input(crs)
    except pyproj.exceptions.CRSError as exc:
        raise ParameterError(f"[site] crs = {crs!r}: pyproj does not know this CRS ({exc}); give an authority "
                          "code of the projected CRS the mesh is in, e.g. crs = \"EPSG:3067\"") from exc
    horizontal = parsed.sub_crs_list[0] if parsed.is_compound else parsed
    units = {a.unit_name for a in horizontal.axis_info}
    if not horizontal.is_projected or units != {"metre"}:
        raise ParameterError(f"[site] crs = {crs!r} ({horizontal.name}) is not a projected CRS in metres; the mesh "
                          "frame must be metric (x east, y north), e.g. crs = \"EPSG:3067\", or use "
                          "origin_lat/origin_lon/origin_alt for a local ENU mesh")
    return horizontal
