"""DJI WPML `.kmz` (`<stem>.kmz`: wpmz/template.kml and wpmz/waylines.wpml) for DJI Pilot 2."""

from __future__ import annotations

import io
import math
import xml.etree.ElementTree as ET
import zipfile

import numpy as np
import pandas as pd

from semplan_ops.core.errors import InfeasiblePlanError
from semplan_ops.core.params import MissionParams
from semplan_ops.mission.common import MissionFormat, MissionPart, leg_speeds, run_end, trigger_spacing, wrap180

WPML_NS = "http://www.dji.com/wpmz/1.0.2"
KML_NS = "http://www.opengis.net/kml/2.2"
ET.register_namespace("", KML_NS)
ET.register_namespace("wpml", WPML_NS)

#: DJI's shortest distance between adjacent waypoints, m.
DJI_MIN_SPACING_M = 0.5
#: DJI limits: takeOffSecurityHeight range (m), maximum transitional speed (m/s), lowest RTH height (m).
_DJI_TAKEOFF_HEIGHT = (1.2, 1500.0)
_DJI_MAX_SPEED = 15.0
_DJI_MIN_RTH_M = 20.0

#: Fixed zip entry time: the same plan gives byte-identical files (stable data versions).
_ZIP_TIME = (1980, 1, 1, 0, 0, 0)


def placemark_groups(xyz: np.ndarray) -> list[list[int]]:
    """Route rows (N, 3) LOCAL m -> placemarks as lists of row indices, in order. A row closer than
    `DJI_MIN_SPACING_M` (3D) to the current placemark's first row joins that placemark, so adjacent
    placemarks are always >= DJI_MIN_SPACING_M apart (DJI's 0.5-2000 m rule) and co-located views are one
    placemark with several actions (each photo then taken < 0.5 m from its planned position)."""
    groups: list[list[int]] = []
    anchor = None
    for k in range(len(xyz)):
        if anchor is not None and np.linalg.norm(xyz[k] - xyz[anchor]) < DJI_MIN_SPACING_M:
            groups[-1].append(k)
        else:
            groups.append([k])
            anchor = k
    return groups


def _placemark_runs(run: np.ndarray, group_of_row: np.ndarray) -> np.ndarray:
    """(N,) `common.distance_runs` numbering with the strips whose rows all fall on one placemark (a strip
    shorter than `DJI_MIN_SPACING_M`: no distance to trigger over) set to -1: their views are stops."""
    out = run.copy()
    for r in np.unique(run[run >= 0]):
        members = run == r
        if group_of_row[members].min() == group_of_row[members].max():
            out[members] = -1
    return out


