"""Shared pieces of the mission writers: the route input columns, MAVLink constants, the autopilots'
item budgets, distance-triggered strips, and the georeferencing of route rows.

Conventions in every format: gimbal pitch = the route's `pitch_deg` (0 horizontal, -90 down) clamped only
to the camera's gimbal limits (clamped views are counted in the report); heading = the route's yaw turned
into a true heading by `LocalGeoref.true_heading` (clockwise from north; [0, 360) in MAVLink waypoints,
(-180, 180] where a format requires it: gimbal yaw, DJI waypointHeadingAngle). Heights are relative to
the take-off point (home); the planned home position is home's georef altitude.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pandas as pd
import pyproj
from pymavlink import mavutil

from semplan_ops.core.errors import InfeasiblePlanError
from semplan_ops.core.geodesy import LocalGeoref
from semplan_ops.core.params import CameraParams, MissionParams
from semplan_ops.route.rows import ROUTE_COLUMNS

ML = mavutil.mavlink
#: WGS84 ellipsoid for ground distances.
GEOD = pyproj.Geod(ellps="WGS84")

#: route.parquet columns the exporter needs (all but leg_energy_j).
ROUTE_INPUT_COLUMNS = tuple(c for c in ROUTE_COLUMNS if c != "leg_energy_j")
#: Optional route columns and the value an absent column means: `capture`, `strip_id`, `speed_m_s` (the
#: speed of the leg arriving at the row; NaN = the cruise speed) from the route stage (PLAN.md), and the
#: view's target point (LOCAL m; the flight_mission asset joins them from the views).
ROUTE_OPTIONAL_COLUMNS = {"capture": "stop", "strip_id": -1, "speed_m_s": np.nan, "target_x": np.nan,
                          "target_y": np.nan, "target_z": np.nan}

#: Mission item budget per file when `[mission] max_mission_items = 0`: ArduPilot boards without an SD
#: card store about 700 items, PX4 about 500.
AUTOPILOT_ITEM_BUDGET = {"ardupilot": 700, "px4": 500}
#: QGC plan firmwareType per autopilot (MAV_AUTOPILOT_ARDUPILOTMEGA, MAV_AUTOPILOT_PX4).
FIRMWARE_TYPE = {"ardupilot": ML.MAV_AUTOPILOT_ARDUPILOTMEGA, "px4": ML.MAV_AUTOPILOT_PX4}
VEHICLE_TYPE = ML.MAV_TYPE_QUADROTOR
GIMBAL_COMMAND = ML.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW
CAPTURE_COMMAND = ML.MAV_CMD_IMAGE_START_CAPTURE
TRIGGER_COMMAND = ML.MAV_CMD_DO_SET_CAM_TRIGG_DIST
ROI_COMMAND = ML.MAV_CMD_DO_SET_ROI_LOCATION

#: A target closer than this (m, horizontally) to its view is (nearly) below it: the ROI goes ahead instead.
ROI_MIN_OFFSET_M = 1.0
#: Horizontal distance (m) of the ROI ahead of a view along its heading when the target is not usable.
ROI_NEAR_M = 5.0
#: Relative shortening of a strip's trigger spacing (see `trigger_spacing`): covers the 1 mm rounding of
#: written coordinates; a strip of up to 1000 views still counts exactly its views.
TRIGGER_SPACING_SLACK = 1e-3


@dataclass(frozen=True)
class MissionFormat:
    """A mission file format (listed in `registry`). suffix: file name suffix of a per-part format
    (`<stem>.<suffix>`) or the whole file name of a per-plan format; app: the application that opens it;
    write: per part `write(MissionPart) -> (bytes, n_images)`; per plan the module's own signature."""

    suffix: str
    app: str
    write: Callable


@dataclass(frozen=True)
class MissionPart:
    """One mission file set (a sortie, or a part of a sortie split to fit the item budget), as every
    per-part writer sees it.

    rows: the part's route rows with the `georeferenced` columns plus `run` (`distance_runs`), transfer
    rows included; items: its MAVLink mission items (`waypoints.mission_items`, item 0 = home); home: (3,)
    LOCAL take-off point, m; home_wgs: (lat, lon, alt AMSL); fence: inclusion polygons [[[lat, lon], ...]]
    (empty = no fence); speed_m_s: cruise speed, m/s; photo_stop_s: hover at a photo stop, s (the first
    settle_s of it before the shot); created_ms: WPML create time (ms since the epoch).
    """

    rows: pd.DataFrame
    items: list
    home: np.ndarray
    home_wgs: tuple
    fence: list
    params: MissionParams
    speed_m_s: float
    photo_stop_s: float
    created_ms: int = 0


