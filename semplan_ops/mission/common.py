"""Shared pieces of the mission writers: the route input columns, MAVLink constants, georeferencing of
route rows, and the split of a long sortie into file parts.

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
from pymavlink import mavutil

from semplan_ops.core.errors import InfeasiblePlanError
from semplan_ops.core.geodesy import LocalGeoref
from semplan_ops.core.params import CameraParams, MissionParams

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


@dataclass(frozen=True)
class MissionFormat:
    """A mission file format (listed in `registry`). suffix: file name suffix of a per-part format
    (`<stem>.<suffix>`) or the whole file name of a per-plan format; app: the application that opens it;
    write: per part `write(MissionPart) -> (bytes, n_capture_items)`; per plan the module's signature."""

    suffix: str
    app: str
    write: Callable


@dataclass(frozen=True)
class MissionPart:
    """One mission file set (a sortie, or a part of a split sortie) as every per-part writer sees it.

    rows: the part's georeferenced route rows (`georeferenced` columns); items: its MAVLink mission items
    (`waypoints.mission_items`, item 0 = home); home: (3,) LOCAL take-off point, m; home_wgs: (lat, lon,
    alt AMSL); fence: inclusion polygons [[[lat, lon], ...]]; speed_m_s: cruise speed, m/s; photo_stop_s:
    hold at photo waypoints, s; created_ms: WPML create time (ms since the epoch).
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
            pieces.insert(0, transfer_row(part.iloc[[0]], z_transit))
        if i < len(bounds) - 1:
            pieces.append(transfer_row(part.iloc[[-1]], z_transit))
        parts.append(pd.concat(pieces, ignore_index=True))
    return parts


def transfer_row(row: pd.DataFrame, z: float) -> pd.DataFrame:
    """A transit row (view_id -1) above the given one-row frame at height z (LOCAL m), same angles."""
    out = row.copy()
    out["view_id"] = -1
    out["z"] = z
    return out


def georeferenced(rows: pd.DataFrame, georef: LocalGeoref, camera: CameraParams, home_alt: float) -> pd.DataFrame:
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


def wrap180(deg: float) -> float:
    """Angle in degrees wrapped to (-180, 180]; NaN stays NaN."""
    w = math.fmod(deg, 360.0)
    if w > 180.0:
        w -= 360.0
    elif w <= -180.0:
        w += 360.0
    return w

