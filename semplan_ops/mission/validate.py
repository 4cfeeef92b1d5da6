"""Consumer-side checks of written mission files: what a vehicle or ground station does with them.

Each check takes the file as its consumer parsed it (pymavlink MAVWPLoader items, the `.plan` JSON, the
WPML XML documents, a trimesh mesh) and returns (problems, figures): a list of one-line problems (empty =
the file flies as planned) and the figures it measured. Used by the tests and by the mission asset check.
"""

from __future__ import annotations

import functools
import io
import json
import math
import tempfile
import zipfile
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pyproj
import shapely
from lxml import etree
from pymavlink import mavutil, mavwp

from semplan_ops.mission.common import GEOD, strip_photos
from semplan_ops.mission.wpml import DJI_MIN_SPACING_M

if TYPE_CHECKING:
    # only the type of check_buildings_mesh's argument: the mission checks do not import trimesh
    import trimesh

ML = mavutil.mavlink
_NAV_COMMANDS = {ML.MAV_CMD_NAV_WAYPOINT, ML.MAV_CMD_NAV_TAKEOFF, ML.MAV_CMD_NAV_LAND, ML.MAV_CMD_NAV_DELAY,
                 ML.MAV_CMD_NAV_LOITER_TIME, ML.MAV_CMD_NAV_RETURN_TO_LAUNCH}
_WPML = "{http://www.dji.com/wpmz/1.0.2}"
_KML = "{http://www.opengis.net/kml/2.2}"


def _local_xy(lat, lon, lat0: float, lon0: float) -> np.ndarray:
    """(N, 2) metres east/north of (lat0, lon0) on the WGS84 ellipsoid (azimuthal equidistant: true
    ground distances within mm over a site)."""
    x, y = _aeqd(float(lat0), float(lon0)).transform(np.asarray(lon, dtype=np.float64),
                                                     np.asarray(lat, dtype=np.float64))
    return np.column_stack([x, y])


@functools.lru_cache(maxsize=64)
def _aeqd(lat0: float, lon0: float) -> pyproj.Transformer:
    return pyproj.Transformer.from_crs("EPSG:4326", pyproj.CRS.from_proj4(
        f"+proj=aeqd +lat_0={lat0!r} +lon_0={lon0!r} +ellps=WGS84 +units=m"), always_xy=True)


def check_mission_files(files: dict[str, bytes], budget: int, settle_s: float, fence_margin_m: float | None,
                        n_views: int | None = None) -> tuple[list[str], dict]:
    """Every mission file of a `build.build_missions` result read by its consumer's parser (pymavlink
    MAVWPLoader from a file, json, zipfile + lxml: xml.etree's parser took 4x as long) and checked
    (`check_waypoint_items`, `check_plan_fence` when fence_margin_m is given, `check_wpml`). Problems are
    prefixed with the file name. The photos of every distance strip are counted from the written geometry
    (1 + floor(flown length / spacing)) and compared with the strip's views: a `.waypoints` strip has one
    waypoint per view; a `.kmz` strip is matched, in order, to the `.waypoints` strip of the same file stem
    that starts within `DJI_MIN_SPACING_M` of it (rows that close share a placemark). With n_views given,
    every format's total images must equal it. figures: n_images per format (waypoints, kmz), max_items,
    min_inside_fence_m, min_dji_spacing_m, n_strips_checked per format."""
    problems: list[str] = []
    images = {"waypoints": 0, "kmz": 0}
    checked = {"waypoints": 0, "kmz": 0}
    max_items, inside, spacing = 0, [], []
    wp_strips: dict[str, list[dict]] = {}
    kmz_strips: dict[str, list[dict]] = {}
    with tempfile.TemporaryDirectory(prefix="semplan-check-") as tmp:
        for name, data in sorted(files.items()):
            stem = name.rsplit(".", 1)[0]
            if name.endswith(".waypoints"):
                path = Path(tmp) / name
                path.write_bytes(data)
                loader = mavwp.MAVWPLoader()
                loader.load(str(path))
                found, fig = check_waypoint_items(loader.wpoints, budget, settle_s)
                images["waypoints"] += fig["n_images"]
                checked["waypoints"] += len(fig["strips"])
                wp_strips[stem] = fig["strips"]
                max_items = max(max_items, fig["n_items"])
            elif name.endswith(".plan") and fence_margin_m is not None:
                found, fig = check_plan_fence(json.loads(data), fence_margin_m)
                inside.append(fig["min_inside_m"])
            elif name.endswith(".kmz"):
                with zipfile.ZipFile(io.BytesIO(data)) as zf:
                    found, fig = check_wpml(etree.fromstring(zf.read("wpmz/template.kml")),
                                            etree.fromstring(zf.read("wpmz/waylines.wpml")))
                images["kmz"] += fig["n_images"]
                kmz_strips[stem] = fig["strips"]
                if fig["min_spacing_m"] is not None:
                    spacing.append(fig["min_spacing_m"])
            else:
                continue
            problems += [f"{name}: {p}" for p in found]
    for stem, strips in sorted(kmz_strips.items()):
        if stem not in wp_strips:
            continue
        found, n = _match_dji_strips(strips, wp_strips[stem])
        checked["kmz"] += n
        problems += [f"{stem}.kmz: {p}" for p in found]
    if n_views is not None:
        problems += [f"{fmt} files take {n} images for {n_views} photo views"
                     for fmt, n in images.items() if n != n_views]
    return problems, {"n_images": images, "max_items": max_items,
                      "min_inside_fence_m": min((v for v in inside if v is not None), default=None),
                      "min_dji_spacing_m": min(spacing, default=None), "n_strips_checked": checked}