def route_rows(route: pd.DataFrame) -> pd.DataFrame:
    """Validated copy of the route columns (optional ones filled with their defaults), in flight order."""
    missing = [c for c in ROUTE_INPUT_COLUMNS if c not in route.columns]
    if missing:
        raise InfeasiblePlanError(f"route table lacks columns {missing}; expected the route.parquet columns "
                                  f"{list(ROUTE_INPUT_COLUMNS)}")
    cols = list(ROUTE_INPUT_COLUMNS) + [c for c in ROUTE_OPTIONAL_COLUMNS if c in route.columns]
    rows = route[cols].sort_values("order", kind="stable").reset_index(drop=True)
    for c, default in ROUTE_OPTIONAL_COLUMNS.items():
        if c not in rows:
            rows[c] = default
    rows["capture"] = rows["capture"].fillna("stop").astype(str)
    bad_capture = sorted(set(rows["capture"]) - {"stop", "distance"})
    if bad_capture:
        raise InfeasiblePlanError(f"route column capture has values {bad_capture}; allowed: 'stop', 'distance'")
    rows["strip_id"] = rows["strip_id"].fillna(-1).astype(np.int64)
    rows["speed_m_s"] = rows["speed_m_s"].astype(np.float64)
    bad_speed = rows["speed_m_s"].to_numpy() <= 0
    if bad_speed.any():
        raise InfeasiblePlanError(f"route rows with order {rows['order'].to_numpy()[bad_speed][:5].tolist()} have "
                                  "speed_m_s <= 0; give a positive leg speed (NaN = the cruise speed)")
    xyz = rows[["x", "y", "z"]].to_numpy(np.float64)
    if not np.isfinite(xyz).all():
        bad = rows["order"].to_numpy()[~np.isfinite(xyz).all(axis=1)][:5].tolist()
        raise InfeasiblePlanError(f"route rows with order {bad} have non-finite x, y or z")
    return rows


def leg_speeds(rows: pd.DataFrame, cruise_m_s: float) -> np.ndarray:
    """(N,) float speed (m/s) of the leg arriving at each row: its `speed_m_s`, the cruise speed where NaN."""
    v = rows["speed_m_s"].to_numpy(np.float64)
    return np.where(np.isfinite(v), v, float(cruise_m_s))


def item_budget(params: MissionParams) -> int:
    """Mission items one file may hold: `[mission] max_mission_items`, or the autopilot's when 0."""
    return params.max_mission_items or AUTOPILOT_ITEM_BUDGET[params.autopilot]


def distance_runs(rows: pd.DataFrame) -> np.ndarray:
    """(N,) int64 strip run per route row: rows of one distance-triggered strip share a run number >= 0
    (consecutive photo rows with capture = 'distance' and one strip_id, at least 2 of them); every other
    row is -1 (a lone 'distance' row is photographed as a stop)."""
    n = len(rows)
    dist = (rows["capture"].to_numpy() == "distance") & (rows["view_id"].to_numpy() >= 0)
    sid = rows["strip_id"].to_numpy(np.int64)
    same = np.zeros(n, dtype=bool)
    same[1:] = dist[1:] & dist[:-1] & (sid[1:] == sid[:-1])
    start = dist & ~same
    run = np.where(dist, np.cumsum(start) - 1, -1)
    if not dist.any():
        return np.full(n, -1, dtype=np.int64)
    sizes = np.bincount(run[run >= 0])
    return np.where((run >= 0) & (sizes[np.maximum(run, 0)] >= 2), run, -1).astype(np.int64)


def run_end(run: np.ndarray, i: int) -> int:
    """Index of the last row of the distance strip run[i] (>= 0) that starts at or contains row i."""
    j = i
    while j + 1 < len(run) and run[j + 1] == run[i]:
        j += 1
    return j


def trigger_spacing(lat, lon, alt, n_views: int) -> tuple[float, float]:
    """(spacing, length) in m of a distance-triggered strip of n_views >= 2 views flown through the (P,)
    points lat, lon (degrees) and alt (m, any common datum), P >= 2: exactly the positions the written file
    sends the vehicle through from the strip's first trigger to its end (the strip's rows for MAVLink, its
    placemarks for DJI WPML, where rows < 0.5 m apart share one placemark). length = that path on the
    WGS84 ellipsoid (what the vehicle measures; a map grid's scale differs by up to ~1e-3); spacing =
    length / (n_views - 1), the mean distance between the views along the flown path (PLAN.md), shortened
    by `TRIGGER_SPACING_SLACK` so that the camera's count 1 + floor(length / spacing) (one photo at the
    start, one per spacing flown) is exactly n_views despite the rounding of written coordinates."""
    lat, lon, alt = (np.asarray(v, dtype=np.float64) for v in (lat, lon, alt))
    _, _, horizontal = GEOD.inv(lon[:-1], lat[:-1], lon[1:], lat[1:])
    length = float(np.hypot(horizontal, np.diff(alt)).sum())
    if not (n_views >= 2 and length > 0):
        raise InfeasiblePlanError(f"a distance-triggered strip of {n_views} views over {length:.3f} m has no "
                                  "trigger spacing: it needs >= 2 views on a path of positive length")
    return length / (n_views - 1) * (1.0 - TRIGGER_SPACING_SLACK), length


