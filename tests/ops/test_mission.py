"""Mission export read as its consumers read it: file sets per sortie and part (split by items), command
sequence and photo timing, ROI heading, land at home, QGC plan fence, DJI WPML spacing, distance strips."""

from __future__ import annotations

import io
import json
import math
import xml.etree.ElementTree as ET
import zipfile

import numpy as np
import pandas as pd
import pytest
import shapely
from pymavlink import mavutil, mavwp

from semplan_ops.core.geodesy import LocalGeoref
from semplan_ops.mission.build import build_missions
from semplan_ops.mission.validate import check_mission_files, check_plan_fence, check_waypoint_items, check_wpml
from semplan_ops.mission.wpml import KML_NS, WPML_NS
from semplan_ops.core.params import CameraParams, MissionParams, SiteParams
from semplan_ops.core.errors import InfeasiblePlanError, ParameterError

ML = mavutil.mavlink
NS = {"kml": KML_NS, "wpml": WPML_NS}
HOME = np.array([0.0, 0.0, 1.5])
ORIGIN_3067 = np.array([385000.0, 6672000.0, 20.0])  # ETRS-TM35FIN, Helsinki


def _route(sorties=(1,), with_home_rows=True) -> pd.DataFrame:
    """Hand-made route.parquet table: per sortie a climb above home, 3 photos, a detour, a photo, home."""
    rows = []
    for s in sorties:
        off = 10.0 * (s - 1)
        seq = [(-1, 0, 0, 31.5, -90, 0), (3 + 10 * s, 10 + off, 5, 31.5, -90, 0),
               (4 + 10 * s, 20 + off, 5, 33.5, -45, 90), (5 + 10 * s, 30 + off, 25, 21.5, 0, 181),
               (-1, 40 + off, 40, 45.5, 50, 270), (7 + 10 * s, 50 + off, 40, 41.5, 50, 270)]
        if with_home_rows:
            seq.append((-1, HOME[0], HOME[1], HOME[2], 50, 270))
        for v, x, y, z, p, yaw in seq:
            rows.append((v, x, y, z, p, yaw, s))
    df = pd.DataFrame(rows, columns=["view_id", "x", "y", "z", "pitch_deg", "yaw_deg", "sortie"])
    df.insert(0, "order", np.arange(len(df), dtype=np.int64))
    df["leg_energy_j"] = 100.0
    return df


def _georef_crs():
    return LocalGeoref.from_site(SiteParams(crs="EPSG:3067"), ORIGIN_3067)


def _georef_enu():
    return LocalGeoref.from_site(SiteParams(origin_lat=60.17, origin_lon=24.94, origin_alt=12.0),
                                 np.array([7750.0, 4750.0, 30.0]))


def _build(route=None, georef=None, params=MissionParams()):
    route = _route() if route is None else route
    return build_missions(route, HOME, georef or _georef_crs(), params, CameraParams(), 5.0)


def _load_wpl(text: bytes, tmp_path, name="m.waypoints") -> mavwp.MAVWPLoader:
    path = tmp_path / name
    path.write_bytes(text)
    loader = mavwp.MAVWPLoader()
    loader.load(str(path))
    return loader


def _flown(route):
    """Route rows that are written (the rows at home are the return leg)."""
    keep = np.linalg.norm(route[["x", "y", "z"]].to_numpy() - HOME, axis=1) >= 0.5
    return route[keep].reset_index(drop=True)


def _kmz_docs(data: bytes) -> dict[str, ET.Element]:
    with zipfile.ZipFile(io.BytesIO(data)) as zf:
        return {name: ET.fromstring(zf.read(name)) for name in zf.namelist()}


def _check_all(files, report, params, tmp_path):
    """Every file through its consumer-side check; returns the images counted per format."""
    images = {"waypoints": 0, "plan": 0, "kmz": 0}
    for name, data in files.items():
        if name.endswith(".waypoints"):
            items = _load_wpl(data, tmp_path, name).wpoints
            problems, fig = check_waypoint_items(items, report["item_budget"], params.settle_s)
            images["waypoints"] += fig["n_images"]
        elif name.endswith(".plan"):
            plan = json.loads(data)
            problems, fig = check_plan_fence(plan, params.fence_margin_m)
            images["plan"] += sum(it["command"] == ML.MAV_CMD_IMAGE_START_CAPTURE for it in plan["mission"]["items"])
        elif name.endswith(".kmz"):
            docs = _kmz_docs(data)
            problems, fig = check_wpml(docs["wpmz/template.kml"], docs["wpmz/waylines.wpml"])
            images["kmz"] += fig["n_images"]
        else:
            continue
        assert problems == [], (name, problems)
    return images


