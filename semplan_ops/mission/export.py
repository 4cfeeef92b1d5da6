"""Flight mission export: MAVLink `QGC WPL 110`, QGroundControl `.plan`, DJI WPML `.kmz`, `route.geojson`.

Input is the `route.parquet` table (DESIGN.md; LOCAL x, y, z; `view_id = -1` rows are transit waypoints)
and a `LocalGeoref`. `build_missions` builds every file in memory (name -> bytes) so the Dagster layer
stores them as it likes; `write_missions` is the only function here that touches the file system.

Command sequence (MAVLink `.waypoints` and QGC `.plan` carry the same items; the `.plan` has no item 0
because QGC keeps the home position in `plannedHomePosition`):

    0  home                      MAV_CMD_NAV_WAYPOINT, MAV_FRAME_GLOBAL, altitude AMSL (ArduPilot layout)
    1  MAV_CMD_NAV_TAKEOFF       to the first waypoint's height above home, above home
    2  MAV_CMD_DO_CHANGE_SPEED   ground speed = route speed
    per photo row:
       MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW (1000)  param1 pitch, param2 heading (earth frame: flags =
                                 GIMBAL_MANAGER_FLAGS_YAW_LOCK in x), param3/4 rates 0 (ArduPilot takes
                                 zero rates as angle control), z = gimbal id 0 (primary)
       MAV_CMD_NAV_WAYPOINT      param1 hold = photo stop, param4 heading, MAV_FRAME_GLOBAL_RELATIVE_ALT
       MAV_CMD_IMAGE_START_CAPTURE (2000)  param3 = 1 image, param4 = capture sequence number (1-based)
    per transit row:             MAV_CMD_NAV_WAYPOINT only (no hold, no capture)
    end                          MAV_CMD_NAV_RETURN_TO_LAUNCH when [mission] rtl_at_end

Why this order: autopilots run the DO commands that follow a NAV command once that NAV command is done.
The gimbal command therefore sits *before* its waypoint (it turns the camera during the approach) and the
capture *after* it (it fires when the vehicle has reached the point and held for the photo stop).
DO_GIMBAL_MANAGER_PITCHYAW is chosen over DO_MOUNT_CONTROL because it is the current gimbal protocol v2
command in both ArduPilot (4.3+) and PX4, with an explicit earth-frame yaw. The `.plan` declares
firmwareType 3 (ArduPilot): the `.waypoints` layout with home as item 0 and every altitude relative to it
is ArduPilot's. ArduCopter yaws by its WP_YAW_BEHAVIOR setting and may ignore NAV_WAYPOINT param4; the
gimbal command's earth-frame yaw carries the heading as well.

Conventions in every format: gimbal pitch = the route's `pitch_deg` (0 horizontal, -90 down) clamped only
to the camera's gimbal limits (clamped views are counted in the report); heading = the route's yaw turned
into a true heading by `LocalGeoref.true_heading` (clockwise from north; [0, 360) in MAVLink waypoints,
(-180, 180] where a format requires it: gimbal yaw, DJI waypointHeadingAngle). Heights are relative to
the take-off point (home); the planned home position is home's georef altitude.

Route rows that coincide with home (route.py ends every sortie with a row at home) are not written:
the return is the RTL item / DJI finishAction goHome.

Files: `mission.*` for a one-sortie plan, `mission_s<k>.*` (k = 1, 2, ... in sortie order) otherwise.
A sortie with more route rows (navigation waypoints) than `[mission] max_waypoints_per_file` is split into
consecutive parts (`split_sortie`) of at most that many navigation waypoints, named `<stem>_part<p>.*`
(p = 1, 2, ...), e.g. `mission_part1.plan`, `mission_s2_part3.kmz`. Every part is a complete mission
(take-off, its rows, RTL), so the vehicle lands between parts; the unplanned legs between home and a cut
are flown at the sortie's highest route height (transfer waypoints). The report lists the split sorties.
"""

from __future__ import annotations

import io
import json
import math
import os
import tempfile
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

import numpy as np
import pandas as pd
import shapely
from pymavlink import mavutil, mavwp

from semplan_ops.core.geodesy import LocalGeoref
from semplan_ops.core.params import CameraParams, MissionParams, RouteParams
from semplan_ops.core.errors import InfeasiblePlanError

ML = mavutil.mavlink