def strip_photos(length_m: float, spacing_m: float, at_start: bool = True) -> int:
    """Photos a distance trigger takes over a flown path of length_m at spacing_m (> 0): one at the start
    (when at_start) and one per full spacing flown; 1e-9 m absorbs float noise of an exact multiple."""
    return int(at_start) + int(math.floor(length_m / spacing_m + 1e-9))


def transfer_row(row: pd.DataFrame, z: float) -> pd.DataFrame:
    """A transfer row (transit, view_id -1, not a photo) above the given one-row frame at height z (LOCAL m)."""
    out = row.copy()
    out["view_id"] = -1
    out["capture"] = "stop"
    out["strip_id"] = -1
    out["run"] = -1
    out["speed_m_s"] = np.nan
    out["z"] = z
    for c in ("target_x", "target_y", "target_z"):
        out[c] = np.nan
    return out


def georeferenced(rows: pd.DataFrame, georef: LocalGeoref, camera: CameraParams, home_alt: float) -> pd.DataFrame:
    """rows plus lat, lon, alt_amsl, rel_alt (m above home), heading_deg (true), gimbal_pitch_deg (clamped)
    and the region of interest each photo row aims at: roi_x, roi_y, roi_z (LOCAL m) and roi_lat,
    roi_lon, roi_rel_alt. The ROI is the view's target when it lies at least `ROI_MIN_OFFSET_M` away
    horizontally; for a view looking (nearly) straight down, or without a target, it is the point
    `ROI_NEAR_M` ahead along the view's heading at the target's (else the view's) height, so that a
    vehicle turning to face the ROI takes the view's heading. Transit rows have NaN ROI."""
    rows = rows.reset_index(drop=True).copy()
    xyz = rows[["x", "y", "z"]].to_numpy(np.float64)
    lat, lon, alt = georef.to_wgs84(xyz)
    rows["lat"], rows["lon"], rows["alt_amsl"] = lat, lon, alt
    rows["rel_alt"] = alt - home_alt
    yaw = rows["yaw_deg"].to_numpy(np.float64)
    rows["heading_deg"] = georef.true_heading(xyz, yaw)
    rows["gimbal_pitch_deg"] = np.clip(rows["pitch_deg"].to_numpy(np.float64), camera.gimbal_pitch_min_deg,
                                       camera.gimbal_pitch_max_deg)
    target = rows[["target_x", "target_y", "target_z"]].to_numpy(np.float64)
    has_target = np.isfinite(target).all(axis=1)
    offset = np.linalg.norm(np.where(has_target[:, None], target[:, :2] - xyz[:, :2], 0.0), axis=1)
    use_target = has_target & (offset >= ROI_MIN_OFFSET_M)
    y = np.radians(np.nan_to_num(yaw))
    ahead = xyz + ROI_NEAR_M * np.column_stack([np.sin(y), np.cos(y), np.zeros(len(y))])
    ahead[:, 2] = np.where(has_target, target[:, 2], xyz[:, 2])
    roi = np.where(use_target[:, None], target, ahead)
    roi[rows["view_id"].to_numpy() < 0] = np.nan
    rows["roi_x"], rows["roi_y"], rows["roi_z"] = roi[:, 0], roi[:, 1], roi[:, 2]
    ok = np.isfinite(roi).all(axis=1)
    r_lat, r_lon, r_alt = np.full(len(rows), np.nan), np.full(len(rows), np.nan), np.full(len(rows), np.nan)
    if ok.any():
        r_lat[ok], r_lon[ok], r_alt[ok] = georef.to_wgs84(roi[ok])
    rows["roi_lat"], rows["roi_lon"], rows["roi_rel_alt"] = r_lat, r_lon, r_alt - home_alt
    return rows


def wrap180(deg: float) -> float:
    """Angle in degrees wrapped to (-180, 180]; NaN stays NaN."""
    w = math.fmod(deg, 360.0)
    if w > 180.0:
        w -= 360.0
    elif w <= -180.0:
        w += 360.0
    return w

