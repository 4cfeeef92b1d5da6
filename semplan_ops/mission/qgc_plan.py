"""QGroundControl `.plan` JSON (`<stem>.plan`): the MAVLink items plus an inclusion geofence."""

from __future__ import annotations

import json
import math

import numpy as np
import shapely

from semplan_ops.core.errors import InfeasiblePlanError
from semplan_ops.core.geodesy import LocalGeoref
from semplan_ops.core.params import MissionParams
from semplan_ops.mission.common import CAPTURE_COMMAND, FIRMWARE_TYPE, ML, VEHICLE_TYPE, MissionFormat, MissionPart


def plan_json(items: list[tuple], home_wgs, speed_m_s: float, fence: list[list[list[float]]]) -> str:
    """QGroundControl `.plan` JSON of the items (item 0 = home goes to plannedHomePosition).

    Navigation items carry Altitude (m above home, AltitudeMode 1 = relative); NaN parameters are
    written as null, as QGC does. fence: inclusion polygons as [[lat, lon], ...].
    """
    plan_items = []
    for jump_id, (frame, command, *prm) in enumerate(items[1:], start=1):
        item = {"type": "SimpleItem", "autoContinue": True, "command": int(command), "doJumpId": jump_id,
                "frame": int(frame), "params": [None if math.isnan(v) else v for v in prm]}
        if frame == ML.MAV_FRAME_GLOBAL_RELATIVE_ALT:
            item.update({"AMSLAltAboveTerrain": None, "Altitude": prm[6], "AltitudeMode": 1})
        plan_items.append(item)
    plan = {
        "fileType": "Plan",
        "version": 1,
        "groundStation": "QGroundControl",
        "mission": {
            "version": 2,
            "firmwareType": int(FIRMWARE_TYPE),
            "vehicleType": int(VEHICLE_TYPE),
            "cruiseSpeed": float(speed_m_s),
            "hoverSpeed": float(speed_m_s),
            "globalPlanAltitudeMode": 1,
            "plannedHomePosition": [home_wgs[0], home_wgs[1], home_wgs[2]],
            "items": plan_items,
        },
        "geoFence": {"version": 2, "circles": [],
                     "polygons": [{"polygon": poly, "inclusion": True, "version": 1} for poly in fence]},
        "rallyPoints": {"version": 2, "points": []},
    }
    return json.dumps(plan, allow_nan=False)


def geofence(site_polygon_local, params: MissionParams, georef: LocalGeoref, home) -> list[list[list[float]]]:
    """Inclusion fence: the convex hull of the site points (k, 2) LOCAL (an outline or e.g. the mesh vertices'
    x, y; one simple polygon a GCS accepts, never cutting into a concave site) grown by geofence_margin_m
    with mitred corners, as [[[lat, lon], ...]]."""
    if site_polygon_local is None:
        return []
    ring = np.asarray(site_polygon_local, dtype=np.float64)
    if ring.ndim != 2 or ring.shape[1] != 2 or len(ring) < 3 or not np.isfinite(ring).all():
        raise InfeasiblePlanError(f"site_polygon_local must be (k >= 3, 2) finite LOCAL x, y, got shape {ring.shape}")
    poly = shapely.MultiPoint(ring).convex_hull
    if poly.area <= 0.0:
        raise InfeasiblePlanError("site_polygon_local points are collinear: no area to fence")
    grown = shapely.buffer(poly, params.geofence_margin_m, quad_segs=4, join_style="mitre")
    xy = np.asarray(grown.exterior.coords)[:-1]
    pts = np.column_stack([xy, np.full(len(xy), home[2])])
    lat, lon, _ = georef.to_wgs84(pts)
    return [[[float(a), float(b)] for a, b in zip(lat, lon)]]



def part_file(part: MissionPart) -> tuple[bytes, int]:
    """The part's `.plan` bytes and its number of capture items."""
    data = plan_json(part.items, part.home_wgs, part.speed_m_s, part.fence).encode()
    return data, sum(1 for it in part.items if it[1] == CAPTURE_COMMAND)


FORMAT = MissionFormat("plan", "QGroundControl", part_file)
