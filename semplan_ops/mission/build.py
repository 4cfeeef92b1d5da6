"""Flight mission export: every mission file of a route, one writer module per format (`registry`).

Input is the `route.parquet` table (DESIGN.md; LOCAL x, y, z; `view_id = -1` rows are transit waypoints;
optional `capture`, `strip_id`, `target_x/y/z`) and a `LocalGeoref`. `build_missions` builds every file
in memory (name -> bytes); the Dagster layer stores and exports them.

Route rows that coincide with home (the route stage ends every sortie with a row at home) are not
written: every file ends with a land at home instead.

Files: `mission.*` for a one-sortie plan, `mission_s<k>.*` (k = 1, 2, ... in sortie order) otherwise.
A sortie whose MAVLink items exceed the item budget (`common.item_budget`: `[mission] max_mission_items`,
or ArduPilot 700 / PX4 500) is split by items into consecutive parts (`split_by_items`), named
`<stem>_part<p>.*` (p = 1, 2, ...), e.g. `mission_part1.plan`, `mission_s2_part3.kmz`, flown in order.
Every part is a complete flight that starts and ends safely: take-off, a transfer waypoint at the
sortie's highest route height above the part's first row (parts after the first), its rows, a transfer
waypoint at that height above its last row (parts before the last), and a land at home (the vehicle
flies home at that height, then descends). Cuts fall between distance-triggered strips where possible.
The `.plan` inclusion fence: without `[mission] fence_polygon` it is drawn around each file's route
(`qgc_plan.route_fence`), every waypoint `[mission] fence_margin_m` inside it; with one, the user's fence
wins: it is written as given and a route that does not stay fence_margin_m inside it is refused
(`qgc_plan.user_fence`), since the planner cannot move views at this stage.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from semplan_ops.core.errors import InfeasiblePlanError, ParameterError
from semplan_ops.core.geodesy import LocalGeoref
from semplan_ops.core.params import CameraParams, MissionParams, RouteParams
from semplan_ops.mission.common import (FIRMWARE_TYPE, GIMBAL_COMMAND, MissionPart,
                                        distance_runs, georeferenced, item_budget, route_rows, transfer_row)
from semplan_ops.mission.qgc_plan import route_fence, user_fence
from semplan_ops.mission.registry import PART_FORMATS, PLAN_FORMATS
from semplan_ops.mission.waypoints import PART_OVERHEAD_ITEMS, mission_items, row_item_counts
from semplan_ops.mission.wpml import placemark_groups
from semplan_ops.route.rows import landing_rows


def build_missions(route: pd.DataFrame, home, georef: LocalGeoref, params: MissionParams = MissionParams(),
                   camera: CameraParams = CameraParams(), speed_m_s: float = RouteParams().speed_m_s, *,
                   photo_stop_s: float = RouteParams().photo_stop_s, created_ms: int = 0
                   ) -> tuple[dict[str, bytes], dict]:
    """All mission files of a route, in memory.

    route: the route.parquet table (columns `common.ROUTE_INPUT_COLUMNS`, optional
    `common.ROUTE_OPTIONAL_COLUMNS`; LOCAL x, y, z in m; pitch_deg, yaw_deg in degrees, DESIGN.md
    convention; sortie numbers, any integers, written in ascending order). home: (3,) LOCAL take-off point,
    m. speed_m_s: cruise speed, m/s (DJI files cap it at 15 m/s). photo_stop_s: hover at a photo stop, s
    ([route] photo_stop_s, as the energy model charges it): `[mission] settle_s` of it before the shot, the
    rest after. created_ms: WPML create/update time (ms since the epoch; 0 keeps the output deterministic).

    Returns (files, report): files maps a file name (see the module docstring) to its bytes; report has
    n_views, n_transit, n_distance_strips, n_capture_items (images per format), n_pitch_clamped, files,
    items_per_file, item_budget, autopilot, parts_per_sortie, split_sorties, n_home_rows_dropped,
    n_dji_merged_rows, firmware_type, gimbal_command, fence_margin_m.
    """
    rows = route_rows(route)
    home = np.asarray(home, dtype=np.float64).reshape(-1)
    if home.shape != (3,) or not np.isfinite(home).all():
        raise InfeasiblePlanError(f"home point must be 3 finite LOCAL coordinates (x, y, z), got {home.tolist()}")
    if not speed_m_s > 0:
        raise InfeasiblePlanError(f"speed_m_s = {speed_m_s}: the cruise speed must be > 0 m/s")

    at_home = landing_rows(rows[["x", "y", "z"]].to_numpy(np.float64), rows["sortie"].to_numpy(), home)
    n_dropped = int(at_home.sum())
    rows = rows[~at_home].reset_index(drop=True)
    if rows.empty:
        raise InfeasiblePlanError("the route has no waypoint away from home: nothing to fly")

    pitch = rows["pitch_deg"].to_numpy(np.float64)
    is_view = rows["view_id"].to_numpy() >= 0
    if (is_view & (rows["capture"].to_numpy() == "stop")).any() and not params.settle_s < photo_stop_s:
        raise ParameterError(f"[mission] settle_s = {params.settle_s} must be < [route] photo_stop_s = {photo_stop_s}: "
                             "a photo stop is the settle time, the shot, then the rest of the stop at rest; "
                             "lower settle_s or raise photo_stop_s")
    if not np.isfinite(pitch[is_view]).all():
        raise InfeasiblePlanError("route photo rows (view_id >= 0) need a finite pitch_deg; found NaN")
    gimbal = np.clip(pitch, camera.gimbal_pitch_min_deg, camera.gimbal_pitch_max_deg)
    n_clamped = int((is_view & (np.abs(gimbal - pitch) > 1e-9)).sum())

    h_lat, h_lon, h_alt = (float(v[0]) for v in georef.to_wgs84(home[None]))
    home_wgs = (h_lat, h_lon, h_alt)
    budget = item_budget(params)
    sorties = np.unique(rows["sortie"].to_numpy())
    files: dict[str, bytes] = {}
    captures = {f.suffix: 0 for f in PART_FORMATS}
    items_per_file: dict[str, int] = {}
    parts_per_sortie: dict[int, int] = {}
    stems_per_sortie: dict[int, list[str]] = {}
    n_strips = 0
    n_merged = 0
    for k, s in enumerate(sorties, start=1):
        sortie = rows[rows["sortie"].to_numpy() == s].reset_index(drop=True)
        sortie["run"] = distance_runs(sortie)
        n_strips += len(np.unique(sortie["run"][sortie["run"] >= 0]))
        made: dict[int, tuple] = {}

        def n_items(part: pd.DataFrame) -> int:
            # the items of each candidate part are made once and kept for the part that is written
            if id(part) not in made or made[id(part)][0] is not part:
                made[id(part)] = (part, *_part_items(part, georef, camera, home_wgs, speed_m_s, photo_stop_s, params))
            return len(made[id(part)][2])

        parts = split_by_items(sortie, budget, n_items)
        parts_per_sortie[k] = len(parts)
        stems_per_sortie[k] = []
        for p, part in enumerate(parts, start=1):
            n_items(part)
            _, chunk, items = made[id(part)]
            stem = "mission" + (f"_s{k}" if len(sorties) > 1 else "") + (f"_part{p}" if len(parts) > 1 else "")
            stems_per_sortie[k].append(stem)
            items_per_file[stem] = len(items)
            n_merged += sum(len(g) - 1 for g in placemark_groups(chunk[["x", "y", "z"]].to_numpy(np.float64)))
            fence = ([] if not params.geofence else
                     user_fence(chunk, home, params.fence_polygon, params.fence_margin_m, georef)
                     if params.fence_polygon else route_fence(chunk, home, params.fence_margin_m, georef))
            mission_part = MissionPart(chunk, items, home, home_wgs, fence, params, speed_m_s, photo_stop_s,
                                       created_ms)
            for fmt in PART_FORMATS:
                files[f"{stem}.{fmt.suffix}"], n_cap = fmt.write(mission_part)
                captures[fmt.suffix] += n_cap
    rows = georeferenced(rows, georef, camera, h_alt)
    for fmt in PLAN_FORMATS:
        files[fmt.suffix] = fmt.write(rows, home_wgs, stems_per_sortie, sorties).encode()
    report = {
        "n_views": int(is_view.sum()),
        "n_transit": int((~is_view).sum()),
        "n_distance_strips": int(n_strips),
        "n_capture_items": captures,
        "n_pitch_clamped": n_clamped,
        "files": sorted(files),
        "items_per_file": items_per_file,
        "item_budget": int(budget),
        "autopilot": params.autopilot,
        "parts_per_sortie": parts_per_sortie,
        "split_sorties": [k for k, n in parts_per_sortie.items() if n > 1],
        "n_home_rows_dropped": n_dropped,
        "n_dji_merged_rows": int(n_merged),
        "firmware_type": int(FIRMWARE_TYPE[params.autopilot]),
        "gimbal_command": int(GIMBAL_COMMAND),
        "fence_margin_m": float(params.fence_margin_m) if params.geofence else None,
    }
    return files, report


def _part_items(part: pd.DataFrame, georef: LocalGeoref, camera: CameraParams, home_wgs, speed_m_s: float,
                photo_stop_s: float, params: MissionParams) -> tuple[pd.DataFrame, list[tuple]]:
    """(georeferenced rows, MAVLink items) of one part's LOCAL rows."""
    chunk = georeferenced(part, georef, camera, home_wgs[2])
    items, _ = mission_items(chunk, home_wgs, speed_m_s, photo_stop_s, params.settle_s)
    return chunk, items