def test_one_sortie_file_set_and_report(tmp_path):
    files, report = _build()
    assert sorted(files) == ["mission.kmz", "mission.plan", "mission.waypoints", "route.geojson"]
    assert report["n_views"] == 4 and report["n_transit"] == 2 and report["n_home_rows_dropped"] == 1
    assert report["n_capture_items"] == {"waypoints": 4, "plan": 4, "kmz": 4}
    assert report["n_pitch_clamped"] == 1  # the +50 deg view, camera limit +35
    assert report["split_sorties"] == [] and report["parts_per_sortie"] == {1: 1}
    assert report["files"] == sorted(files) and report["item_budget"] == 700
    images = _check_all(files, report, MissionParams(), tmp_path)
    assert images["waypoints"] == images["kmz"] == images["plan"] == 4


def test_two_sorties_give_numbered_file_sets(tmp_path):
    files, report = _build(_route(sorties=(1, 2)))
    assert sorted(files) == sorted([f"mission_s{k}.{ext}" for k in (1, 2) for ext in ("kmz", "plan", "waypoints")]
                                   + ["route.geojson"])
    assert report["n_capture_items"]["waypoints"] == 8
    _check_all(files, report, MissionParams(), tmp_path)


def _long_route(n_views=30, seed=0) -> pd.DataFrame:
    """One sortie: climb, n_views photos on a lawnmower over 60 x 40 m with a detour every 7th, home."""
    rng = np.random.default_rng(seed)
    rows = [(-1, 0.0, 0.0, 31.5, -90.0, 0.0)]
    for k in range(n_views):
        x, y = 5.0 + (k % 10) * 6.0, 5.0 + (k // 10) * 12.0
        if k % 7 == 6:
            rows.append((-1, x - 3.0, y, 40.0, -60.0, 90.0))
        rows.append((100 + k, x, y, 25.0 + rng.uniform(0, 5), float(rng.uniform(-90, 0)), float(rng.uniform(0, 360))))
    rows.append((-1, HOME[0], HOME[1], HOME[2], -90.0, 0.0))
    df = pd.DataFrame(rows, columns=["view_id", "x", "y", "z", "pitch_deg", "yaw_deg"])
    df.insert(0, "order", np.arange(len(df), dtype=np.int64))
    df["sortie"] = 1
    df["leg_energy_j"] = 10.0
    return df


@pytest.mark.parametrize("budget", [24, 41, 90])
def test_long_sortie_is_split_by_items_never_truncated(tmp_path, budget):
    route = _long_route()
    georef = _georef_crs()
    params = MissionParams(max_mission_items=budget)
    files, report = _build(route, georef, params=params)
    flown = _flown(route)
    n_parts = report["parts_per_sortie"][1]
    assert n_parts > 1 and report["split_sorties"] == [1]
    stems = [f"mission_part{p}" for p in range(1, n_parts + 1)]
    assert sorted(files) == sorted([f"{s}.{e}" for s in stems for e in ("kmz", "plan", "waypoints")] + ["route.geojson"])
    h_alt = georef.to_wgs84(HOME[None])[2][0]
    z_transit = flown["z"].max() - HOME[2]
    local = []
    for p, stem in enumerate(stems):
        items = _load_wpl(files[f"{stem}.waypoints"], tmp_path, f"{stem}.waypoints").wpoints
        assert len(items) <= budget == report["item_budget"]
        assert items[1].command == ML.MAV_CMD_NAV_TAKEOFF and items[-1].command == ML.MAV_CMD_NAV_LAND
        nav = [w for w in items[1:] if w.command == ML.MAV_CMD_NAV_WAYPOINT]
        # legs to and from a cut fly at the sortie's highest route height
        if p > 0:
            assert nav[0].z == pytest.approx(z_transit, abs=1e-6) and items[1].z == pytest.approx(z_transit, abs=1e-6)
            nav = nav[1:]
        if p < len(stems) - 1:
            assert nav[-1].z == pytest.approx(z_transit, abs=1e-6)
            nav = nav[:-1]
        local += [georef.from_wgs84([w.x], [w.y], [w.z + h_alt])[0] for w in nav]
    # every route row is in exactly one part, in order
    assert np.abs(np.array(local) - flown[["x", "y", "z"]].to_numpy()).max() < 0.01
    images = _check_all(files, report, params, tmp_path)
    assert images == {"waypoints": 30, "plan": 30, "kmz": 30} == report["n_capture_items"]


def test_item_budget_defaults_and_errors():
    assert _build(params=MissionParams(autopilot="px4"))[1]["item_budget"] == 500
    plan = json.loads(_build(params=MissionParams(autopilot="px4"))[0]["mission.plan"])
    assert plan["mission"]["firmwareType"] == ML.MAV_AUTOPILOT_PX4
    with pytest.raises(ParameterError, match=r"max_mission_items: a file of at most 10 items cannot hold one photo"):
        _build(params=MissionParams(max_mission_items=10))
    with pytest.raises(ParameterError, match=r"\[mission\] autopilot = 'apm': must be one of"):
        MissionParams(autopilot="apm")
    with pytest.raises(ParameterError, match=r"\[mission\] fence_margin_m = 2.0: must be >= 5"):
        MissionParams(fence_margin_m=2.0)
    with pytest.raises(ParameterError, match=r"settle_s = 2.0 must be < \[route\] photo_stop_s = 2.0"):
        _build(params=MissionParams(settle_s=2.0))


def test_waypoints_sequence_loaded_with_mavwp(tmp_path):
    route = _route()
    georef = _georef_enu()
    files, _ = _build(route, georef)
    assert files["mission.waypoints"].startswith(b"QGC WPL 110\n")
    items = _load_wpl(files["mission.waypoints"], tmp_path).wpoints
    flown = _flown(route)
    views = flown[flown["view_id"] >= 0]
    cmds = [w.command for w in items]
    assert cmds.count(ML.MAV_CMD_IMAGE_START_CAPTURE) == len(views)
    assert cmds.count(ML.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW) == len(views)
    assert cmds.count(ML.MAV_CMD_DO_SET_ROI_LOCATION) == len(views)
    assert cmds.count(ML.MAV_CMD_NAV_WAYPOINT) == len(flown) + 1  # + home item 0
    h_lat, h_lon, h_alt = (v[0] for v in georef.to_wgs84(HOME[None]))
    assert items[0].frame == ML.MAV_FRAME_GLOBAL and items[0].current == 1
    assert items[0].x == pytest.approx(h_lat, abs=1e-8) and items[0].z == pytest.approx(h_alt, abs=1e-6)
    takeoff = items[1]
    assert takeoff.command == ML.MAV_CMD_NAV_TAKEOFF and takeoff.z == pytest.approx(30.0, abs=1e-3)
    assert items[2].command == ML.MAV_CMD_DO_CHANGE_SPEED and items[2].param2 == 5.0
    # ends with a land at home, no RTL (which would climb to RTL_ALT first)
    assert cmds[-2:] == [ML.MAV_CMD_DO_SET_ROI_NONE, ML.MAV_CMD_NAV_LAND]
    assert (items[-1].x, items[-1].y) == pytest.approx((h_lat, h_lon), abs=1e-8)
    assert ML.MAV_CMD_NAV_RETURN_TO_LAUNCH not in cmds
    # Per photo: ROI, gimbal, waypoint (hold = settle), capture, NAV_DELAY; transit rows: a waypoint alone.
    nav = [i for i, w in enumerate(items) if w.command == ML.MAV_CMD_NAV_WAYPOINT][1:]
    heading = georef.true_heading(flown[["x", "y", "z"]].to_numpy(), flown["yaw_deg"].to_numpy())
    pitch = np.clip(flown["pitch_deg"].to_numpy(), -90.0, 35.0)
    local = []
    for k, (i, row) in enumerate(zip(nav, flown.itertuples())):
        w = items[i]
        assert w.frame == ML.MAV_FRAME_GLOBAL_RELATIVE_ALT
        assert w.param4 == pytest.approx(heading[k], abs=1e-5)
        local.append(georef.from_wgs84([w.x], [w.y], [w.z + h_alt])[0])
        if row.view_id >= 0:
            roi, g, c, d = items[i - 2], items[i - 1], items[i + 1], items[i + 2]
            assert roi.command == ML.MAV_CMD_DO_SET_ROI_LOCATION
            assert g.command == ML.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW and g.param1 == pytest.approx(pitch[k])
            assert (g.param2 - heading[k] + 180) % 360 - 180 == pytest.approx(0.0, abs=1e-5)
            assert g.x == ML.GIMBAL_MANAGER_FLAGS_YAW_LOCK and (g.param3, g.param4, g.z) == (0.0, 0.0, 0.0)
            assert w.param1 == MissionParams().settle_s
            assert c.command == ML.MAV_CMD_IMAGE_START_CAPTURE and c.param3 == 1.0
            assert d.command == ML.MAV_CMD_NAV_DELAY and d.param1 == pytest.approx(2.0 - MissionParams().settle_s)
        else:
            assert items[i - 1].command != ML.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW and w.param1 == 0.0
            assert items[i + 1].command != ML.MAV_CMD_IMAGE_START_CAPTURE
    # every coordinate read back from the file returns to LOCAL within 1 cm
    assert np.abs(np.array(local) - flown[["x", "y", "z"]].to_numpy()).max() < 0.01
    seqs = [w.param4 for w in items if w.command == ML.MAV_CMD_IMAGE_START_CAPTURE]
    assert seqs == [1.0, 2.0, 3.0, 4.0]


def test_heading_is_aimed_by_a_region_of_interest(tmp_path):
    georef = _georef_crs()
    route = _route()
    route["target_x"], route["target_y"], route["target_z"] = np.nan, np.nan, np.nan
    # view 14 looks east at a facade point 15 m away; view 13 looks straight down at the point below it
    route.loc[route["view_id"] == 14, ["target_x", "target_y", "target_z"]] = [35.0, 5.0, 25.0]
    route.loc[route["view_id"] == 13, ["target_x", "target_y", "target_z"]] = [10.0, 5.0, 0.0]
    files, _ = _build(route, georef)
    items = _load_wpl(files["mission.waypoints"], tmp_path).wpoints
    rois = [w for w in items if w.command == ML.MAV_CMD_DO_SET_ROI_LOCATION]
    h_alt = georef.to_wgs84(HOME[None])[2][0]
    local = np.array([georef.from_wgs84([w.x], [w.y], [w.z + h_alt])[0] for w in rois])
    np.testing.assert_allclose(local[1], [35.0, 5.0, 25.0], atol=0.01)  # the target itself
    # the nadir view: 5 m ahead along its yaw (0 = north) at the target's height
    np.testing.assert_allclose(local[0], [10.0, 10.0, 0.0], atol=0.01)
    # without targets: the point 5 m ahead at the view's height
    yaw = np.radians(181.0)
    np.testing.assert_allclose(local[2], [30.0 + 5 * np.sin(yaw), 25.0 + 5 * np.cos(yaw), 21.5], atol=0.01)


def test_plan_json_structure_same_items_and_fence(tmp_path):
    georef = _georef_crs()
    files, report = _build(georef=georef)
    plan = json.loads(files["mission.plan"])
    assert plan["fileType"] == "Plan" and plan["version"] == 1 and plan["groundStation"] == "QGroundControl"
    m = plan["mission"]
    assert (m["version"], m["firmwareType"], m["vehicleType"], m["cruiseSpeed"]) == (2, 3, 2, 5.0)
    h_lat, h_lon, h_alt = (v[0] for v in georef.to_wgs84(HOME[None]))
    assert m["plannedHomePosition"] == pytest.approx([h_lat, h_lon, HOME[2] + ORIGIN_3067[2]])
    wpl = _load_wpl(files["mission.waypoints"], tmp_path).wpoints[1:]
    assert len(m["items"]) == len(wpl)
    for jump, (item, w) in enumerate(zip(m["items"], wpl), start=1):
        assert item["type"] == "SimpleItem" and item["autoContinue"] is True and item["doJumpId"] == jump
        assert (item["command"], item["frame"]) == (w.command, w.frame)
        ref = [w.param1, w.param2, w.param3, w.param4, w.x, w.y, w.z]
        got = [math.nan if v is None else v for v in item["params"]]
        np.testing.assert_allclose(got, ref, atol=1e-6)
        if w.frame == ML.MAV_FRAME_GLOBAL_RELATIVE_ALT:
            assert item["AltitudeMode"] == 1 and item["Altitude"] == pytest.approx(w.z, abs=1e-6)
    fence = plan["geoFence"]["polygons"]
    assert len(fence) == 1 and fence[0]["inclusion"] is True
    problems, fig = check_plan_fence(plan, MissionParams().fence_margin_m)
    assert problems == [] and fig["min_inside_m"] >= 10.0
    # the fence hugs the route: the route's hull (waypoints, ROIs, home) grown by the margin + 0.5 m
    ring = np.array(fence[0]["polygon"])
    xy = georef.from_wgs84(ring[:, 0], ring[:, 1], np.zeros(len(ring)))[:, :2]
    hull = shapely.MultiPoint(np.vstack([_flown(_route())[["x", "y"]].to_numpy(), HOME[None, :2]])).convex_hull
    assert shapely.Polygon(xy).contains(hull.buffer(10.0))
    assert shapely.Polygon(xy).area < hull.buffer(10.5 + 5.0, join_style="mitre").area
    # the checker sees a fence that is too tight
    assert check_plan_fence(plan, 12.0)[0]
    assert plan["rallyPoints"] == {"version": 2, "points": []}
    no_fence = json.loads(_build(params=MissionParams(geofence=False))[0]["mission.plan"])
    assert no_fence["geoFence"]["polygons"] == []


def test_kmz_placemarks_heights_angles_match_route():
    route = _route()
    georef = _georef_crs()
    files, _ = _build(route, georef)
    docs = _kmz_docs(files["mission.kmz"])
    assert sorted(docs) == ["wpmz/template.kml", "wpmz/waylines.wpml"]
    flown = _flown(route)
    heading = georef.true_heading(flown[["x", "y", "z"]].to_numpy(), flown["yaw_deg"].to_numpy())
    wl = docs["wpmz/waylines.wpml"]
    cfg = wl.find("kml:Document/wpml:missionConfig", NS)
    assert cfg.find("wpml:droneInfo/wpml:droneEnumValue", NS).text == "77"
    assert cfg.find("wpml:payloadInfo/wpml:payloadEnumValue", NS).text == "66"
    assert cfg.find("wpml:finishAction", NS).text == "autoLand"
    assert cfg.find("wpml:executeRCLostAction", NS).text == "goBack"
    folder = wl.find("kml:Document/kml:Folder", NS)
    assert folder.find("wpml:executeHeightMode", NS).text == "relativeToStartPoint"
    pms = folder.findall("kml:Placemark", NS)
    assert len(pms) == len(flown) + 1  # + the landing point above home
    n_photo = 0
    for k, (pm, row) in enumerate(zip(pms, flown.itertuples())):
        assert int(pm.find("wpml:index", NS).text) == k
        lon, lat = map(float, pm.find("kml:Point/kml:coordinates", NS).text.split(","))
        back = georef.from_wgs84([lat], [lon], [row.z + ORIGIN_3067[2]])[0]
        assert np.hypot(back[0] - row.x, back[1] - row.y) < 0.01
        assert float(pm.find("wpml:executeHeight", NS).text) == pytest.approx(row.z - HOME[2], abs=1e-3)
        angle = float(pm.find("wpml:waypointHeadingParam/wpml:waypointHeadingAngle", NS).text)
        assert -180.0 <= angle <= 180.0
        assert (angle - heading[k] + 180) % 360 - 180 == pytest.approx(0.0, abs=1e-4)
        group = pm.find("wpml:actionGroup", NS)
        if row.view_id < 0:
            assert group is None
            continue
        n_photo += 1
        assert group.find("wpml:actionTrigger/wpml:actionTriggerType", NS).text == "reachPoint"
        funcs = [a.find("wpml:actionActuatorFunc", NS).text for a in group.findall("wpml:action", NS)]
        assert funcs == ["gimbalRotate", "hover", "takePhoto"]
        rot = group.find("wpml:action/wpml:actionActuatorFuncParam", NS)
        assert rot.find("wpml:gimbalRotateMode", NS).text == "absoluteAngle"
        pitch = float(rot.find("wpml:gimbalPitchRotateAngle", NS).text)
        assert pitch == pytest.approx(min(max(row.pitch_deg, -90.0), 35.0), abs=1e-6)
    assert n_photo == int((flown["view_id"] >= 0).sum())
    tpl = docs["wpmz/template.kml"]
    assert tpl.find("kml:Document/kml:Folder/wpml:templateType", NS).text == "waypoint"
    problems, fig = check_wpml(tpl, wl)
    assert problems == [] and fig["n_placemarks"] == len(flown) + 1 and fig["n_images"] == n_photo


def test_co_located_views_share_one_dji_placemark():
    route = _route()
    near = route[route["view_id"] == 14].copy()
    near[["x", "yaw_deg", "view_id"]] = [20.2, 45.0, 99]  # 0.2 m from view 14, another heading
    route = pd.concat([route.iloc[:3], near, route.iloc[3:]], ignore_index=True)
    route["order"] = np.arange(len(route))
    files, report = _build(route)
    docs = _kmz_docs(files["mission.kmz"])
    problems, fig = check_wpml(docs["wpmz/template.kml"], docs["wpmz/waylines.wpml"])
    assert problems == [] and fig["min_spacing_m"] >= 0.5 and fig["n_images"] == 5
    assert report["n_dji_merged_rows"] == 1 and report["n_capture_items"]["kmz"] == 5
    groups = docs["wpmz/waylines.wpml"].findall(".//wpml:actionGroup", NS)
    funcs = [[a.find("wpml:actionActuatorFunc", NS).text for a in g.findall("wpml:action", NS)] for g in groups]
    assert ["gimbalRotate", "hover", "takePhoto", "rotateYaw", "gimbalRotate", "hover", "takePhoto"] in funcs


def _strip_route() -> pd.DataFrame:
    """A stop view, a 6-view distance strip along x (spacing 4 m), a second 3-view strip, a stop view."""
    rows = [(-1, 0, 0, 31.5, -90, 0, "stop", -1), (1, 5, 5, 31.5, -90, 0, "stop", -1)]
    rows += [(10 + k, 10 + 4.0 * k, 10, 31.5, -80, 90, "distance", 7) for k in range(6)]
    rows += [(20 + k, 30, 20 + 5.0 * k, 31.5, -90, 0, "distance", 8) for k in range(3)]
    rows += [(30, 5, 30, 31.5, -45, 270, "stop", -1), (-1, HOME[0], HOME[1], HOME[2], -45, 270, "stop", -1)]
    df = pd.DataFrame(rows, columns=["view_id", "x", "y", "z", "pitch_deg", "yaw_deg", "capture", "strip_id"])
    df = df.astype({c: float for c in ("x", "y", "z", "pitch_deg", "yaw_deg")})
    df.insert(0, "order", np.arange(len(df), dtype=np.int64))
    df["sortie"] = 1
    return df


def test_distance_strips_take_one_trigger_each(tmp_path):
    route = _strip_route()
    files, report = _build(route)
    assert report["n_distance_strips"] == 2 and report["n_views"] == 11
    items = _load_wpl(files["mission.waypoints"], tmp_path).wpoints
    trig = [w for w in items if w.command == ML.MAV_CMD_DO_SET_CAM_TRIGG_DIST]
    assert [w.param1 for w in trig] == pytest.approx([4.0, 0.0, 5.0, 0.0], rel=2e-3) and trig[0].param3 == 1.0
    assert sum(w.command == ML.MAV_CMD_IMAGE_START_CAPTURE for w in items) == 2  # the two stop views only
    assert len(items) < 3 + 2 * 5 + 11 * 5  # fewer items than one stop per photo
    images = _check_all(files, report, MissionParams(), tmp_path)
    assert images["waypoints"] == images["kmz"] == 11 == report["n_capture_items"]["waypoints"]
    groups = _kmz_docs(files["mission.kmz"])["wpmz/waylines.wpml"].findall(".//wpml:actionGroup", NS)
    dist = [g for g in groups if g.find("wpml:actionTrigger/wpml:actionTriggerType", NS).text == "multipleDistance"]
    assert len(dist) == 2
    assert float(dist[0].find("wpml:actionTrigger/wpml:actionTriggerParam", NS).text) == pytest.approx(4.0, rel=2e-3)
    # strip legs at the strip's speed (route stage's speed_m_s: the leg arriving at the row), then cruise again
    route["speed_m_s"] = np.where((route["strip_id"] == route["strip_id"].shift()) & (route["strip_id"] >= 0), 3.0, 5.0)
    files, report = _build(route)
    items = _load_wpl(files["mission.waypoints"], tmp_path, "v.waypoints").wpoints
    speeds = [w.param2 for w in items if w.command == ML.MAV_CMD_DO_CHANGE_SPEED]
    assert speeds == [5.0, 3.0, 5.0, 3.0, 5.0]
    first = next(i for i, w in enumerate(items) if w.command == ML.MAV_CMD_DO_SET_CAM_TRIGG_DIST)
    assert items[first + 1].command == ML.MAV_CMD_DO_CHANGE_SPEED and items[first + 1].param2 == 3.0
    assert _check_all(files, report, MissionParams(), tmp_path)["waypoints"] == 11
    pms = _kmz_docs(files["mission.kmz"])["wpmz/waylines.wpml"].findall(".//kml:Placemark", NS)
    assert [float(pm.find("wpml:waypointSpeed", NS).text) for pm in pms][1:8] == [5.0, 3, 3, 3, 3, 3, 5.0]
    # absent columns = every view a stop
    plain, rep = _build(route.drop(columns=["capture", "strip_id", "speed_m_s"]))
    assert rep["n_distance_strips"] == 0
    assert sum(w.command == ML.MAV_CMD_IMAGE_START_CAPTURE
               for w in _load_wpl(plain["mission.waypoints"], tmp_path, "p.waypoints").wpoints) == 11


def _uneven_strip_route() -> pd.DataFrame:
    """Strips whose rows differ from the DJI placemarks: strip 7 (5 views) ends 0.4 m after its 4th view
    (rows < 0.5 m apart share a placemark, so the placemark path is 0.4 m shorter than the row path);
    strip 8 (4 views, unequal gaps) starts 0.3 m behind the stop view before it, whose placemark it shares:
    the aircraft flies 7.7 m from there, not the rows' 8 m. Spacings along the rows take 4 and 3 photos."""
    rows = [(-1, 0, 0, 31.5, -90, 0, "stop", -1)]
    rows += [(10 + k, 10 + x, 10, 31.5, -80, 90, "distance", 7) for k, x in enumerate((0, 3, 6, 9, 9.4))]
    rows += [(1, 30.3, 10, 31.5, -90, 0, "stop", -1)]
    rows += [(20 + k, 30 + x, 10, 31.5, -90, 0, "distance", 8) for k, x in enumerate((0, 2, 7, 8))]
    rows += [(-1, HOME[0], HOME[1], HOME[2], -45, 270, "stop", -1)]
    df = pd.DataFrame(rows, columns=["view_id", "x", "y", "z", "pitch_deg", "yaw_deg", "capture", "strip_id"])
    df = df.astype({c: float for c in ("x", "y", "z", "pitch_deg", "yaw_deg")})
    df.insert(0, "order", np.arange(len(df), dtype=np.int64))
    df["sortie"] = 1
    return df


def test_dji_strip_spacing_follows_the_placemarks_flown():
    params = MissionParams()
    files, report = _build(_uneven_strip_route())
    assert report["n_views"] == 10 and report["n_distance_strips"] == 2 and report["n_dji_merged_rows"] == 2
    problems, fig = check_mission_files(files, report["item_budget"], params.settle_s, params.fence_margin_m,
                                        n_views=report["n_views"])
    assert problems == [] and fig["n_images"] == {"waypoints": 10, "kmz": 10}
    assert fig["n_strips_checked"] == {"waypoints": 2, "kmz": 2}
    docs = _kmz_docs(files["mission.kmz"])
    strips = check_wpml(docs["wpmz/template.kml"], docs["wpmz/waylines.wpml"])[1]["strips"]
    # strip 7: 4 placemarks over 9 m (the 5th view shares the 4th placemark) -> spacing 9 / 4, shortened
    assert [s["photos"] for s in strips] == [5, 4]
    assert [s["length_m"] for s in strips] == pytest.approx([9.0, 7.7], rel=1e-3)
    assert strips[0]["spacing_m"] == pytest.approx(9.0 / 4 * (1 - 1e-3), rel=1e-3)  # grid scale 0.9996
    # a spacing measured along the rows (9.4 m / 4) would take one photo fewer: the check must say so
    data = files["mission.kmz"]
    with zipfile.ZipFile(io.BytesIO(data)) as zf:
        entries = {n: zf.read(n).decode() for n in zf.namelist()}
    written = strips[0]["spacing_m"]
    text = f"<wpml:actionTriggerParam>{written:.6f}".rstrip("0").rstrip(".")
    assert all(text in t for t in entries.values())
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        for n, t in entries.items():
            zf.writestr(n, t.replace(text, f"<wpml:actionTriggerParam>{9.4 / 4 * (1 - 1e-3):.6f}"))
    bad, fig = check_mission_files({**files, "mission.kmz": buf.getvalue()}, report["item_budget"],
                                   params.settle_s, params.fence_margin_m, n_views=report["n_views"])
    assert fig["n_images"]["kmz"] == 9
    assert any("mission.kmz: distance strip on placemarks" in p and "takes 4 photos" in p and "for 5 views" in p
               for p in bad)
    assert "kmz files take 9 images for 10 photo views" in bad


def test_a_stop_flown_on_a_strips_line_splits_its_trigger_and_keeps_every_photo(tmp_path):
    # a sweep cut at a tree's view (viewpoints.strip_gaps): 3 views, the stop halfway to the next, 3 views
    rows = [(-1, 0, 0, 31.5, -90, 0, "stop", -1)]
    rows += [(10 + k, 10 + 6.0 * k, 10, 31.5, -90, 90, "distance", 7) for k in range(3)]
    rows += [(40, 25.0, 10, 31.5, -50, 0, "stop", -1)]
    rows += [(13 + k, 28 + 6.0 * k, 10, 31.5, -90, 90, "distance", 9) for k in range(3)]
    rows += [(-1, HOME[0], HOME[1], HOME[2], -90, 90, "stop", -1)]
    route = pd.DataFrame(rows, columns=["view_id", "x", "y", "z", "pitch_deg", "yaw_deg", "capture", "strip_id"])
    route = route.astype({c: float for c in ("x", "y", "z", "pitch_deg", "yaw_deg")})
    route.insert(0, "order", np.arange(len(route), dtype=np.int64))
    route["sortie"] = 1
    files, report = _build(route)
    assert report["n_distance_strips"] == 2 and report["n_views"] == 7
    items = _load_wpl(files["mission.waypoints"], tmp_path).wpoints
    trig = [w.param1 for w in items if w.command == ML.MAV_CMD_DO_SET_CAM_TRIGG_DIST]
    assert trig == pytest.approx([6.0, 0.0, 6.0, 0.0], rel=2e-3)
    assert sum(w.command == ML.MAV_CMD_IMAGE_START_CAPTURE for w in items) == 1  # the stop, between the two
    images = _check_all(files, report, MissionParams(), tmp_path)
    assert images["waypoints"] == images["kmz"] == 7 == report["n_capture_items"]["waypoints"]
    groups = _kmz_docs(files["mission.kmz"])["wpmz/waylines.wpml"].findall(".//wpml:actionGroup", NS)
    kinds = [g.find("wpml:actionTrigger/wpml:actionTriggerType", NS).text for g in groups]
    assert kinds.count("multipleDistance") == 2 and kinds.count("reachPoint") >= 1


def test_a_strip_is_not_cut_between_parts_when_it_fits(tmp_path):
    files, report = _build(_strip_route(), params=MissionParams(max_mission_items=24))
    assert report["parts_per_sortie"][1] > 1
    images = _check_all(files, report, MissionParams(max_mission_items=24), tmp_path)
    assert images["waypoints"] == 11


def test_geojson_route_and_viewpoints():
    route = _route(sorties=(1, 2))
    georef = _georef_enu()
    files, _ = _build(route, georef)
    gj = json.loads(files["route.geojson"])
    assert gj["type"] == "FeatureCollection"
    kinds = [f["properties"]["kind"] for f in gj["features"]]
    assert kinds.count("route") == 2 and kinds.count("home") == 1
    flown = _flown(route)
    views = flown[flown["view_id"] >= 0]
    pts = [f for f in gj["features"] if f["properties"]["kind"] == "viewpoint"]
    assert [f["properties"]["view_id"] for f in pts] == views["view_id"].tolist()
    for f, row in zip(pts, views.itertuples()):
        p = f["properties"]
        assert f["geometry"]["type"] == "Point" and (p["order"], p["sortie"]) == (row.order, row.sortie)
        assert p["pitch_deg"] == pytest.approx(min(row.pitch_deg, 35.0)) and p["route_pitch_deg"] == row.pitch_deg
        assert 0.0 <= p["yaw_deg"] < 360.0
        lon, lat, alt = f["geometry"]["coordinates"]
        assert np.abs(georef.from_wgs84([lat], [lon], [alt])[0] - [row.x, row.y, row.z]).max() < 0.01
    lines = [f for f in gj["features"] if f["properties"]["kind"] == "route"]
    for f in lines:
        n = f["properties"]["n_waypoints"]
        assert f["geometry"]["type"] == "LineString" and len(f["geometry"]["coordinates"]) == n + 2
    assert lines[0]["properties"]["files"] == ["mission_s1"]


def test_output_is_deterministic():
    a, _ = _build()
    b, _ = _build()
    assert a == b


def test_bad_route_and_home_errors():
    with pytest.raises(InfeasiblePlanError, match=r"lacks columns \['sortie'\]"):
        _build(_route().drop(columns="sortie"))
    bad = _route()
    bad.loc[2, "z"] = np.nan
    with pytest.raises(InfeasiblePlanError, match=r"order \[2\] have non-finite"):
        _build(bad)
    only_home = _route().iloc[[-1]]
    with pytest.raises(InfeasiblePlanError, match="no waypoint away from home"):
        _build(only_home)
    with pytest.raises(InfeasiblePlanError, match="home point"):
        build_missions(_route(), np.array([0.0, np.nan, 0.0]), _georef_crs())
    wrong = _route()
    wrong["capture"] = "hover"
    with pytest.raises(InfeasiblePlanError, match=r"capture has values \['hover'\]"):
        _build(wrong)


def test_a_user_fence_wins_and_a_route_leaving_it_is_refused():
    georef = _georef_crs()
    corners = np.array([[-30.0, -30.0], [90.0, -30.0], [90.0, 70.0], [-30.0, 70.0]])
    lat, lon, _ = georef.to_wgs84(np.column_stack([corners, np.zeros(4)]))
    polygon = [[float(a), float(b)] for a, b in zip(lat, lon)]
    files, _ = _build(params=MissionParams(fence_polygon=polygon))
    plan = json.loads(files["mission.plan"])
    np.testing.assert_allclose(plan["geoFence"]["polygons"][0]["polygon"], polygon)  # written as given
    problems, fig = check_plan_fence(plan, 10.0)
    assert problems == [] and fig["min_inside_m"] >= 10.0
    # the route reaches x = 50: a fence edge at x = 55 leaves less than the margin
    corners[1:3, 0] = 55.0
    lat, lon, _ = georef.to_wgs84(np.column_stack([corners, np.zeros(4)]))
    tight = [[float(a), float(b)] for a, b in zip(lat, lon)]
    with pytest.raises(InfeasiblePlanError, match=r"fence_polygon: 2 legs .* first the leg from route row order 4 \(5\.0 m from the fence"):
        _build(params=MissionParams(fence_polygon=tight))
    with pytest.raises(ParameterError, match=r"fence_polygon .* >= 3 corners"):
        MissionParams(fence_polygon=[[60.0, 24.0]])