def _match_dji_strips(kmz: list[dict], waypoints: list[dict]) -> tuple[list[str], int]:
    """Problems of the DJI strips kmz (check_wpml "strips") against the MAVLink strips of the same part
    (check_waypoint_items "strips", in flight order): each DJI strip must start within DJI_MIN_SPACING_M
    (+ 1 cm rounding) of a later MAVLink strip's first waypoint and take as many photos as it has views.
    A MAVLink strip with no DJI strip was collapsed onto one placemark (its views are DJI stops, counted
    in the file's total). Returns (problems, number of DJI strips matched)."""
    problems, j, n = [], 0, 0
    for k, s in enumerate(kmz):
        while j < len(waypoints) and _gap_m(s["start"], waypoints[j]["start"]) > DJI_MIN_SPACING_M + 0.01:
            j += 1
        if j == len(waypoints):
            problems.append(f"distance strip {k} (placemark {s['placemarks'][0]}) matches no distance strip of the "
                            ".waypoints file")
            break
        views = waypoints[j]["views"]
        n += 1
        if s["photos"] != views:
            problems.append(f"distance strip on placemarks {s['placemarks'][0]}-{s['placemarks'][1]} takes "
                            f"{s['photos']} photos (flown {s['length_m']:.3f} m / spacing {s['spacing_m']:.6f} m) "
                            f"for {views} views")
        j += 1
    return problems, n


def _gap_m(a, b) -> float:
    """3D distance (m) between two (lat, lon, height above home) points."""
    _, _, h = GEOD.inv(a[1], a[0], b[1], b[0])
    return float(math.hypot(h, a[2] - b[2]))