def wpml_kmz(rows: pd.DataFrame, home, home_wgs, params: MissionParams, speed_m_s: float,
             photo_stop_s: float, created_ms: int = 0) -> tuple[bytes, int]:
    """DJI WPML `.kmz` (zip with wpmz/template.kml and wpmz/waylines.wpml) of one file's route rows.

    rows: the part's `common.georeferenced` rows with `run`; home: (3,) LOCAL take-off point, m;
    home_wgs: its (lat, lon, alt AMSL); photo_stop_s: hover per stop view, s (for the duration estimate).
    Placemarks follow `placemark_groups`, plus a last one above home at the last row's height: the
    mission ends there with finishAction autoLand (a land at home; goHome would climb to the RTH height
    first). Every placemark sets wpml:gimbalPitchAngle (gimbalPitchMode usePointSetting) and its heading.
    Stop views: an actionGroup on reachPoint, per view in sequence [rotateYaw to its heading when it is
    not the placemark's first view], gimbalRotate (absolute pitch), hover settle_s, takePhoto (file suffix
    `view<view_id>`); the aircraft stops at these points (toPointAndStopWithDiscontinuityCurvature).
    A distance-triggered strip: gimbalRotate on reaching its first placemark, then one actionGroup over
    the strip's placemarks with actionTrigger multipleDistance and takePhoto; the aircraft passes through
    the strip's inner placemarks (toPointAndPassWithContinuityCurvature). The spacing is
    `common.trigger_spacing` of the placemark path (not the rows': merged rows shorten it), so the
    camera takes exactly the strip's views; a strip on one placemark (`_placemark_runs`) is shot as stops.
    Returns (kmz bytes, number of images: takePhoto actions of stops + views of the strips).
    """
    speed = min(float(speed_m_s), _DJI_MAX_SPEED)
    xyz = rows[["x", "y", "z"]].to_numpy(np.float64)
    groups = placemark_groups(xyz)
    # waypointSpeed of a placemark = the speed of the leg leaving it (the next placemark's arriving leg)
    arriving = np.minimum(leg_speeds(rows, speed_m_s), _DJI_MAX_SPEED)
    leaving = [float(arriving[groups[n + 1][0]]) if n + 1 < len(groups) else speed for n in range(len(groups))]
    end_xyz = np.array([home[0], home[1], xyz[-1, 2]])
    above_home = np.linalg.norm(end_xyz - xyz[groups[-1][0]]) >= DJI_MIN_SPACING_M
    group_of_row = np.repeat(np.arange(len(groups)), [len(g) for g in groups])
    run = _placemark_runs(rows["run"].to_numpy(), group_of_row)
    pitch = pd.Series(rows["gimbal_pitch_deg"].to_numpy(np.float64)).ffill().bfill().fillna(0.0).to_numpy()
    path = np.vstack([home[None], xyz[[g[0] for g in groups]], end_xyz[None], home[None]])
    legs = np.linalg.norm(np.diff(path, axis=0), axis=1)
    distance = float(legs.sum())
    n_stops = int(((rows["view_id"].to_numpy() >= 0) & (run < 0)).sum())
    leg_speed = np.r_[speed, arriving[[g[0] for g in groups[1:]]], speed, speed]
    duration = float((legs / leg_speed[:len(legs)]).sum()) + photo_stop_s * n_stops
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
    recs = list(rows.itertuples(index=False))
    anchor = rows.iloc[[g[0] for g in groups]]  # the placemarks' positions: what the aircraft flies through
    last = recs[-1]
    for index, g in enumerate(groups):
        r = recs[g[0]]
        k0 = g[0]
        inner = (run[k0] >= 0 and k0 > 0 and run[k0 - 1] == run[k0] and g[-1] + 1 < len(recs)
                 and run[g[-1] + 1] == run[k0])
        for folder, height_tag in ((t_folder, "height"), (w_folder, "executeHeight")):
            pm = _placemark(folder, height_tag, folder is t_folder, index, r.lon, r.lat, r.rel_alt, leaving[index],
                            r.heading_deg, pitch[g[0]],
                            "toPointAndPassWithContinuityCurvature" if inner else
                            "toPointAndStopWithDiscontinuityCurvature")
            stops = [recs[k] for k in g if recs[k].view_id >= 0 and run[k] < 0]
            strip_start = [k for k in g if run[k] >= 0 and (k == 0 or run[k - 1] != run[k])]
            if stops:
                _stop_actions(pm, 3 * index, index, stops, params.settle_s)
            if strip_start:
                k0 = strip_start[0]
                k1 = run_end(run, k0)
                end = int(group_of_row[k1])
                flown = anchor.iloc[index:end + 1]
                spacing, _ = trigger_spacing(flown["lat"], flown["lon"], flown["alt_amsl"], k1 - k0 + 1)
                _strip_actions(pm, 3 * index + 1, index, end, float(recs[k0].gimbal_pitch_deg),
                               spacing, int(recs[k0].strip_id), params.settle_s)
    n_images = int((rows["view_id"].to_numpy() >= 0).sum())
    if above_home:
        h_lat, h_lon = home_wgs[0], home_wgs[1]
        for folder, height_tag in ((t_folder, "height"), (w_folder, "executeHeight")):
            _placemark(folder, height_tag, folder is t_folder, len(groups), h_lon, h_lat, last.rel_alt, speed,
                       last.heading_deg, pitch[-1], "toPointAndStopWithDiscontinuityCurvature")
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as zf:
        for name, root in (("wpmz/template.kml", template_root), ("wpmz/waylines.wpml", waylines_root)):
            info = zipfile.ZipInfo(name, date_time=_ZIP_TIME)
            info.compress_type = zipfile.ZIP_DEFLATED
            zf.writestr(info, _xml_bytes(root))
    return buf.getvalue(), n_images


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
    """wpml:missionConfig: safe fly-to, land at the end (at the last placemark, above home), go home on RC
    loss, Mavic 3E drone and payload."""
    cfg = _w(doc, "missionConfig")
    _w(cfg, "flyToWaylineMode", "safely")
    _w(cfg, "finishAction", "autoLand")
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


def _placemark(folder: ET.Element, height_tag: str, template: bool, index: int, lon: float, lat: float,
               rel_alt: float, speed: float, heading_deg: float, pitch_deg: float, turn_mode: str) -> ET.Element:
    """One Placemark: point, index, height, speed, heading, turn mode and (template.kml) gimbalPitchAngle."""
    pm = _sub(folder, "Placemark")
    point = _sub(pm, "Point")
    _sub(point, "coordinates").text = f"{lon:.9f},{lat:.9f}"
    _w(pm, "index", index)
    _w(pm, height_tag, _num(rel_alt))
    if template:
        _w(pm, "useGlobalHeight", 0)
        _w(pm, "useGlobalSpeed", 0)
        _w(pm, "useGlobalHeadingParam", 0)
        _w(pm, "useGlobalTurnParam", 0)
        _w(pm, "gimbalPitchAngle", _num(pitch_deg))
    _w(pm, "waypointSpeed", _num(speed))
    _heading_param(pm, heading_deg)
    turn = _w(pm, "waypointTurnParam")
    _w(turn, "waypointTurnMode", turn_mode)
    _w(turn, "waypointTurnDampingDist", 0)
    _w(pm, "useStraightLine", 1)
    return pm


