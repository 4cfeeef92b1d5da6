"""Mission export: file sets per sortie and part, command sequence, QGC plan, DJI WPML, GeoJSON, errors."""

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
from semplan_ops.mission.build import build_missions, write_missions
from semplan_ops.mission.wpml import KML_NS, WPML_NS
from semplan_ops.core.params import CameraParams, MissionParams, SiteParams
from semplan_ops.core.errors import InfeasiblePlanError, ParameterError

ML = mavutil.mavlink
NS = {"kml": KML_NS, "wpml": WPML_NS}
HOME = np.array([0.0, 0.0, 1.5])
ORIGIN_3067 = np.array([385000.0, 6672000.0, 20.0])  # ETRS-TM35FIN, Helsinki
SITE_OUTLINE = np.array([[-20.0, -20.0], [80.0, -20.0], [80.0, 60.0], [-20.0, 60.0]])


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


def _build(route=None, georef=None, params=MissionParams(), outline=SITE_OUTLINE):
    route = _route() if route is None else route
    return build_missions(route, HOME, georef or _georef_crs(), params, CameraParams(), 5.0, outline)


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


def test_one_sortie_file_set_and_report():
    files, report = _build()
    assert sorted(files) == ["mission.kmz", "mission.plan", "mission.waypoints", "route.geojson"]
    assert report["n_views"] == 4 and report["n_transit"] == 2 and report["n_home_rows_dropped"] == 1
    assert report["n_capture_items"] == {"waypoints": 4, "plan": 4, "kmz": 4}
    assert report["n_pitch_clamped"] == 1  # the +50 deg view, camera limit +35
    assert report["split_sorties"] == [] and report["parts_per_sortie"] == {1: 1}
    assert report["files"] == sorted(files)


def test_two_sorties_give_numbered_file_sets():
    files, report = _build(_route(sorties=(1, 2)))
    assert sorted(files) == sorted([f"mission_s{k}.{ext}" for k in (1, 2) for ext in ("kmz", "plan", "waypoints")]
                                   + ["route.geojson"])
    assert report["n_capture_items"]["waypoints"] == 8


def test_long_sortie_is_split_never_truncated(tmp_path):
    route = _route()
    georef = _georef_crs()
    files, report = _build(route, georef, params=MissionParams(max_waypoints_per_file=4))
    flown = _flown(route)
    assert report["parts_per_sortie"] == {1: 3} and report["split_sorties"] == [1]
    stems = [f"mission_part{p}" for p in (1, 2, 3)]
    expected = [f"{s}.{e}" for s in stems for e in ("kmz", "plan", "waypoints")] + ["route.geojson"]
    assert sorted(files) == sorted(expected)
    h_alt = georef.to_wgs84(HOME[None])[2][0]
    z_transit = flown["z"].max() - HOME[2]
    local, capture = [], 0
    for p, stem in enumerate(stems):
        items = _load_wpl(files[f"{stem}.waypoints"], tmp_path, f"{stem}.waypoints").wpoints
        # each part is a complete mission: home, take-off, ..., RTL
        assert items[0].frame == ML.MAV_FRAME_GLOBAL and items[1].command == ML.MAV_CMD_NAV_TAKEOFF
        assert items[-1].command == ML.MAV_CMD_NAV_RETURN_TO_LAUNCH
        nav = [w for w in items[1:] if w.command == ML.MAV_CMD_NAV_WAYPOINT]
        assert len(nav) <= 4
        # legs to and from a cut fly at the sortie's highest route height
        if p > 0:
            assert nav[0].z == pytest.approx(z_transit, abs=1e-6)
            assert items[1].z == pytest.approx(z_transit, abs=1e-6)  # take-off straight to that height
            nav = nav[1:]
        if p < len(stems) - 1:
            assert nav[-1].z == pytest.approx(z_transit, abs=1e-6)
            nav = nav[:-1]
        local += [georef.from_wgs84([w.x], [w.y], [w.z + h_alt])[0] for w in nav]
        capture += sum(w.command == ML.MAV_CMD_IMAGE_START_CAPTURE for w in items)
        n_pm = len(_kmz_docs(files[f"{stem}.kmz"])["wpmz/waylines.wpml"].findall(".//kml:Placemark", NS))
        assert n_pm == len(nav) + (p > 0) + (p < len(stems) - 1)
    # every route row is in exactly one part, in order
    assert np.abs(np.array(local) - flown[["x", "y", "z"]].to_numpy()).max() < 0.01
    assert capture == int((flown["view_id"] >= 0).sum()) == report["n_capture_items"]["kmz"]
    two = _build(_route(sorties=(1, 2)), params=MissionParams(max_waypoints_per_file=5))[0]
    assert {"mission_s1_part1.kmz", "mission_s1_part2.kmz", "mission_s2_part2.plan"} <= set(two)


