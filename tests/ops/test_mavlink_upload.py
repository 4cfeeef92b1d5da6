"""Upload mission.waypoints to a MAVLink vehicle endpoint over loopback UDP with the mission protocol.

GCS -> MISSION_COUNT; vehicle -> MISSION_REQUEST_INT (seq); GCS -> MISSION_ITEM_INT ...;
vehicle -> MISSION_ACK (MAV_MISSION_ACCEPTED). The vehicle's stored items are compared with the file.
"""

from __future__ import annotations

import math
import socket
import threading
import time

import numpy as np
import pandas as pd
import pytest
from pymavlink import mavutil, mavwp

from semplan_ops.core.geodesy import LocalGeoref
from semplan_ops.mission.build import build_missions
from semplan_ops.core.params import CameraParams, MissionParams, SiteParams

ML = mavutil.mavlink
VEHICLE = (1, 1)
GCS = (255, 190)
TIMEOUT_S = 20.0
GLOBAL_FRAMES = {ML.MAV_FRAME_GLOBAL, ML.MAV_FRAME_GLOBAL_RELATIVE_ALT, ML.MAV_FRAME_GLOBAL_TERRAIN_ALT}


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _to_int(v: float, frame: int) -> int:
    """MISSION_ITEM_INT x/y: degrees * 1e7 in global frames, the plain value otherwise."""
    return int(round(v * 1e7)) if frame in GLOBAL_FRAMES else int(round(v))


class Vehicle(threading.Thread):
    """A minimal vehicle: accepts one mission upload, requesting every item with MISSION_REQUEST_INT; a
    mission longer than its item storage (budget) is refused with MAV_MISSION_NO_SPACE, as ArduPilot does."""

    def __init__(self, port: int, budget: int = 700):
        super().__init__(daemon=True)
        self.budget = budget
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=VEHICLE[0],
                                               source_component=VEHICLE[1])
        self.items: dict[int, object] = {}
        self.count = None
        self.error = None

    def run(self):
        try:
            deadline = time.monotonic() + TIMEOUT_S
            while self.count is None and time.monotonic() < deadline:
                msg = self.conn.recv_match(type="MISSION_COUNT", blocking=True, timeout=0.5)
                if msg is not None and (msg.target_system, msg.target_component) == VEHICLE:
                    self.count = msg.count
            if self.count is not None and self.count > self.budget:
                self.conn.mav.mission_ack_send(GCS[0], GCS[1], ML.MAV_MISSION_NO_SPACE)
                return
            seq = 0
            while self.count is not None and seq < self.count and time.monotonic() < deadline:
                self.conn.mav.mission_request_int_send(GCS[0], GCS[1], seq)
                msg = self.conn.recv_match(type="MISSION_ITEM_INT", blocking=True, timeout=0.5)
                if msg is not None and msg.seq == seq:  # otherwise re-request, as the protocol allows
                    self.items[seq] = msg
                    seq += 1
            if self.count is not None and len(self.items) == self.count:
                self.conn.mav.mission_ack_send(GCS[0], GCS[1], ML.MAV_MISSION_ACCEPTED)
        except Exception as exc:  # reported to the test thread
            self.error = exc
        finally:
            self.conn.close()


def _upload(items, port) -> int:
    """GCS side: send MISSION_COUNT, answer every request with MISSION_ITEM_INT; returns the ACK type."""
    gcs = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=GCS[0], source_component=GCS[1])
    try:
        deadline = time.monotonic() + TIMEOUT_S
        last_count = 0.0
        started = False
        while time.monotonic() < deadline:
            if not started and time.monotonic() - last_count > 1.0:  # repeat until the vehicle answers
                gcs.mav.mission_count_send(VEHICLE[0], VEHICLE[1], len(items))
                last_count = time.monotonic()
            msg = gcs.recv_match(type=["MISSION_REQUEST_INT", "MISSION_ACK"], blocking=True, timeout=0.2)
            if msg is None:
                continue
            if msg.get_type() == "MISSION_ACK":
                return msg.type
            started = True
            w = items[msg.seq]
            gcs.mav.mission_item_int_send(VEHICLE[0], VEHICLE[1], w.seq, w.frame, w.command, w.current,
                                          w.autocontinue, w.param1, w.param2, w.param3, w.param4,
                                          _to_int(w.x, w.frame), _to_int(w.y, w.frame), w.z)
        raise TimeoutError("no MISSION_ACK from the vehicle")
    finally:
        gcs.close()


def _route() -> pd.DataFrame:
    data = [(-1, 0, 0, 30, -90, 0), (1, 10, 5, 30, -90, 0), (2, 20, 5, 32, -30, 90), (-1, 25, 15, 40, -30, 200),
            (3, 30, 15, 40, 10, 200), (-1, 0, 0, 0, 10, 200)]
    df = pd.DataFrame(data, columns=["view_id", "x", "y", "z", "pitch_deg", "yaw_deg"]).astype(
        {"x": float, "y": float, "z": float, "pitch_deg": float, "yaw_deg": float})
    df.insert(0, "order", np.arange(len(df)))
    df["sortie"] = 1
    df["leg_energy_j"] = 50.0
    return df


