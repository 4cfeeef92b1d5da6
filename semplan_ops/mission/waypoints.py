"""MAVLink `QGC WPL 110` mission files (`<stem>.waypoints`), written with pymavlink.

Command sequence (MAVLink `.waypoints` and QGC `.plan` carry the same items; the `.plan` has no item 0
because QGC keeps the home position in `plannedHomePosition`). Navigation items use
MAV_FRAME_GLOBAL_RELATIVE_ALT (altitude above home); DO items MAV_FRAME_MISSION.

    0  home                      MAV_CMD_NAV_WAYPOINT, MAV_FRAME_GLOBAL, altitude AMSL (ArduPilot layout)
    1  MAV_CMD_NAV_TAKEOFF       to the part's first waypoint height, above home
    2  MAV_CMD_DO_CHANGE_SPEED   ground speed = route speed
    before a row whose leg speed differs from the current one (a strip's speed, then back to cruise):
                                 MAV_CMD_DO_CHANGE_SPEED (param2 m/s)
    per transit row:             MAV_CMD_NAV_WAYPOINT (no hold)
    per `stop` photo (5 items):
       MAV_CMD_DO_SET_ROI_LOCATION   the view's target (or a point ahead along its heading, see
                                     `common.georeferenced`): the vehicle (or a panning gimbal) faces it
       MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW  param1 pitch, param2 heading (earth frame: flags =
                                     GIMBAL_MANAGER_FLAGS_YAW_LOCK in x), rates 0, gimbal id 0 (primary)
       MAV_CMD_NAV_WAYPOINT          param1 hold = [mission] settle_s: arrive, let gimbal and airframe settle
       MAV_CMD_IMAGE_START_CAPTURE   param3 = 1 image, param4 = capture sequence number (1-based)
       MAV_CMD_NAV_DELAY             param1 = photo_stop_s - settle_s (>= MIN_REST_S): at rest for the shot
    per distance-triggered strip of n views (n + 5 items, PLAN.md / DESIGN.md):
       ROI + GIMBAL of its first view, NAV_WAYPOINT (first view, hold settle_s),
       MAV_CMD_DO_SET_CAM_TRIGG_DIST (param1 spacing m, param3 = 1: one photo at once), then per further
       view [ROI when it changes] + NAV_WAYPOINT (no hold), the last with hold settle_s (the vehicle reaches
       the strip's end before the trigger stops), MAV_CMD_DO_SET_CAM_TRIGG_DIST(0)
    end                          MAV_CMD_DO_SET_ROI_NONE, MAV_CMD_NAV_LAND at home (lat, lon of home)

Why this order: autopilots start the DO commands that follow a NAV command when that NAV command is
done, together with the next NAV command. The ROI and gimbal commands therefore sit *before* their
waypoint (camera and heading turn during the approach), the capture *after* a waypoint whose hold covers
the settle time, and the next NAV command is a NAV_DELAY, so the vehicle is still at rest while the shutter
fires (no shutter-lag blur, no gimbal command of the next view in flight). ArduCopter ignores
NAV_WAYPOINT param4 (its yaw follows WP_YAW_BEHAVIOR) but keeps a ROI across waypoints, so the heading is
aimed by the ROI; the gimbal command's earth-frame yaw carries it for a gimbal that pans. The mission
ends with a land at home: NAV_LAND flies to home at the current height and descends there (an RTL would
first climb to RTL_ALT). DO_GIMBAL_MANAGER_PITCHYAW is the gimbal protocol v2 command of ArduPilot
(4.3+) and PX4.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
from pymavlink import mavwp

from semplan_ops.mission.common import (CAPTURE_COMMAND, GIMBAL_COMMAND, ML, ROI_COMMAND, TRIGGER_COMMAND,
                                        MissionFormat, MissionPart, leg_speeds, run_end, trigger_spacing,
                                        wrap180)

REL = ML.MAV_FRAME_GLOBAL_RELATIVE_ALT
CMD = ML.MAV_FRAME_MISSION
#: Items of a part besides its rows' own: home, take-off, speed, ROI none, land.
PART_OVERHEAD_ITEMS = 5
#: Items of one stop photo (ROI, gimbal, waypoint, capture, delay).
STOP_ITEMS = 5
#: A gimbal pitch change (deg) along a strip that gets its own gimbal command.
_PITCH_STEP_DEG = 0.5
#: Shortest rest (s) after a capture trigger, for a lone view of a distance strip taken as a stop on a route
#: without photo stops (photo_stop_s - settle_s otherwise).
MIN_REST_S = 0.5
#: A leg speed change (m/s) that gets its own DO_CHANGE_SPEED.
_SPEED_STEP_M_S = 0.01


def mission_items(rows: pd.DataFrame, home_wgs, speed_m_s: float, photo_stop_s: float,
                  settle_s: float) -> tuple[list[tuple], int]:
    """MAVLink mission items of one file: tuples (frame, command, p1, p2, p3, p4, x, y, z), item 0 = home.

    rows: the part's route rows with the `common.georeferenced` columns and `run` (`common.distance_runs`
    numbering, -1 = not in a strip); home_wgs: (lat, lon, alt AMSL). x, y are latitude/longitude degrees
    for global frames. photo_stop_s: hover at a stop (s), of which settle_s (s) before the shot.
    Returns (items, n_images): n_images = captures of stop views + views of the distance strips.
    """
    h_lat, h_lon, h_alt = home_wgs
    items = [
        (ML.MAV_FRAME_GLOBAL, ML.MAV_CMD_NAV_WAYPOINT, 0.0, 0.0, 0.0, 0.0, h_lat, h_lon, h_alt),
        (REL, ML.MAV_CMD_NAV_TAKEOFF, 0.0, 0.0, 0.0, math.nan, h_lat, h_lon, float(rows["rel_alt"].iloc[0])),
        (CMD, ML.MAV_CMD_DO_CHANGE_SPEED, 1.0, float(speed_m_s), -1.0, 0.0, 0.0, 0.0, 0.0),
    ]
    n_capture = 0
    n_images = 0
    run = rows["run"].to_numpy()
    speed = leg_speeds(rows, speed_m_s)
    current = [float(speed_m_s)]

    def set_speed(k: int) -> None:
        if abs(speed[k] - current[0]) > _SPEED_STEP_M_S:
            items.append((CMD, ML.MAV_CMD_DO_CHANGE_SPEED, 1.0, float(speed[k]), -1.0, 0.0, 0.0, 0.0, 0.0))
            current[0] = float(speed[k])

    recs = list(rows.itertuples(index=False))
    i = 0
    while i < len(recs):
        r = recs[i]
        set_speed(i)
        if r.view_id < 0:
            items.append(_nav(r, 0.0))
            i += 1
            continue
        if run[i] < 0:
            n_capture += 1
            n_images += 1
            items += [_roi(r), _gimbal(r), _nav(r, settle_s),
                      (CMD, CAPTURE_COMMAND, 0.0, 0.0, 1.0, float(n_capture), 0.0, 0.0, 0.0),
                      (CMD, ML.MAV_CMD_NAV_DELAY, max(float(photo_stop_s - settle_s), MIN_REST_S), -1.0, -1.0, -1.0,
                       0.0, 0.0, 0.0)]
            i += 1
            continue
        j = run_end(run, i)
        strip = rows.iloc[i:j + 1]  # one NAV_WAYPOINT per strip row: the path flown while the trigger is on
        spacing, _ = trigger_spacing(strip["lat"], strip["lon"], strip["alt_amsl"], j - i + 1)
        n_images += j - i + 1
        items += [_roi(r), _gimbal(r), _nav(r, settle_s), (CMD, TRIGGER_COMMAND, spacing, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0)]
        pitch = r.gimbal_pitch_deg
        for k in range(i + 1, j + 1):
            q, prev = recs[k], recs[k - 1]
            set_speed(k)
            if (q.roi_lat, q.roi_lon, q.roi_rel_alt) != (prev.roi_lat, prev.roi_lon, prev.roi_rel_alt):
                items.append(_roi(q))
            if abs(q.gimbal_pitch_deg - pitch) > _PITCH_STEP_DEG:
                items.append(_gimbal(q))
                pitch = q.gimbal_pitch_deg
            items.append(_nav(q, settle_s if k == j else 0.0))
        items.append((CMD, TRIGGER_COMMAND, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
        i = j + 1
    items += [(CMD, ML.MAV_CMD_DO_SET_ROI_NONE, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
              (REL, ML.MAV_CMD_NAV_LAND, 0.0, 0.0, 0.0, math.nan, h_lat, h_lon, 0.0)]
    return items, n_images


def row_item_counts(rows: pd.DataFrame) -> np.ndarray:
    """(N,) int mission items each route row adds (`mission_items`, ROI/gimbal repeats along a strip counted
    as if every strip row needed them, a speed change wherever the leg speed changes: an upper bound used
    to cut a sortie into parts)."""
    run = rows["run"].to_numpy()
    is_view = rows["view_id"].to_numpy() >= 0
    first = (run >= 0) & np.r_[True, run[1:] != run[:-1]]
    last = (run >= 0) & np.r_[run[:-1] != run[1:], True]
    counts = np.where(~is_view, 1, np.where(run < 0, STOP_ITEMS, 3))
    v = rows["speed_m_s"].to_numpy(np.float64)
    change = ~np.isclose(np.r_[np.nan, v[:-1]], v, equal_nan=True) | (np.arange(len(v)) == 0)
    return counts + np.where(first, 1, 0) + np.where(last, 1, 0) + change.astype(int)


def _nav(r, hold_s: float) -> tuple:
    return (REL, ML.MAV_CMD_NAV_WAYPOINT, float(hold_s), 0.0, 0.0, float(r.heading_deg), float(r.lat),
            float(r.lon), float(r.rel_alt))


def _roi(r) -> tuple:
    """DO_SET_ROI_LOCATION (param1 gimbal device 0 = all) at the row's ROI, altitude above home."""
    return (REL, ROI_COMMAND, 0.0, 0.0, 0.0, 0.0, float(r.roi_lat), float(r.roi_lon), float(r.roi_rel_alt))