def test_split_needs_room_for_transfer_waypoints():
    with pytest.raises(InfeasiblePlanError, match=r"\[mission\] max_waypoints_per_file = 2: .* >= 3"):
        _build(params=MissionParams(max_waypoints_per_file=2))
    files, report = _build(params=MissionParams(max_waypoints_per_file=6))  # fits: no split needed
    assert report["split_sorties"] == [] and "mission.kmz" in files


def test_max_waypoints_zero_names_the_key():
    with pytest.raises(ParameterError, match=r"\[mission\] max_waypoints_per_file = 0: must be >= 1"):
        MissionParams(max_waypoints_per_file=0)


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
    assert cmds.count(ML.MAV_CMD_NAV_WAYPOINT) == len(flown) + 1  # + home item 0
    h_lat, h_lon, h_alt = (v[0] for v in georef.to_wgs84(HOME[None]))
    assert items[0].frame == ML.MAV_FRAME_GLOBAL and items[0].current == 1
    assert items[0].x == pytest.approx(h_lat, abs=1e-8) and items[0].z == pytest.approx(h_alt, abs=1e-6)
    takeoff = items[1]
    assert takeoff.command == ML.MAV_CMD_NAV_TAKEOFF and takeoff.z == pytest.approx(30.0, abs=1e-3)
    assert items[2].command == ML.MAV_CMD_DO_CHANGE_SPEED and items[2].param2 == 5.0
    assert items[-1].command == ML.MAV_CMD_NAV_RETURN_TO_LAUNCH
    # Per photo: gimbal, waypoint (hold), capture; transit rows: a waypoint alone.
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
            g, c = items[i - 1], items[i + 1]
            assert g.command == ML.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW and g.param1 == pytest.approx(pitch[k])
            assert (g.param2 - heading[k] + 180) % 360 - 180 == pytest.approx(0.0, abs=1e-5)
            assert g.x == ML.GIMBAL_MANAGER_FLAGS_YAW_LOCK and (g.param3, g.param4, g.z) == (0.0, 0.0, 0.0)
            assert c.command == ML.MAV_CMD_IMAGE_START_CAPTURE and c.param3 == 1.0
            assert w.param1 == 2.0  # photo stop
        else:
            assert items[i - 1].command != ML.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW and w.param1 == 0.0
            assert items[i + 1].command != ML.MAV_CMD_IMAGE_START_CAPTURE
    # every coordinate read back from the file returns to LOCAL within 1 cm
    assert np.abs(np.array(local) - flown[["x", "y", "z"]].to_numpy()).max() < 0.01
    seqs = [w.param4 for w in items if w.command == ML.MAV_CMD_IMAGE_START_CAPTURE]
    assert seqs == [1.0, 2.0, 3.0, 4.0]


def test_no_rtl_when_disabled(tmp_path):
    files, _ = _build(params=MissionParams(rtl_at_end=False))
    items = _load_wpl(files["mission.waypoints"], tmp_path).wpoints
    assert ML.MAV_CMD_NAV_RETURN_TO_LAUNCH not in [w.command for w in items]
    kml = _kmz_docs(files["mission.kmz"])["wpmz/waylines.wpml"]
    assert kml.find(".//wpml:finishAction", NS).text == "noAction"