def _heading_param(pm: ET.Element, heading_deg: float) -> None:
    """waypointHeadingParam: turn smoothly to the true heading (in [-180, 180]); follow the line if unknown."""
    hp = _w(pm, "waypointHeadingParam")
    known = math.isfinite(heading_deg)
    _w(hp, "waypointHeadingMode", "smoothTransition" if known else "followWayline")
    _w(hp, "waypointHeadingAngle", _num(wrap180(heading_deg)) if known else 0)
    _w(hp, "waypointPoiPoint", "0.000000,0.000000,0.000000")
    _w(hp, "waypointHeadingAngleEnable", int(known))
    _w(hp, "waypointHeadingPathMode", "followBadArc")
    _w(hp, "waypointHeadingPoiIndex", 0)


def _action_group(pm: ET.Element, group_id: int, start: int, end: int, trigger_type: str,
                  trigger_param: float | None = None) -> ET.Element:
    group = _w(pm, "actionGroup")
    _w(group, "actionGroupId", group_id)
    _w(group, "actionGroupStartIndex", start)
    _w(group, "actionGroupEndIndex", end)
    _w(group, "actionGroupMode", "sequence")
    trigger = _w(group, "actionTrigger")
    _w(trigger, "actionTriggerType", trigger_type)
    if trigger_param is not None:
        _w(trigger, "actionTriggerParam", _num(trigger_param))
    return group


_ACTION_TAG = f"{{{WPML_NS}}}action"


def _action(group: ET.Element, func: str, params: tuple) -> None:
    # actionId = the action's index among the group's actions (a scan of the children: no path query)
    n_actions = sum(1 for child in group if child.tag == _ACTION_TAG)
    action = _w(group, "action")
    _w(action, "actionId", n_actions)
    _w(action, "actionActuatorFunc", func)
    fp = _w(action, "actionActuatorFuncParam")
    for tag, value in params:
        _w(fp, tag, value)


def _gimbal_rotate(group: ET.Element, pitch_deg: float) -> None:
    _action(group, "gimbalRotate", (
        ("gimbalHeadingYawBase", "aircraft"), ("gimbalRotateMode", "absoluteAngle"),
        ("gimbalPitchRotateEnable", 1), ("gimbalPitchRotateAngle", _num(pitch_deg)),
        ("gimbalRollRotateEnable", 0), ("gimbalRollRotateAngle", 0), ("gimbalYawRotateEnable", 0),
        ("gimbalYawRotateAngle", 0), ("gimbalRotateTimeEnable", 0), ("gimbalRotateTime", 0),
        ("payloadPositionIndex", 0)))


def _take_photo(group: ET.Element, suffix: str) -> None:
    _action(group, "takePhoto", (("payloadPositionIndex", 0), ("fileSuffix", suffix), ("payloadLensIndex", "wide"),
                                 ("useGlobalPayloadLensIndex", 0)))


def _stop_actions(pm: ET.Element, group_id: int, index: int, views: list, settle_s: float) -> None:
    """actionGroup on reachPoint: per view [rotateYaw], gimbalRotate, hover settle_s, takePhoto, in sequence."""
    group = _action_group(pm, group_id, index, index, "reachPoint")
    for n, r in enumerate(views):
        if n and math.isfinite(r.heading_deg):
            _action(group, "rotateYaw", (("aircraftHeading", _num(wrap180(r.heading_deg))),
                                         ("aircraftPathMode", "counterClockwise" if
                                          wrap180(r.heading_deg - views[n - 1].heading_deg) < 0 else "clockwise")))
        _gimbal_rotate(group, float(r.gimbal_pitch_deg))
        if settle_s > 0:
            _action(group, "hover", (("hoverTime", _num(settle_s)),))
        _take_photo(group, f"view{int(r.view_id)}")


def _strip_actions(pm: ET.Element, group_id: int, start: int, end: int, pitch_deg: float, spacing_m: float,
                   strip_id: int, settle_s: float) -> None:
    """A distance-triggered strip from placemark start to end: gimbalRotate (+ hover settle_s) on reaching
    the start, then takePhoto every spacing_m (multipleDistance) over the strip."""
    aim = _action_group(pm, group_id, start, start, "reachPoint")
    _gimbal_rotate(aim, pitch_deg)
    if settle_s > 0:
        _action(aim, "hover", (("hoverTime", _num(settle_s)),))
    shoot = _action_group(pm, group_id + 1, start, end, "multipleDistance", spacing_m)
    _take_photo(shoot, f"strip{strip_id}")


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



def part_file(part: MissionPart) -> tuple[bytes, int]:
    """The part's DJI `.kmz` bytes and its number of images."""
    return wpml_kmz(part.rows, part.home, part.home_wgs, part.params, part.speed_m_s, part.photo_stop_s,
                    part.created_ms)


FORMAT = MissionFormat("kmz", "DJI Pilot 2 (WPML)", part_file)