def split_by_items(rows: pd.DataFrame, budget: int, n_items) -> list[pd.DataFrame]:
    """One sortie's LOCAL route rows (with `run`) as consecutive parts whose MAVLink files hold at most
    budget items each (n_items(part) counts them exactly).

    A sortie that fits is one part, unchanged. Otherwise a part after the first starts with a transfer row
    (`common.transfer_row`) at the sortie's highest route height above its first row, a part before the
    last ends with one above its last row (the legs to and from home were not planned by the route stage;
    its detours clear the safety shell at that height). Each part takes as many rows as fit
    (`waypoints.row_item_counts` bounds them), cut before the row that would not fit, moved back to the end
    of a distance-triggered strip where one is cut (a strip longer than a whole part is cut inside: each
    piece gets its own trigger on/off, a lone view becomes a stop). Raises ParameterError when the budget
    cannot hold one photo per file.
    """
    if n_items(rows) <= budget:
        return [rows if rows.index.equals(pd.RangeIndex(len(rows))) else rows.reset_index(drop=True)]
    z_transit = float(rows["z"].max())
    counts = row_item_counts(rows)
    run = rows["run"].to_numpy()
    inside_strip = np.r_[False, (run[1:] >= 0) & (run[1:] == run[:-1])]  # a cut before row i splits a strip
    capacity = budget - PART_OVERHEAD_ITEMS - 2
    n = len(rows)
    parts = []
    start = 0
    while start < n:
        fit = int(np.searchsorted(np.cumsum(counts[start:]), capacity, side="right"))
        if fit == 0:
            raise ParameterError(f"[mission] max_mission_items: a file of at most {budget} items cannot hold one "
                                 f"photo ({PART_OVERHEAD_ITEMS + 2 + int(counts[start])} items with take-off, "
                                 "transfers and landing); raise it, or set 0 for the autopilot's budget")
        end = min(start + fit, n)
        if end < n:
            ok = np.flatnonzero(~inside_strip[start + 1:end + 1]) + start + 1
            end = int(ok[-1]) if len(ok) else end
        while True:
            part = _part(rows, start, end, z_transit)
            if n_items(part) <= budget or end - start <= 1:
                break
            end -= 1
        if n_items(part) > budget:
            raise ParameterError(f"[mission] max_mission_items = {budget}: route row {int(rows['order'].iloc[start])} "
                                 "does not fit in one file with its take-off, transfers and landing; raise it")
        parts.append(part)
        start = end
    return parts


def _part(rows: pd.DataFrame, start: int, end: int, z_transit: float) -> pd.DataFrame:
    """rows[start:end] with transfer rows where it does not begin or end the sortie; strip runs renumbered
    inside the part (`common.distance_runs`)."""
    pieces = [rows.iloc[start:end]]
    if start > 0:
        pieces.insert(0, transfer_row(rows.iloc[[start]], z_transit))
    if end < len(rows):
        pieces.append(transfer_row(rows.iloc[[end - 1]], z_transit))
    part = pd.concat(pieces, ignore_index=True)
    part["run"] = distance_runs(part)
    return part


def mission_files_markdown(report: dict) -> str:
    """Markdown table of the MAVLink files of a `build_missions` report: items against the budget."""
    lines = [f"| file | items (budget {report['item_budget']}, {report['autopilot']}) |", "|---|---|"]
    lines += [f"| {stem}.waypoints | {n} |" for stem, n in report["items_per_file"].items()]
    return "\n".join(lines)