def check_waypoint_items(items, budget: int, settle_s: float) -> tuple[list[str], dict]:
    """MAVLink mission items (objects with seq, command, param1..4, x, y, z; item 0 = home) against the
    vehicle's item budget and the photo timing rules: every IMAGE_START_CAPTURE follows a gimbal command
    and a navigation item that holds >= settle_s (waypoint hold or NAV_DELAY) with no movement in between,
    and the next navigation item after it is a NAV_DELAY (the vehicle is still at rest when the shutter
    fires); DO_SET_CAM_TRIGG_DIST strips are opened and closed; the mission ends with NAV_LAND at home.
    Every strip takes 1 + floor(flown length / spacing) photos (`common.strip_photos`), one per waypoint
    (view) from its first to its last. figures: n_items, n_images (captures + strip photos), strips: per
    strip {start: (lat, lon, height), views, photos, length_m, spacing_m}."""
    problems = []
    if len(items) > budget:
        problems.append(f"{len(items)} mission items exceed the vehicle's budget of {budget}")
    cmds = [w.command for w in items]
    n_images = 0
    last_nav = None
    for i, w in enumerate(items):
        if w.command in _NAV_COMMANDS:
            last_nav = w
        if w.command != ML.MAV_CMD_IMAGE_START_CAPTURE:
            continue
        n_images += 1
        prev_gimbal = max((j for j in range(i) if cmds[j] == ML.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW), default=-1)
        prev_nav = max((j for j in range(i) if cmds[j] in _NAV_COMMANDS), default=-1)
        if not 0 <= prev_gimbal < prev_nav:
            problems.append(f"item {i}: capture without a gimbal command before its waypoint")
        elif last_nav is None or last_nav.param1 < settle_s - 1e-6:
            problems.append(f"item {i}: capture after a hold of {getattr(last_nav, 'param1', 0):.2f} s "
                            f"< settle {settle_s} s")
        nxt = next((j for j in range(i + 1, len(items)) if cmds[j] in _NAV_COMMANDS), None)
        if nxt is None or cmds[nxt] != ML.MAV_CMD_NAV_DELAY or items[nxt].param1 <= 0:
            problems.append(f"item {i}: the next navigation item after the capture moves the vehicle "
                            "(no NAV_DELAY at rest)")
    # distance-triggered strips: length flown between trigger on and off
    lat0, lon0 = items[0].x, items[0].y
    on = None
    strips = []
    for i, w in enumerate(items):
        if w.command != ML.MAV_CMD_DO_SET_CAM_TRIGG_DIST:
            continue
        if w.param1 > 0:
            if on is not None:
                problems.append(f"item {i}: distance trigger opened twice")
            on = (i, w.param1, w.param3)
            continue
        if on is None:
            problems.append(f"item {i}: distance trigger closed without being opened")
            continue
        start, spacing, at_once = on
        nav = [items[j] for j in range(start, i) if cmds[j] == ML.MAV_CMD_NAV_WAYPOINT]
        prev = max(j for j in range(start) if cmds[j] == ML.MAV_CMD_NAV_WAYPOINT)
        pts = [items[prev]] + nav
        xy = _local_xy([p.x for p in pts], [p.y for p in pts], lat0, lon0)
        xyz = np.column_stack([xy, [p.z for p in pts]])
        length = float(np.linalg.norm(np.diff(xyz, axis=0), axis=1).sum())
        photos = strip_photos(length, spacing, at_once >= 1)
        n_images += photos
        strips.append({"start": (pts[0].x, pts[0].y, pts[0].z), "views": len(pts), "photos": photos,
                       "length_m": length, "spacing_m": float(spacing)})
        if photos != len(pts):
            problems.append(f"item {start}: the distance strip takes {photos} photos (flown {length:.3f} m / "
                            f"spacing {spacing:.6f} m) for its {len(pts)} waypoints")
        on = None
    if on is not None:
        problems.append(f"item {on[0]}: distance trigger never closed")
    end = items[-1]
    if end.command != ML.MAV_CMD_NAV_LAND:
        problems.append(f"the mission ends with command {end.command}, not NAV_LAND")
    elif np.hypot(*_local_xy([end.x], [end.y], items[0].x, items[0].y)[0]) > 0.5:
        problems.append("the final NAV_LAND is not at home")
    if ML.MAV_CMD_NAV_RETURN_TO_LAUNCH in cmds:
        problems.append("the mission uses RTL (climbs to RTL_ALT) instead of landing at home")
    return problems, {"n_items": len(items), "n_images": n_images, "strips": strips}


def check_plan_fence(plan: dict, margin_m: float) -> tuple[list[str], dict]:
    """Every navigation item with a position (waypoints, take-off, land; regions of interest are looked at,
    not flown to) and the planned home of a QGC `.plan` lie inside one of its inclusion fences by at least
    margin_m. figures: min_inside_m."""
    fences = [f["polygon"] for f in plan["geoFence"]["polygons"] if f["inclusion"]]
    home = plan["mission"]["plannedHomePosition"]
    pts = [(home[0], home[1])] + [(it["params"][4], it["params"][5]) for it in plan["mission"]["items"]
                                  if it["frame"] in (ML.MAV_FRAME_GLOBAL, ML.MAV_FRAME_GLOBAL_RELATIVE_ALT)
                                  and it["command"] in _NAV_COMMANDS and it["params"][4] is not None]
    if not fences:
        return ["the plan has no inclusion fence"], {"min_inside_m": None}
    lat = np.array([p[0] for p in pts])
    lon = np.array([p[1] for p in pts])
    best = np.full(len(pts), -np.inf)
    for ring in fences:
        poly = shapely.Polygon(_local_xy([q[0] for q in ring], [q[1] for q in ring], home[0], home[1]))
        xy = _local_xy(lat, lon, home[0], home[1])
        d = shapely.distance(poly.exterior, shapely.points(xy))
        best = np.maximum(best, np.where(shapely.contains_xy(poly, xy[:, 0], xy[:, 1]), d, -d))
    problems = [f"point {k} ({lat[k]:.7f}, {lon[k]:.7f}) is {best[k]:.2f} m inside the fence, < margin {margin_m} m"
                for k in np.flatnonzero(best < margin_m)]
    return problems, {"min_inside_m": float(best.min())}


