"""QGroundControl `.plan` JSON (`<stem>.plan`): the MAVLink items plus an inclusion geofence."""

from __future__ import annotations

import json
import math

import numpy as np
import shapely

from semplan_ops.core.errors import InfeasiblePlanError
from semplan_ops.core.geodesy import LocalGeoref
from semplan_ops.mission.common import CAPTURE_COMMAND, FIRMWARE_TYPE, ML, VEHICLE_TYPE, MissionFormat, MissionPart

#: Extra fence growth (m) beyond the margin: absorbs the difference between map projections.
FENCE_SLACK_M = 0.5


def plan_json(items: list[tuple], home_wgs, speed_m_s: float, fence: list[list[list[float]]],
              firmware_type: int) -> str:
    """QGroundControl `.plan` JSON of the items (item 0 = home goes to plannedHomePosition).

    Navigation items carry Altitude (m above home, AltitudeMode 1 = relative); NaN parameters are
    written as null, as QGC does. fence: inclusion polygons as [[lat, lon], ...]; firmware_type:
    MAV_AUTOPILOT of the vehicle (`common.FIRMWARE_TYPE`).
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
            "firmwareType": int(firmware_type),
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


def route_fence(rows, home, margin_m: float, georef: LocalGeoref) -> list[list[list[float]]]:
    """Inclusion fence of one file built from its route: the convex hull of the file's waypoints, regions of
    interest and home (LOCAL x, y; one simple polygon every GCS accepts) grown by margin_m +
    `FENCE_SLACK_M` with mitred corners, so every waypoint lies at least margin_m inside it even when a
    consumer measures in its own map projection. rows: the part's `common.georeferenced` rows. The route
    wins: the fence is drawn around what the route flies, never the route cut to a fence.
    Returns [[[lat, lon], ...]] (one ring, not closed)."""
    pts = [rows[["x", "y"]].to_numpy(np.float64), np.asarray(home, dtype=np.float64)[None, :2]]
    roi = rows[["roi_x", "roi_y"]].to_numpy(np.float64)
    pts.append(roi[np.isfinite(roi).all(axis=1)])
    hull = shapely.MultiPoint(np.vstack(pts)).convex_hull
    grown = shapely.buffer(hull, margin_m + FENCE_SLACK_M, quad_segs=4, join_style="mitre")
    xy = np.asarray(grown.exterior.coords)[:-1]
    lat, lon, _ = georef.to_wgs84(np.column_stack([xy, np.full(len(xy), float(home[2]))]))
    return [[[float(a), float(b)] for a, b in zip(lat, lon)]]


def user_fence(rows, home, polygon, margin_m: float, georef: LocalGeoref) -> list[list[list[float]]]:
    """The user's inclusion fence ([mission] fence_polygon, [(lat, lon), ...]) for one file, after checking
    that the file's whole flight path (home, its rows in order, home) stays margin_m inside it: the fence
    wins and is never moved, so a route that leaves it is refused (InfeasiblePlanError naming the first
    row outside) rather than flown into the failsafe. rows: the part's `common.georeferenced` rows."""
    lat = np.array([p[0] for p in polygon])
    lon = np.array([p[1] for p in polygon])
    ring = georef.from_wgs84(lat, lon, np.full(len(lat), georef.to_wgs84(np.asarray(home)[None])[2][0]))[:, :2]
    poly = shapely.make_valid(shapely.Polygon(ring))
    inner = shapely.buffer(poly, -margin_m, join_style="mitre")
    path = np.vstack([np.asarray(home, dtype=np.float64)[None, :2], rows[["x", "y"]].to_numpy(np.float64),
                      np.asarray(home, dtype=np.float64)[None, :2]])
    legs = shapely.linestrings(np.stack([path[:-1], path[1:]], axis=1))
    bad = np.flatnonzero(~shapely.within(legs, inner) & (shapely.length(legs) > 0) |
                         ~shapely.contains_xy(inner, path[:-1, 0], path[:-1, 1]))
    if len(bad):
        k = int(bad[0])
        where = "home" if k == 0 else f"route row order {int(rows['order'].iloc[k - 1])}"
        depth = float(shapely.distance(poly.exterior, legs[k]))
        raise InfeasiblePlanError(
            f"[mission] fence_polygon: {len(bad)} legs of the flight leave the fence or come within "
            f"fence_margin_m = {margin_m} m of it, first the leg from {where} ({depth:.1f} m from the fence line); "
            "the fence is kept as given: widen it, or clear fence_polygon to fence the route itself")
    return [[[float(a), float(b)] for a, b in polygon]]


def part_file(part: MissionPart) -> tuple[bytes, int]:
    """The part's `.plan` bytes and its number of images (stop captures + strip views)."""
    data = plan_json(part.items, part.home_wgs, part.speed_m_s, part.fence,
                     FIRMWARE_TYPE[part.params.autopilot]).encode()
    n_images = sum(1 for it in part.items if it[1] == CAPTURE_COMMAND) + int((part.rows["run"] >= 0).sum())
    return data, n_images


FORMAT = MissionFormat("plan", "QGroundControl", part_file)
