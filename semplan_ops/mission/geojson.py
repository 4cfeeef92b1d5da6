"""`route.geojson` (RFC 7946) for GIS viewers: home, one line per sortie, one point per photo."""

from __future__ import annotations

import json
import math

import pandas as pd

from semplan_ops.mission.common import MissionFormat


def route_geojson(rows: pd.DataFrame, home_wgs, stems_per_sortie: dict[int, list[str]], sorties) -> str:
    """`route.geojson` (RFC 7946, WGS84 lon/lat/alt): home, one LineString per sortie (home -> rows -> home,
    where it lands) and one Point per photo row with view_id, order, sortie, pitch_deg (written gimbal pitch),
    route_pitch_deg, yaw_deg (true heading, [0, 360)), alt (m above home) and alt_amsl.
    """
    h_lat, h_lon, h_alt = home_wgs
    home_coord = [h_lon, h_lat, h_alt]
    features = [{"type": "Feature", "geometry": {"type": "Point", "coordinates": home_coord},
                 "properties": {"kind": "home", "alt": 0.0, "alt_amsl": h_alt}}]
    for k, s in enumerate(sorties, start=1):
        sub = rows[rows["sortie"].to_numpy() == s]
        coords = [home_coord] + [[float(a), float(b), float(c)] for a, b, c in
                                 zip(sub["lon"], sub["lat"], sub["alt_amsl"])]
        coords.append(home_coord)
        features.append({"type": "Feature", "geometry": {"type": "LineString", "coordinates": coords},
                         "properties": {"kind": "route", "sortie": int(k), "n_waypoints": int(len(sub)),
                                        "files": stems_per_sortie[k]}})
    sortie_rank = {s: k for k, s in enumerate(sorties, start=1)}
    for r in rows[rows["view_id"] >= 0].itertuples(index=False):
        features.append({"type": "Feature",
                         "geometry": {"type": "Point", "coordinates": [float(r.lon), float(r.lat), float(r.alt_amsl)]},
                         "properties": {"kind": "viewpoint", "view_id": int(r.view_id), "order": int(r.order),
                                        "sortie": sortie_rank[r.sortie], "pitch_deg": float(r.gimbal_pitch_deg),
                                        "route_pitch_deg": float(r.pitch_deg),
                                        "yaw_deg": None if math.isnan(r.heading_deg) else float(r.heading_deg),
                                        "alt": float(r.rel_alt), "alt_amsl": float(r.alt_amsl)}})
    return json.dumps({"type": "FeatureCollection", "features": features}, allow_nan=False)


FORMAT = MissionFormat("route.geojson", "QGIS or any GIS viewer (GeoJSON)", route_geojson)