def check_wpml(template, waylines) -> tuple[list[str], dict]:
    """DJI WPML documents (the roots of template.kml and waylines.wpml, lxml or xml.etree elements: only
    their common find API is used): adjacent placemarks >= 0.5 m apart (3D), every template placemark
    sets gimbalPitchAngle when gimbalPitchMode is usePointSetting, the mission lands (finishAction
    autoLand) above home. figures: n_placemarks, min_spacing_m, n_images (takePhoto on reachPoint + 1 +
    floor(length / spacing) per multipleDistance, length along the group's placemarks), strips: per
    multipleDistance group {start: (lat, lon, height), placemarks: (first, last), photos, length_m,
    spacing_m}."""
    problems = []
    folder = template.find(f"{_KML}Document/{_KML}Folder")
    mode = folder.find(f"{_WPML}gimbalPitchMode").text
    pms = folder.findall(f"{_KML}Placemark")
    coords = np.array([[float(v) for v in pm.find(f"{_KML}Point/{_KML}coordinates").text.split(",")[:2]]
                       for pm in pms])
    height = np.array([float(pm.find(f"{_WPML}height").text) for pm in pms])
    xy = _local_xy(coords[:, 1], coords[:, 0], coords[0, 1], coords[0, 0])
    xyz = np.column_stack([xy, height])
    gaps = np.linalg.norm(np.diff(xyz, axis=0), axis=1)
    for k in np.flatnonzero(gaps < 0.5):
        problems.append(f"placemarks {k} and {k + 1} are {gaps[k]:.3f} m apart (< 0.5 m)")
    if mode == "usePointSetting":
        for k, pm in enumerate(pms):
            if pm.find(f"{_WPML}gimbalPitchAngle") is None:
                problems.append(f"placemark {k} sets no gimbalPitchAngle (gimbalPitchMode usePointSetting)")
    finish = template.find(f"{_KML}Document/{_WPML}missionConfig/{_WPML}finishAction").text
    if finish != "autoLand":
        problems.append(f"finishAction {finish}: the mission does not land where it ends")
    n_images = 0
    w_pms = waylines.find(f"{_KML}Document/{_KML}Folder").findall(f"{_KML}Placemark")
    if len(w_pms) != len(pms):
        problems.append(f"waylines.wpml has {len(w_pms)} placemarks, template.kml {len(pms)}")
    cum = np.r_[0.0, np.cumsum(gaps)]
    strips = []
    for pm in w_pms:
        for group in pm.findall(f"{_WPML}actionGroup"):
            kind = group.find(f"{_WPML}actionTrigger/{_WPML}actionTriggerType").text
            photos = sum(a.find(f"{_WPML}actionActuatorFunc").text == "takePhoto"
                         for a in group.findall(f"{_WPML}action"))
            if kind == "reachPoint":
                n_images += photos
            elif kind == "multipleDistance" and photos:
                spacing = float(group.find(f"{_WPML}actionTrigger/{_WPML}actionTriggerParam").text)
                a = int(group.find(f"{_WPML}actionGroupStartIndex").text)
                b = int(group.find(f"{_WPML}actionGroupEndIndex").text)
                length = float(cum[b] - cum[a])
                photos = strip_photos(length, spacing)
                n_images += photos
                strips.append({"start": (coords[a, 1], coords[a, 0], height[a]), "placemarks": (a, b),
                               "photos": photos, "length_m": length, "spacing_m": spacing})
    return problems, {"n_placemarks": len(pms), "min_spacing_m": float(gaps.min()) if len(gaps) else None,
                      "n_images": n_images, "strips": strips}


def check_buildings_mesh(mesh: trimesh.Trimesh, building_id: np.ndarray) -> tuple[list[str], dict]:
    """A loaded buildings.ply (trimesh, process=False) with its per-face building_id (F,): every building
    id is one watertight body (split() on its faces gives exactly one piece, watertight).
    figures: n_buildings, n_watertight."""
    problems = []
    ids = np.unique(building_id)
    n_ok = 0
    for b in ids:
        sub = mesh.submesh([np.flatnonzero(building_id == b)], append=True)
        bodies = sub.split(only_watertight=False)
        if len(bodies) != 1 or not sub.is_watertight:
            problems.append(f"building {int(b)}: {len(bodies)} connected bodies, watertight {bool(sub.is_watertight)}")
        else:
            n_ok += 1
    return problems, {"n_buildings": int(len(ids)), "n_watertight": n_ok}
