"""Flight mission export: every mission file of a route, one writer module per format (`registry`).

Input is the `route.parquet` table (DESIGN.md; LOCAL x, y, z; `view_id = -1` rows are transit waypoints)
and a `LocalGeoref`. `build_missions` builds every file in memory (name -> bytes) so the Dagster layer
stores them as it likes; `write_missions` is the only function here that touches the file system.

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

import os
import tempfile
from pathlib import Path

import numpy as np
import pandas as pd

from semplan_ops.core.errors import InfeasiblePlanError
from semplan_ops.core.geodesy import LocalGeoref
from semplan_ops.core.params import CameraParams, MissionParams, RouteParams
from semplan_ops.mission.common import (FIRMWARE_TYPE, GIMBAL_COMMAND, HOME_TOLERANCE_M, MissionPart,
                                        georeferenced, route_rows, split_sortie)
from semplan_ops.mission.qgc_plan import geofence
from semplan_ops.mission.registry import PART_FORMATS, PLAN_FORMATS
from semplan_ops.mission.waypoints import mission_items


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
    rows = route_rows(route)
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
    fence = geofence(site_polygon_local, params, georef, home) if params.geofence else []
    sorties = np.unique(rows["sortie"].to_numpy())
    files: dict[str, bytes] = {}
    captures = {f.suffix: 0 for f in PART_FORMATS}
    parts_per_sortie: dict[int, int] = {}
    stems_per_sortie: dict[int, list[str]] = {}
    for k, s in enumerate(sorties, start=1):
        parts = split_sortie(rows[rows["sortie"].to_numpy() == s], params.max_waypoints_per_file)
        parts_per_sortie[k] = len(parts)
        stems_per_sortie[k] = []
        for p, part in enumerate(parts, start=1):
            chunk = georeferenced(part, georef, camera, h_alt)
            stem = "mission" + (f"_s{k}" if len(sorties) > 1 else "") + (f"_part{p}" if len(parts) > 1 else "")
            stems_per_sortie[k].append(stem)
            items = mission_items(chunk, home_wgs, params, speed_m_s, photo_stop_s)
            mission_part = MissionPart(chunk, items, home, home_wgs, fence, params, speed_m_s, photo_stop_s, created_ms)
            for fmt in PART_FORMATS:
                files[f"{stem}.{fmt.suffix}"], n_cap = fmt.write(mission_part)
                captures[fmt.suffix] += n_cap
    rows = georeferenced(rows, georef, camera, h_alt)
    for fmt in PLAN_FORMATS:
        files[fmt.suffix] = fmt.write(rows, home_wgs, stems_per_sortie, sorties, params.rtl_at_end).encode()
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