def test_plan_json_structure_and_same_items(tmp_path):
    georef = _georef_crs()
    files, _ = _build(georef=georef)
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
    poly = shapely.Polygon([(lon, lat) for lat, lon in fence[0]["polygon"]])
    lat, lon, _ = georef.to_wgs84(_route()[["x", "y", "z"]].to_numpy())
    assert shapely.contains_xy(poly, lon, lat).all()
    # the fence lies geofence_margin_m outside the outline: a point 15 m out is inside, 25 m out is not
    la, lo, _ = georef.to_wgs84(np.array([[30.0, -35.0, 0.0], [30.0, -45.0, 0.0]]))
    assert shapely.contains_xy(poly, lo, la).tolist() == [True, False]
    assert plan["rallyPoints"] == {"version": 2, "points": []}
    no_fence = json.loads(_build(params=MissionParams(geofence=False))[0]["mission.plan"])
    assert no_fence["geoFence"]["polygons"] == []


def _kmz_docs(data: bytes) -> dict[str, ET.Element]:
    with zipfile.ZipFile(io.BytesIO(data)) as zf:
        return {name: ET.fromstring(zf.read(name)) for name in zf.namelist()}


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
    assert cfg.find("wpml:finishAction", NS).text == "goHome"
    assert cfg.find("wpml:executeRCLostAction", NS).text == "goBack"
    folder = wl.find("kml:Document/kml:Folder", NS)
    assert folder.find("wpml:executeHeightMode", NS).text == "relativeToStartPoint"
    pms = folder.findall("kml:Placemark", NS)
    assert len(pms) == len(flown)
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
        assert funcs == ["gimbalRotate", "takePhoto"]
        rot = group.find("wpml:action/wpml:actionActuatorFuncParam", NS)
        assert rot.find("wpml:gimbalRotateMode", NS).text == "absoluteAngle"
        pitch = float(rot.find("wpml:gimbalPitchRotateAngle", NS).text)
        assert pitch == pytest.approx(min(max(row.pitch_deg, -90.0), 35.0), abs=1e-6)
    assert n_photo == int((flown["view_id"] >= 0).sum())
    tpl = docs["wpmz/template.kml"].find("kml:Document/kml:Folder", NS)
    assert tpl.find("wpml:templateType", NS).text == "waypoint"
    assert len(tpl.findall("kml:Placemark", NS)) == len(flown)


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


def test_output_is_deterministic_and_written(tmp_path):
    a, _ = _build()
    b, _ = _build()
    assert a == b
    paths = write_missions(tmp_path / "out", a)
    assert sorted(p.name for p in paths) == sorted(a)
    assert all(p.read_bytes() == a[p.name] for p in paths)
    assert not list((tmp_path / "out").glob(".*.tmp"))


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


def test_geofence_from_scattered_site_points_is_their_grown_hull():
    rng = np.random.default_rng(3)
    pts = rng.uniform([-20.0, -20.0], [80.0, 60.0], (500, 2))
    georef = _georef_crs()
    fence = json.loads(_build(outline=pts)[0]["mission.plan"])["geoFence"]["polygons"][0]["polygon"]
    xy = georef.from_wgs84([p[0] for p in fence], [p[1] for p in fence], np.zeros(len(fence)))[:, :2]
    hull = shapely.MultiPoint(pts).convex_hull
    grown = shapely.Polygon(xy)
    assert grown.contains(hull) and grown.area == pytest.approx(hull.buffer(20.0, join_style="mitre").area, rel=1e-6)
    with pytest.raises(InfeasiblePlanError, match="collinear"):
        _build(outline=np.array([[0.0, 0.0], [1.0, 1.0], [2.0, 2.0]]))
