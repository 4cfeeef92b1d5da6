"""DJI WPML `.kmz` (`<stem>.kmz`: wpmz/template.kml and wpmz/waylines.wpml) for DJI Pilot 2."""

from __future__ import annotations

import io
import math
import zipfile
from xml.sax.saxutils import escape

import numpy as np
import pandas as pd

from semplan_ops.core.errors import InfeasiblePlanError
from semplan_ops.core.params import MissionParams
from semplan_ops.mission.common import MissionFormat, MissionPart, leg_speeds, run_end, trigger_spacing, wrap180

WPML_NS = "http://www.dji.com/wpmz/1.0.2"
KML_NS = "http://www.opengis.net/kml/2.2"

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
    _v(t_folder, "templateType", "waypoint")
    _v(t_folder, "templateId", 0)
    sys_param = _w(t_folder, "waylineCoordinateSysParam")
    _v(sys_param, "coordinateMode", "WGS84")
    _v(sys_param, "heightMode", "relativeToStartPoint")
    _v(t_folder, "autoFlightSpeed", _num(speed))
    _v(t_folder, "globalHeight", _num(rows["rel_alt"].iloc[0]))
    _v(t_folder, "caliFlightEnable", 0)
    _v(t_folder, "gimbalPitchMode", "usePointSetting")
    g_heading = _w(t_folder, "globalWaypointHeadingParam")
    _v(g_heading, "waypointHeadingMode", "followWayline")
    _v(g_heading, "waypointHeadingAngle", 0)
    _v(g_heading, "waypointPoiPoint", "0.000000,0.000000,0.000000")
    _v(g_heading, "waypointHeadingPoiIndex", 0)
    _v(t_folder, "globalWaypointTurnMode", "toPointAndStopWithDiscontinuityCurvature")
    _v(t_folder, "globalUseStraightLine", 1)
    w_folder = _sub(waylines, "Folder")
    _v(w_folder, "templateId", 0)
    _v(w_folder, "executeHeightMode", "relativeToStartPoint")
    _v(w_folder, "waylineId", 0)
    _v(w_folder, "distance", _num(distance))
    _v(w_folder, "duration", _num(duration))
    _v(w_folder, "autoFlightSpeed", _num(speed))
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


def _kml_document(created_ms: int | None) -> tuple[_Element, _Element]:
    """(kml root, its Document); template.kml (created_ms given) carries author and times."""
    root = _Element("kml")
    doc = _sub(root, "Document")
    if created_ms is not None:
        _v(doc, "author", "semplan")
        _v(doc, "createTime", int(created_ms))
        _v(doc, "updateTime", int(created_ms))
    return root, doc


def _mission_config(doc: _Element, rows: pd.DataFrame, params: MissionParams, speed: float) -> None:
    """wpml:missionConfig: safe fly-to, land at the end (at the last placemark, above home), go home on RC
    loss, Mavic 3E drone and payload."""
    cfg = _w(doc, "missionConfig")
    _v(cfg, "flyToWaylineMode", "safely")
    _v(cfg, "finishAction", "autoLand")
    _v(cfg, "exitOnRCLost", "executeLostAction")
    _v(cfg, "executeRCLostAction", "goBack")
    _v(cfg, "takeOffSecurityHeight", _num(np.clip(rows["rel_alt"].iloc[0], *_DJI_TAKEOFF_HEIGHT)))
    _v(cfg, "globalTransitionalSpeed", _num(speed))
    # Return-to-home climbs to at least the highest waypoint of the file, so it clears what the route clears.
    _v(cfg, "globalRTHHeight", _num(max(_DJI_MIN_RTH_M, math.ceil(float(rows["rel_alt"].max())))))
    drone = _w(cfg, "droneInfo")
    _v(drone, "droneEnumValue", params.drone_enum)
    _v(drone, "droneSubEnumValue", params.drone_sub_enum)
    payload = _w(cfg, "payloadInfo")
    _v(payload, "payloadEnumValue", params.payload_enum)
    _v(payload, "payloadPositionIndex", 0)