def _gimbal(r) -> tuple:
    return (CMD, GIMBAL_COMMAND, float(r.gimbal_pitch_deg), wrap180(float(r.heading_deg)), 0.0, 0.0,
            float(ML.GIMBAL_MANAGER_FLAGS_YAW_LOCK), 0.0, 0.0)


def waypoint_loader(items: list[tuple]) -> mavwp.MAVWPLoader:
    """pymavlink MAVWPLoader holding the items as MISSION_ITEM messages (item 0 current, all autocontinue)."""
    loader = mavwp.MAVWPLoader()
    for i, (frame, command, p1, p2, p3, p4, x, y, z) in enumerate(items):
        loader.add(ML.MAVLink_mission_item_message(0, 0, i, frame, command, int(i == 0), 1,
                                                    p1, p2, p3, p4, x, y, z))
    return loader


def waypoints_text(items: list[tuple]) -> str:
    """`QGC WPL 110` text of the items, as pymavlink's MAVWPLoader.save writes it.

    The one difference: latitude/longitude (x, y) get 8 decimals (1 mm) instead of save's 6 (11 cm),
    which would be coarser than MISSION_ITEM_INT's 1e-7 degrees and the 1 cm geo-reference contract.
    MAVWPLoader.load reads the text back unchanged.
    """
    lines = ["QGC WPL 110"]
    for w in waypoint_loader(items).wpoints:
        lines.append("%u\t%u\t%u\t%u\t%f\t%f\t%f\t%f\t%.8f\t%.8f\t%f\t%u" % (
            w.seq, w.current, w.frame, w.command, w.param1, w.param2, w.param3, w.param4,
            w.x, w.y, w.z, w.autocontinue))
    return "\n".join(lines) + "\n"


def part_file(part: MissionPart) -> tuple[bytes, int]:
    """The part's `.waypoints` bytes and its number of images (stop captures + strip views)."""
    n_images = sum(1 for it in part.items if it[1] == CAPTURE_COMMAND) + _strip_views(part.rows)
    return waypoints_text(part.items).encode(), n_images


def _strip_views(rows: pd.DataFrame) -> int:
    return int((rows["run"].to_numpy() >= 0).sum())


FORMAT = MissionFormat("waypoints", "Mission Planner or QGroundControl (MAVLink QGC WPL 110)", part_file)