#: route.parquet columns the exporter reads.
ROUTE_INPUT_COLUMNS = ("order", "view_id", "x", "y", "z", "pitch_deg", "yaw_deg", "sortie")

#: QGC plan firmwareType (MAV_AUTOPILOT_ARDUPILOTMEGA) and vehicleType (MAV_TYPE_QUADROTOR).
FIRMWARE_TYPE = ML.MAV_AUTOPILOT_ARDUPILOTMEGA
VEHICLE_TYPE = ML.MAV_TYPE_QUADROTOR
GIMBAL_COMMAND = ML.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW
CAPTURE_COMMAND = ML.MAV_CMD_IMAGE_START_CAPTURE

#: Route rows closer than this (m) to home are the sortie's return leg, replaced by RTL / goHome.
HOME_TOLERANCE_M = 0.5

WPML_NS = "http://www.dji.com/wpmz/1.0.2"
KML_NS = "http://www.opengis.net/kml/2.2"
ET.register_namespace("", KML_NS)
ET.register_namespace("wpml", WPML_NS)

#: DJI limits: takeOffSecurityHeight range (m), maximum transitional speed (m/s), lowest RTH height (m).
_DJI_TAKEOFF_HEIGHT = (1.2, 1500.0)
_DJI_MAX_SPEED = 15.0
_DJI_MIN_RTH_M = 20.0

#: Fixed zip entry time: the same plan gives byte-identical files (stable data versions).
_ZIP_TIME = (1980, 1, 1, 0, 0, 0)


def build_missions(route: pd.DataFrame, home, georef: LocalGeoref, params: MissionParams = MissionParams(),
                   camera: CameraParams = CameraParams(), speed_m_s: float = RouteParams().speed_m_s,
                   site_polygon_local=None, *, photo_stop_s: float = RouteParams().photo_stop_s,
                   created_ms: int = 0) -> tuple[dict[str, bytes], dict]:
    """All mission files of a route, in memory.

    route: the route.parquet table (columns `ROUTE_INPUT_COLUMNS`; LOCAL x, y, z in m; pitch_deg, yaw_deg
    in degrees, DESIGN.md convention; sortie numbers, any integers, written in ascending order).
    home: (3,) LOCAL take-off point, m. speed_m_s: cruise speed, m/s (DJI files cap it at 15 m/s).
    site_polygon_local: (k, 2) LOCAL x, y (m) of the site outline or any site points (e.g. mesh vertices);
    the QGC geofence is their convex hull grown by `[mission] geofence_margin_m`; None = no fence.
    photo_stop_s: hold time (s) at photo waypoints. created_ms: WPML create/update time (ms since the
    epoch; 0 keeps the output deterministic).

    Returns (files, report): files maps a file name (see the module docstring) to its bytes; report has
    n_views, n_transit, n_capture_items per format, n_pitch_clamped, files, parts_per_sortie,
    split_sorties, n_home_rows_dropped, firmware_type, gimbal_command.
    """
    rows = _route_rows(route)
    home = np.asarray(home, dtype=np.float64).reshape(-1)
    if home.shape != (3,) or not np.isfinite(home).all():
        raise InfeasiblePlanError(f"home point must be 3 finite LOCAL coordinates (x, y, z), got {home.tolist()}")
    if not speed_m_s > 0:
        raise InfeasiblePlanError(f"speed_m_s = {speed_m_s}: the cruise speed must be > 0 m/s")

    at_home = np.linalg.norm(rows[["x", "y", "z"]].to_numpy() - home, axis=1) < HOME_TOLERANCE_M
    n_dropped = int(at_home.sum())
    rows = rows[~at_home].reset_index(drop=True)
    if rows.empty:
        raise InfeasiblePlanError("the route has no waypoint away from home: nothing to fly")

    pitch = rows["pitch_deg"].to_numpy(np.float64)
    is_view = rows["view_id"].to_numpy() >= 0
    if not np.isfinite(pitch[is_view]).all():
        raise InfeasiblePlanError("route photo rows (view_id >= 0) need a finite pitch_deg; found NaN")
    gimbal = np.clip(pitch, camera.gimbal_pitch_min_deg, camera.gimbal_pitch_max_deg)
    n_clamped = int((is_view & (np.abs(gimbal - pitch) > 1e-9)).sum())

    h_lat, h_lon, h_alt = (float(v[0]) for v in georef.to_wgs84(home[None]))
    home_wgs = (h_lat, h_lon, h_alt)
    fence = _geofence(site_polygon_local, params, georef, home) if params.geofence else []
    sorties = np.unique(rows["sortie"].to_numpy())
    files: dict[str, bytes] = {}
    captures = {"waypoints": 0, "plan": 0, "kmz": 0}
    parts_per_sortie: dict[int, int] = {}
    stems_per_sortie: dict[int, list[str]] = {}
    for k, s in enumerate(sorties, start=1):
        parts = split_sortie(rows[rows["sortie"].to_numpy() == s], params.max_waypoints_per_file)
        parts_per_sortie[k] = len(parts)
        stems_per_sortie[k] = []
        for p, part in enumerate(parts, start=1):
            chunk = _georeferenced(part, georef, camera, h_alt)
            stem = "mission" + (f"_s{k}" if len(sorties) > 1 else "") + (f"_part{p}" if len(parts) > 1 else "")
            stems_per_sortie[k].append(stem)
            items = mission_items(chunk, home_wgs, params, speed_m_s, photo_stop_s)
            files[f"{stem}.waypoints"] = waypoints_text(items).encode()
            files[f"{stem}.plan"] = plan_json(items, home_wgs, speed_m_s, fence).encode()
            kmz, n_photos = wpml_kmz(chunk, home, params, speed_m_s, photo_stop_s, created_ms)
            files[f"{stem}.kmz"] = kmz
            n_cap = sum(1 for it in items if it[1] == CAPTURE_COMMAND)
            captures["waypoints"] += n_cap
            captures["plan"] += n_cap
            captures["kmz"] += n_photos
    rows = _georeferenced(rows, georef, camera, h_alt)
    files["route.geojson"] = route_geojson(rows, home_wgs, stems_per_sortie, sorties, params.rtl_at_end).encode()
    report = {
        "n_views": int(is_view.sum()),
        "n_transit": int((~is_view).sum()),
        "n_capture_items": captures,
        "n_pitch_clamped": n_clamped,
        "files": sorted(files),
        "parts_per_sortie": parts_per_sortie,
        "split_sorties": [k for k, n in parts_per_sortie.items() if n > 1],
        "n_home_rows_dropped": n_dropped,
        "firmware_type": int(FIRMWARE_TYPE),
        "gimbal_command": int(GIMBAL_COMMAND),
    }
    return files, report