def _f32(v: float) -> float:
    return float(np.float32(v))


def test_mission_upload_over_mavlink_protocol(tmp_path):
    georef = LocalGeoref.from_site(SiteParams(crs="EPSG:3067"), np.array([385000.0, 6672000.0, 20.0]))
    files, report = build_missions(_route(), np.zeros(3), georef, MissionParams(), CameraParams(), 5.0)
    assert report["item_budget"] == 700
    path = tmp_path / "mission.waypoints"
    path.write_bytes(files["mission.waypoints"])
    loader = mavwp.MAVWPLoader()
    loader.load(str(path))
    items = loader.wpoints
    assert sum(w.command == ML.MAV_CMD_IMAGE_START_CAPTURE for w in items) == report["n_views"] == 3

    port = _free_udp_port()
    vehicle = Vehicle(port)
    vehicle.start()
    ack = _upload(items, port)
    vehicle.join(timeout=TIMEOUT_S)
    assert vehicle.error is None and not vehicle.is_alive()
    assert ack == ML.MAV_MISSION_ACCEPTED
    assert vehicle.count == len(items) == len(vehicle.items)
    for w in items:
        got = vehicle.items[w.seq]
        assert (got.seq, got.frame, got.command, got.current, got.autocontinue) == \
            (w.seq, w.frame, w.command, w.current, w.autocontinue)
        for name in ("param1", "param2", "param3", "param4"):
            ref, val = getattr(w, name), getattr(got, name)
            assert (math.isnan(ref) and math.isnan(val)) or val == _f32(ref), (w.seq, name)
        assert (got.x, got.y) == (_to_int(w.x, w.frame), _to_int(w.y, w.frame))
        assert got.z == _f32(w.z)
    # The stored positions are the route's: 1e-7 degree integers land within ~1 cm of LOCAL.
    nav = [vehicle.items[s] for s in sorted(vehicle.items)
           if vehicle.items[s].command == ML.MAV_CMD_NAV_WAYPOINT and s > 0]
    lat = np.array([m.x for m in nav]) * 1e-7
    lon = np.array([m.y for m in nav]) * 1e-7
    local = georef.from_wgs84(lat, lon, np.array([m.z for m in nav]) + 20.0)
    flown = _route().iloc[:-1]
    assert vehicle.items[len(items) - 1].command == ML.MAV_CMD_NAV_LAND
    assert np.abs(local[:, :2] - flown[["x", "y"]].to_numpy()).max() < 0.01
    np.testing.assert_allclose(local[:, 2], flown["z"].to_numpy(), atol=1e-4)
    pitches = [vehicle.items[s].param1 for s in sorted(vehicle.items)
               if vehicle.items[s].command == ML.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW]
    assert pitches == pytest.approx([-90.0, -30.0, 10.0])


def _upload_file(data: bytes, tmp_path, name: str, budget: int):
    path = tmp_path / name
    path.write_bytes(data)
    loader = mavwp.MAVWPLoader()
    loader.load(str(path))
    port = _free_udp_port()
    vehicle = Vehicle(port, budget)
    vehicle.start()
    ack = _upload(loader.wpoints, port)
    vehicle.join(timeout=TIMEOUT_S)
    assert vehicle.error is None and not vehicle.is_alive()
    return ack, loader.wpoints


def _long_route(n_views: int) -> pd.DataFrame:
    data = [(-1, 0, 0, 30, -90, 0)] + [(k, 5.0 + 3.0 * (k % 10), 5.0 + 6.0 * (k // 10), 30, -60, 90)
                                       for k in range(n_views)] + [(-1, 0, 0, 0, -60, 90)]
    df = pd.DataFrame(data, columns=["view_id", "x", "y", "z", "pitch_deg", "yaw_deg"]).astype(float)
    df["view_id"] = df["view_id"].astype(int)
    df.insert(0, "order", np.arange(len(df)))
    df["sortie"] = 1
    return df


def test_vehicle_refuses_a_mission_over_its_budget_and_accepts_every_part(tmp_path):
    georef = LocalGeoref.from_site(SiteParams(crs="EPSG:3067"), np.array([385000.0, 6672000.0, 20.0]))
    route = _long_route(60)  # 60 stop photos: about 300 items
    whole, _ = build_missions(route, np.zeros(3), georef, MissionParams(max_mission_items=1000), CameraParams(), 5.0)
    ack, items = _upload_file(whole["mission.waypoints"], tmp_path, "whole.waypoints", budget=120)
    assert len(items) > 120 and ack == ML.MAV_MISSION_NO_SPACE
    files, report = build_missions(route, np.zeros(3), georef, MissionParams(max_mission_items=120),
                                   CameraParams(), 5.0)
    parts = sorted(n for n in files if n.endswith(".waypoints"))
    assert len(parts) == report["parts_per_sortie"][1] > 1
    captures = 0
    for name in parts:
        ack, items = _upload_file(files[name], tmp_path, name, budget=120)
        assert ack == ML.MAV_MISSION_ACCEPTED and len(items) <= 120
        assert items[-1].command == ML.MAV_CMD_NAV_LAND
        captures += sum(w.command == ML.MAV_CMD_IMAGE_START_CAPTURE for w in items)
    assert captures == 60