def _placemark(folder: _Element, height_tag: str, template: bool, index: int, lon: float, lat: float,
               rel_alt: float, speed: float, heading_deg: float, pitch_deg: float, turn_mode: str) -> _Element:
    """One Placemark: point, index, height, speed, heading, turn mode and (template.kml) gimbalPitchAngle."""
    pm = _sub(folder, "Placemark")
    point = _sub(pm, "Point")
    _leaf(point, "coordinates", f"{lon:.9f},{lat:.9f}")
    _v(pm, "index", index)
    _v(pm, height_tag, _num(rel_alt))
    if template:
        _v(pm, "useGlobalHeight", 0)
        _v(pm, "useGlobalSpeed", 0)
        _v(pm, "useGlobalHeadingParam", 0)
        _v(pm, "useGlobalTurnParam", 0)
        _v(pm, "gimbalPitchAngle", _num(pitch_deg))
    _v(pm, "waypointSpeed", _num(speed))
    _heading_param(pm, heading_deg)
    turn = _w(pm, "waypointTurnParam")
    _v(turn, "waypointTurnMode", turn_mode)
    _v(turn, "waypointTurnDampingDist", 0)
    _v(pm, "useStraightLine", 1)
    return pm


def _heading_param(pm: _Element, heading_deg: float) -> None:
    """waypointHeadingParam: turn smoothly to the true heading (in [-180, 180]); follow the line if unknown."""
    hp = _w(pm, "waypointHeadingParam")
    known = math.isfinite(heading_deg)
    _v(hp, "waypointHeadingMode", "smoothTransition" if known else "followWayline")
    _v(hp, "waypointHeadingAngle", _num(wrap180(heading_deg)) if known else 0)
    _v(hp, "waypointPoiPoint", "0.000000,0.000000,0.000000")
    _v(hp, "waypointHeadingAngleEnable", int(known))
    _v(hp, "waypointHeadingPathMode", "followBadArc")
    _v(hp, "waypointHeadingPoiIndex", 0)


def _action_group(pm: _Element, group_id: int, start: int, end: int, trigger_type: str,
                  trigger_param: float | None = None) -> _Element:
    group = _w(pm, "actionGroup")
    _v(group, "actionGroupId", group_id)
    _v(group, "actionGroupStartIndex", start)
    _v(group, "actionGroupEndIndex", end)
    _v(group, "actionGroupMode", "sequence")
    trigger = _w(group, "actionTrigger")
    _v(trigger, "actionTriggerType", trigger_type)
    if trigger_param is not None:
        _v(trigger, "actionTriggerParam", _num(trigger_param))
    return group


_ACTION_TAG = "wpml:action"


def _action(group: _Element, func: str, params: tuple) -> None:
    # actionId = the action's index among the group's actions (a scan of the children: no path query)
    n_actions = sum(1 for child in group.children if isinstance(child, _Element) and child.tag == _ACTION_TAG)
    action = _w(group, "action")
    _v(action, "actionId", n_actions)
    _v(action, "actionActuatorFunc", func)
    fp = _w(action, "actionActuatorFuncParam")
    for tag, value in params:
        _v(fp, tag, value)


def _gimbal_rotate(group: _Element, pitch_deg: float) -> None:
    _action(group, "gimbalRotate", (
        ("gimbalHeadingYawBase", "aircraft"), ("gimbalRotateMode", "absoluteAngle"),
        ("gimbalPitchRotateEnable", 1), ("gimbalPitchRotateAngle", _num(pitch_deg)),
        ("gimbalRollRotateEnable", 0), ("gimbalRollRotateAngle", 0), ("gimbalYawRotateEnable", 0),
        ("gimbalYawRotateAngle", 0), ("gimbalRotateTimeEnable", 0), ("gimbalRotateTime", 0),
        ("payloadPositionIndex", 0)))


def _take_photo(group: _Element, suffix: str) -> None:
    _action(group, "takePhoto", (("payloadPositionIndex", 0), ("fileSuffix", suffix), ("payloadLensIndex", "wide"),
                                 ("useGlobalPayloadLensIndex", 0)))