def write_missions(out_dir, files: dict[str, bytes]) -> list[Path]:
    """Write `build_missions` files into out_dir (created if missing), each atomically (temp file, rename).

    Returns the written paths, sorted by name.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for name in sorted(files):
        fd, tmp = tempfile.mkstemp(dir=out, prefix=f".{name}.", suffix=".tmp")
        with os.fdopen(fd, "wb") as f:
            f.write(files[name])
        os.replace(tmp, out / name)
        paths.append(out / name)
    return paths


def _route_rows(route: pd.DataFrame) -> pd.DataFrame:
    """Validated copy of the route columns, in flight order."""
    missing = [c for c in ROUTE_INPUT_COLUMNS if c not in route.columns]
    if missing:
        raise InfeasiblePlanError(f"route table lacks columns {missing}; expected the route.parquet columns "
                           f"{list(ROUTE_INPUT_COLUMNS)}")
    rows = route[list(ROUTE_INPUT_COLUMNS)].sort_values("order", kind="stable").reset_index(drop=True)
    xyz = rows[["x", "y", "z"]].to_numpy(np.float64)
    if not np.isfinite(xyz).all():
        bad = rows["order"].to_numpy()[~np.isfinite(xyz).all(axis=1)][:5].tolist()
        raise InfeasiblePlanError(f"route rows with order {bad} have non-finite x, y or z")
    return rows


def split_sortie(rows: pd.DataFrame, max_waypoints: int) -> list[pd.DataFrame]:
    """One sortie's route rows (LOCAL) as consecutive files of at most max_waypoints navigation waypoints.

    A sortie that fits is one part, unchanged. Otherwise every part is a complete flight whose legs to and
    from home were not planned by the route stage, so they are flown at the sortie's highest route height
    (its detours clear the safety shell there): a part after the first starts with a transit row at that
    height above its first row, a part before the last ends with one above its last row. These transfer
    rows (view_id -1) count toward max_waypoints, so each part has at most max_waypoints - 2 route rows.
    """
    n = len(rows)
    if n <= max_waypoints:
        return [rows.reset_index(drop=True)]
    if max_waypoints < 3:
        raise InfeasiblePlanError(f"[mission] max_waypoints_per_file = {max_waypoints}: a sortie of {n} waypoints must "
                           "be split, and split files need room for 2 transfer waypoints besides route rows; "
                           "set max_waypoints_per_file >= 3")
    per_part = max_waypoints - 2
    z_transit = float(rows["z"].max())
    bounds = list(range(0, n, per_part))
    parts = []
    for i, start in enumerate(bounds):
        part = rows.iloc[start:start + per_part]
        pieces = [part]
        if i > 0:
            pieces.insert(0, _transfer_row(part.iloc[[0]], z_transit))
        if i < len(bounds) - 1:
            pieces.append(_transfer_row(part.iloc[[-1]], z_transit))
        parts.append(pd.concat(pieces, ignore_index=True))
    return parts


def _transfer_row(row: pd.DataFrame, z: float) -> pd.DataFrame:
    """A transit row (view_id -1) above the given one-row frame at height z (LOCAL m), same angles."""
    out = row.copy()
    out["view_id"] = -1
    out["z"] = z
    return out


def _georeferenced(rows: pd.DataFrame, georef: LocalGeoref, camera: CameraParams, home_alt: float) -> pd.DataFrame:
    """rows plus lat, lon, alt_amsl, rel_alt (m above home), heading_deg (true) and gimbal_pitch_deg (clamped)."""
    rows = rows.reset_index(drop=True).copy()
    xyz = rows[["x", "y", "z"]].to_numpy(np.float64)
    lat, lon, alt = georef.to_wgs84(xyz)
    rows["lat"], rows["lon"], rows["alt_amsl"] = lat, lon, alt
    rows["rel_alt"] = alt - home_alt
    rows["heading_deg"] = georef.true_heading(xyz, rows["yaw_deg"].to_numpy(np.float64))
    rows["gimbal_pitch_deg"] = np.clip(rows["pitch_deg"].to_numpy(np.float64), camera.gimbal_pitch_min_deg,
                                       camera.gimbal_pitch_max_deg)
    return rows


# ----------------------------------------------------------------------------------------- MAVLink

def mission_items(rows: pd.DataFrame, home_wgs, params: MissionParams, speed_m_s: float,
                  photo_stop_s: float) -> list[tuple]:
    """MAVLink mission items of one file: tuples (frame, command, p1, p2, p3, p4, x, y, z), item 0 = home.

    rows: route rows of the file with lat, lon, rel_alt (m above home), heading_deg, gimbal_pitch_deg
    columns; home_wgs: (lat, lon, alt AMSL). x, y are latitude/longitude degrees for global frames.
    """
    h_lat, h_lon, h_alt = home_wgs
    nan = float("nan")
    rel = ML.MAV_FRAME_GLOBAL_RELATIVE_ALT
    cmd = ML.MAV_FRAME_MISSION
    items = [
        (ML.MAV_FRAME_GLOBAL, ML.MAV_CMD_NAV_WAYPOINT, 0.0, 0.0, 0.0, 0.0, h_lat, h_lon, h_alt),
        (rel, ML.MAV_CMD_NAV_TAKEOFF, 0.0, 0.0, 0.0, nan, h_lat, h_lon, float(rows["rel_alt"].iloc[0])),
        (cmd, ML.MAV_CMD_DO_CHANGE_SPEED, 1.0, float(speed_m_s), -1.0, 0.0, 0.0, 0.0, 0.0),
    ]
    n_capture = 0
    for r in rows.itertuples(index=False):
        heading = float(r.heading_deg)
        wp = (rel, ML.MAV_CMD_NAV_WAYPOINT, 0.0, 0.0, 0.0, heading, float(r.lat), float(r.lon), float(r.rel_alt))
        if r.view_id < 0:
            items.append(wp)
            continue
        n_capture += 1
        items.append((cmd, GIMBAL_COMMAND, float(r.gimbal_pitch_deg), _wrap180(heading), 0.0, 0.0,
                      float(ML.GIMBAL_MANAGER_FLAGS_YAW_LOCK), 0.0, 0.0))
        items.append((wp[0], wp[1], float(photo_stop_s)) + wp[3:])
        items.append((cmd, CAPTURE_COMMAND, 0.0, 0.0, 1.0, float(n_capture), 0.0, 0.0, 0.0))
    if params.rtl_at_end:
        items.append((cmd, ML.MAV_CMD_NAV_RETURN_TO_LAUNCH, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
    return items


def waypoint_loader(items: list[tuple]) -> mavwp.MAVWPLoader:
    """pymavlink MAVWPLoader holding the items as MISSION_ITEM messages (item 0 current, all autocontinue)."""
    loader = mavwp.MAVWPLoader()
    for i, (frame, command, p1, p2, p3, p4, x, y, z) in enumerate(items):
        loader.add(ML.MAVLink_mission_item_message(0, 0, i, frame, command, int(i == 0), 1,
                                                    p1, p2, p3, p4, x, y, z))
    return loader


def waypoints_text(items: list[tuple]) -> str:
    """`QGC WPL 110` text of the items, as pymavlink's MAVWPLoader.save writes it.

    The one difference: latitude/longitude (x, y) get 8 decimals (1 mm) instead of save's 6 (11 cm),
    which would be coarser than MISSION_ITEM_INT's 1e-7 degrees and the 1 cm geo-reference contract.
    MAVWPLoader.load reads the text back unchanged.
    """
    lines = ["QGC WPL 110"]
    for w in waypoint_loader(items).wpoints:
        lines.append("%u\t%u\t%u\t%u\t%f\t%f\t%f\t%f\t%.8f\t%.8f\t%f\t%u" % (
            w.seq, w.current, w.frame, w.command, w.param1, w.param2, w.param3, w.param4,
            w.x, w.y, w.z, w.autocontinue))
    return "\n".join(lines) + "\n"


# ----------------------------------------------------------------------------------------- QGC plan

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


def _geofence(site_polygon_local, params: MissionParams, georef: LocalGeoref, home) -> list[list[list[float]]]:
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


# ----------------------------------------------------------------------------------------- DJI WPML

def wpml_kmz(rows: pd.DataFrame, home, params: MissionParams, speed_m_s: float, photo_stop_s: float,
             created_ms: int = 0) -> tuple[bytes, int]:
    """DJI WPML `.kmz` (zip with wpmz/template.kml and wpmz/waylines.wpml) of one file's route rows.

    rows need lat, lon, rel_alt (m above the take-off point), heading_deg, gimbal_pitch_deg, view_id.
    One placemark per row; photo rows get an actionGroup on reachPoint: gimbalRotate (absolute pitch)
    then takePhoto (file suffix `view<view_id>`). The aircraft stops at every point
    (toPointAndStopWithDiscontinuityCurvature) and turns to the heading while flying there.
    Returns (kmz bytes, number of takePhoto actions).
    """
    speed = min(float(speed_m_s), _DJI_MAX_SPEED)
    xyz = rows[["x", "y", "z"]].to_numpy(np.float64)
    path = np.vstack([home[None], xyz] + ([home[None]] if params.rtl_at_end else []))
    distance = float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum())
    duration = distance / speed + photo_stop_s * int((rows["view_id"] >= 0).sum())
    template_root, template = _kml_document(created_ms)
    waylines_root, waylines = _kml_document(None)
    for doc in (template, waylines):
        _mission_config(doc, rows, params, speed)
    t_folder = _sub(template, "Folder")
    _w(t_folder, "templateType", "waypoint")
    _w(t_folder, "templateId", 0)
    sys_param = _w(t_folder, "waylineCoordinateSysParam")
    _w(sys_param, "coordinateMode", "WGS84")
    _w(sys_param, "heightMode", "relativeToStartPoint")
    _w(t_folder, "autoFlightSpeed", _num(speed))
    _w(t_folder, "globalHeight", _num(rows["rel_alt"].iloc[0]))
    _w(t_folder, "caliFlightEnable", 0)
    _w(t_folder, "gimbalPitchMode", "usePointSetting")
    g_heading = _w(t_folder, "globalWaypointHeadingParam")
    _w(g_heading, "waypointHeadingMode", "followWayline")
    _w(g_heading, "waypointHeadingAngle", 0)
    _w(g_heading, "waypointPoiPoint", "0.000000,0.000000,0.000000")
    _w(g_heading, "waypointHeadingPoiIndex", 0)
    _w(t_folder, "globalWaypointTurnMode", "toPointAndStopWithDiscontinuityCurvature")
    _w(t_folder, "globalUseStraightLine", 1)
    w_folder = _sub(waylines, "Folder")
    _w(w_folder, "templateId", 0)
    _w(w_folder, "executeHeightMode", "relativeToStartPoint")
    _w(w_folder, "waylineId", 0)
    _w(w_folder, "distance", _num(distance))
    _w(w_folder, "duration", _num(duration))
    _w(w_folder, "autoFlightSpeed", _num(speed))
    n_photos = 0
    for i, r in enumerate(rows.itertuples(index=False)):
        n_photos += int(r.view_id >= 0)
        for folder, height_tag in ((t_folder, "height"), (w_folder, "executeHeight")):
            pm = _sub(folder, "Placemark")
            point = _sub(pm, "Point")
            _sub(point, "coordinates").text = f"{r.lon:.9f},{r.lat:.9f}"
            _w(pm, "index", i)
            _w(pm, height_tag, _num(r.rel_alt))
            if folder is t_folder:
                _w(pm, "useGlobalHeight", 0)
                _w(pm, "useGlobalSpeed", 0)
                _w(pm, "useGlobalHeadingParam", 0)
                _w(pm, "useGlobalTurnParam", 0)
            _w(pm, "waypointSpeed", _num(speed))
            _heading_param(pm, r.heading_deg)
            turn = _w(pm, "waypointTurnParam")
            _w(turn, "waypointTurnMode", "toPointAndStopWithDiscontinuityCurvature")
            _w(turn, "waypointTurnDampingDist", 0)
            _w(pm, "useStraightLine", 1)
            if r.view_id >= 0:
                _photo_actions(pm, i, int(r.view_id), float(r.gimbal_pitch_deg))
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as zf:
        for name, root in (("wpmz/template.kml", template_root), ("wpmz/waylines.wpml", waylines_root)):
            info = zipfile.ZipInfo(name, date_time=_ZIP_TIME)
            info.compress_type = zipfile.ZIP_DEFLATED
            zf.writestr(info, _xml_bytes(root))
    return buf.getvalue(), n_photos


def _kml_document(created_ms: int | None) -> tuple[ET.Element, ET.Element]:
    """(kml root, its Document); template.kml (created_ms given) carries author and times."""
    root = ET.Element(f"{{{KML_NS}}}kml")
    doc = _sub(root, "Document")
    if created_ms is not None:
        _w(doc, "author", "semplan")
        _w(doc, "createTime", int(created_ms))
        _w(doc, "updateTime", int(created_ms))
    return root, doc


def _mission_config(doc: ET.Element, rows: pd.DataFrame, params: MissionParams, speed: float) -> None:
    """wpml:missionConfig: safe fly-to, go home at the end and on RC loss, Mavic 3E drone and payload."""
    cfg = _w(doc, "missionConfig")
    _w(cfg, "flyToWaylineMode", "safely")
    _w(cfg, "finishAction", "goHome" if params.rtl_at_end else "noAction")
    _w(cfg, "exitOnRCLost", "executeLostAction")
    _w(cfg, "executeRCLostAction", "goBack")
    _w(cfg, "takeOffSecurityHeight", _num(np.clip(rows["rel_alt"].iloc[0], *_DJI_TAKEOFF_HEIGHT)))
    _w(cfg, "globalTransitionalSpeed", _num(speed))
    # Return-to-home climbs to at least the highest waypoint of the file, so it clears what the route clears.
    _w(cfg, "globalRTHHeight", _num(max(_DJI_MIN_RTH_M, math.ceil(float(rows["rel_alt"].max())))))
    drone = _w(cfg, "droneInfo")
    _w(drone, "droneEnumValue", params.drone_enum)
    _w(drone, "droneSubEnumValue", params.drone_sub_enum)
    payload = _w(cfg, "payloadInfo")
    _w(payload, "payloadEnumValue", params.payload_enum)
    _w(payload, "payloadPositionIndex", 0)


def _heading_param(pm: ET.Element, heading_deg: float) -> None:
    """waypointHeadingParam: turn smoothly to the true heading (in [-180, 180]); follow the line if unknown."""
    hp = _w(pm, "waypointHeadingParam")
    known = math.isfinite(heading_deg)
    _w(hp, "waypointHeadingMode", "smoothTransition" if known else "followWayline")
    _w(hp, "waypointHeadingAngle", _num(_wrap180(heading_deg)) if known else 0)
    _w(hp, "waypointPoiPoint", "0.000000,0.000000,0.000000")
    _w(hp, "waypointHeadingAngleEnable", int(known))
    _w(hp, "waypointHeadingPathMode", "followBadArc")
    _w(hp, "waypointHeadingPoiIndex", 0)


def _photo_actions(pm: ET.Element, index: int, view_id: int, pitch_deg: float) -> None:
    """actionGroup on reachPoint: gimbalRotate to the absolute pitch, then takePhoto, in sequence."""
    group = _w(pm, "actionGroup")
    _w(group, "actionGroupId", index)
    _w(group, "actionGroupStartIndex", index)
    _w(group, "actionGroupEndIndex", index)
    _w(group, "actionGroupMode", "sequence")
    trigger = _w(group, "actionTrigger")
    _w(trigger, "actionTriggerType", "reachPoint")
    rotate = _w(group, "action")
    _w(rotate, "actionId", 0)
    _w(rotate, "actionActuatorFunc", "gimbalRotate")
    rp = _w(rotate, "actionActuatorFuncParam")
    for tag, value in (("gimbalHeadingYawBase", "aircraft"), ("gimbalRotateMode", "absoluteAngle"),
                       ("gimbalPitchRotateEnable", 1), ("gimbalPitchRotateAngle", _num(pitch_deg)),
                       ("gimbalRollRotateEnable", 0), ("gimbalRollRotateAngle", 0),
                       ("gimbalYawRotateEnable", 0), ("gimbalYawRotateAngle", 0),
                       ("gimbalRotateTimeEnable", 0), ("gimbalRotateTime", 0), ("payloadPositionIndex", 0)):
        _w(rp, tag, value)
    photo = _w(group, "action")
    _w(photo, "actionId", 1)
    _w(photo, "actionActuatorFunc", "takePhoto")
    pp = _w(photo, "actionActuatorFuncParam")
    _w(pp, "payloadPositionIndex", 0)
    _w(pp, "fileSuffix", f"view{view_id}")
    _w(pp, "payloadLensIndex", "wide")
    _w(pp, "useGlobalPayloadLensIndex", 0)


def _sub(parent: ET.Element, tag: str) -> ET.Element:
    return ET.SubElement(parent, f"{{{KML_NS}}}{tag}")


def _w(parent: ET.Element, tag: str, text=None) -> ET.Element:
    """A wpml:<tag> child, with text when given."""
    el = ET.SubElement(parent, f"{{{WPML_NS}}}{tag}")
    if text is not None:
        el.text = str(text)
    return el


def _num(v) -> str:
    """Decimal text with 1e-6 resolution and no exponent; a non-finite value is an error, never a 0."""
    v = float(v)
    if not math.isfinite(v):
        raise InfeasiblePlanError(f"non-finite value {v} for a DJI WPML number (height, speed or angle)")
    return f"{v:.6f}".rstrip("0").rstrip(".")


def _xml_bytes(root: ET.Element) -> bytes:
    """UTF-8 XML document; serialised to a str first (ElementTree's byte writer is several times slower)."""
    ET.indent(root)
    return ('<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="unicode")).encode()


def _wrap180(deg: float) -> float:
    """Angle in degrees wrapped to (-180, 180]; NaN stays NaN."""
    w = math.fmod(deg, 360.0)
    if w > 180.0:
        w -= 360.0
    elif w <= -180.0:
        w += 360.0
    return w


# ----------------------------------------------------------------------------------------- GeoJSON

def route_geojson(rows: pd.DataFrame, home_wgs, stems_per_sortie: dict[int, list[str]], sorties,
                  rtl_at_end: bool) -> str:
    """`route.geojson` (RFC 7946, WGS84 lon/lat/alt): home, one LineString per sortie (home -> rows -> home
    when RTL) and one Point per photo row with view_id, order, sortie, pitch_deg (written gimbal pitch),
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
        if rtl_at_end:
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
