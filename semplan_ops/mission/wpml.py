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
from semplan_ops.mission.common import MissionFormat, MissionPart, wrap180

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
    _w(hp, "waypointHeadingAngle", _num(wrap180(heading_deg)) if known else 0)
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



def part_file(part: MissionPart) -> tuple[bytes, int]:
    """The part's DJI `.kmz` bytes and its number of takePhoto actions."""
    return wpml_kmz(part.rows, part.home, part.params, part.speed_m_s, part.photo_stop_s, part.created_ms)


FORMAT = MissionFormat("kmz", "DJI Pilot 2 (WPML)", part_file)