def _stop_actions(pm: _Element, group_id: int, index: int, views: list, settle_s: float) -> None:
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


def _strip_actions(pm: _Element, group_id: int, start: int, end: int, pitch_deg: float, spacing_m: float,
                   strip_id: int, settle_s: float) -> None:
    """A distance-triggered strip from placemark start to end: gimbalRotate (+ hover settle_s) on reaching
    the start, then takePhoto every spacing_m (multipleDistance) over the strip."""
    aim = _action_group(pm, group_id, start, start, "reachPoint")
    _gimbal_rotate(aim, pitch_deg)
    if settle_s > 0:
        _action(aim, "hover", (("hoverTime", _num(settle_s)),))
    shoot = _action_group(pm, group_id + 1, start, end, "multipleDistance", spacing_m)
    _take_photo(shoot, f"strip{strip_id}")


class _Element:
    """A write-only XML element: its tag as written (KML tags bare, the default namespace; WPML tags
    "wpml:<name>") and its children in order, each an `_Element` or a leaf already written as
    "<tag>text</tag>". The documents are only written, never read back: building them as ElementTree
    elements and serialising with ElementTree's pure-Python writer took most of the DJI writer's time."""

    __slots__ = ("tag", "children")

    def __init__(self, tag: str):
        self.tag = tag
        self.children: list[_Element | str] = []


def _sub(parent: _Element, tag: str) -> _Element:
    """A KML <tag> child element."""
    el = _Element(tag)
    parent.children.append(el)
    return el


def _w(parent: _Element, tag: str) -> _Element:
    """A wpml:<tag> child element."""
    return _sub(parent, f"wpml:{tag}")


def _leaf(parent: _Element, tag: str, text) -> None:
    """A <tag>text</tag> child (text: str(text), XML-escaped)."""
    text = str(text)
    # the texts are numbers and names: the test is cheaper than escaping every one
    if "&" in text or "<" in text or ">" in text:
        text = escape(text)
    parent.children.append(f"<{tag}>{text}</{tag}>")


def _v(parent: _Element, tag: str, text) -> None:
    """A wpml:<tag> child with text."""
    _leaf(parent, f"wpml:{tag}", text)


def _num(v) -> str:
    """Decimal text with 1e-6 resolution and no exponent; a non-finite value is an error, never a 0."""
    v = float(v)
    if not math.isfinite(v):
        raise InfeasiblePlanError(f"non-finite value {v} for a DJI WPML number (height, speed or angle)")
    return f"{v:.6f}".rstrip("0").rstrip(".")


def _xml_bytes(root: _Element) -> bytes:
    """The kml root as a UTF-8 XML document: declaration, the root with the KML (default) and wpml
    namespaces, every element on its own line indented two spaces a level, no final newline (the layout
    ElementTree's indent and tostring gave, so the files keep their bytes)."""
    lines = ['<?xml version="1.0" encoding="UTF-8"?>', f'<{root.tag} xmlns="{KML_NS}" xmlns:wpml="{WPML_NS}">']
    _write_children(root, 1, lines)
    lines.append(f"</{root.tag}>")
    return "\n".join(lines).encode()


def _write_children(el: _Element, depth: int, lines: list[str]) -> None:
    """Append the children of el and their descendants, one line each indented from depth, to lines."""
    pad = "  " * depth
    for child in el.children:
        if isinstance(child, str):
            lines.append(pad + child)
        elif not child.children:
            lines.append(f"{pad}<{child.tag} />")
        else:
            lines.append(f"{pad}<{child.tag}>")
            _write_children(child, depth + 1, lines)
            lines.append(f"{pad}</{child.tag}>")


def part_file(part: MissionPart) -> tuple[bytes, int]:
    """The part's DJI `.kmz` bytes and its number of images."""
    return wpml_kmz(part.rows, part.home, part.home_wgs, part.params, part.speed_m_s, part.photo_stop_s,
                    part.created_ms)


FORMAT = MissionFormat("kmz", "DJI Pilot 2 (WPML)", part_file)
