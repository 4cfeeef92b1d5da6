"""MAVLink `QGC WPL 110` mission files (`<stem>.waypoints`), written with pymavlink.

Command sequence (MAVLink `.waypoints` and QGC `.plan` carry the same items; the `.plan` has no item 0
because QGC keeps the home position in `plannedHomePosition`):

    0  home                      MAV_CMD_NAV_WAYPOINT, MAV_FRAME_GLOBAL, altitude AMSL (ArduPilot layout)
    1  MAV_CMD_NAV_TAKEOFF       to the first waypoint's height above home, above home
    2  MAV_CMD_DO_CHANGE_SPEED   ground speed = route speed
    per photo row:
       MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW (1000)  param1 pitch, param2 heading (earth frame: flags =
                                 GIMBAL_MANAGER_FLAGS_YAW_LOCK in x), param3/4 rates 0 (ArduPilot takes
                                 zero rates as angle control), z = gimbal id 0 (primary)
       MAV_CMD_NAV_WAYPOINT      param1 hold = photo stop, param4 heading, MAV_FRAME_GLOBAL_RELATIVE_ALT
       MAV_CMD_IMAGE_START_CAPTURE (2000)  param3 = 1 image, param4 = capture sequence number (1-based)
    per transit row:             MAV_CMD_NAV_WAYPOINT only (no hold, no capture)
    end                          MAV_CMD_NAV_RETURN_TO_LAUNCH when [mission] rtl_at_end

Why this order: autopilots run the DO commands that follow a NAV command once that NAV command is done.
The gimbal command therefore sits *before* its waypoint (it turns the camera during the approach) and the
capture *after* it (it fires when the vehicle has reached the point and held for the photo stop).
DO_GIMBAL_MANAGER_PITCHYAW is chosen over DO_MOUNT_CONTROL because it is the current gimbal protocol v2
command in both ArduPilot (4.3+) and PX4, with an explicit earth-frame yaw. The `.plan` declares
firmwareType 3 (ArduPilot): the `.waypoints` layout with home as item 0 and every altitude relative to it
is ArduPilot's. ArduCopter yaws by its WP_YAW_BEHAVIOR setting and may ignore NAV_WAYPOINT param4; the
gimbal command's earth-frame yaw carries the heading as well.
"""

from __future__ import annotations

import pandas as pd
from pymavlink import mavwp

from semplan_ops.core.params import MissionParams
from semplan_ops.mission.common import CAPTURE_COMMAND, GIMBAL_COMMAND, ML, MissionFormat, MissionPart, wrap180


def mission_items(rows: pd.DataFrame, home_wgs, params: MissionParams, speed_m_s: float,
                  photo_stop_s: float) -> list[tuple]:
    """MAVLink mission items of one file: tuples (frame, command, p1, p2, p3, p4, x, y, z), item 0 = home.

    rows: route rows of the file with lat, lon, rel_alt (m above home), heading_deg, gimbal_pitch_deg
    columns; home_wgs: (lat, lon, alt AMSL). x, y are latitude/longitude degrees for global frames.
    """
    h_lat, h_lon, h_alt = home_wgs
    nan = float("nan")
    rel = ML.MAV_FRAME_GLOBAL_RELATIVE_ALT
    cmd = ML.MAV_FRAME_MISSION
    items = [
        (ML.MAV_FRAME_GLOBAL, ML.MAV_CMD_NAV_WAYPOINT, 0.0, 0.0, 0.0, 0.0, h_lat, h_lon, h_alt),
        (rel, ML.MAV_CMD_NAV_TAKEOFF, 0.0, 0.0, 0.0, nan, h_lat, h_lon, float(rows["rel_alt"].iloc[0])),
        (cmd, ML.MAV_CMD_DO_CHANGE_SPEED, 1.0, float(speed_m_s), -1.0, 0.0, 0.0, 0.0, 0.0),
    ]
    n_capture = 0
    for r in rows.itertuples(index=False):
        heading = float(r.heading_deg)
        wp = (rel, ML.MAV_CMD_NAV_WAYPOINT, 0.0, 0.0, 0.0, heading, float(r.lat), float(r.lon), float(r.rel_alt))
        if r.view_id < 0:
            items.append(wp)
            continue
        n_capture += 1
        items.append((cmd, GIMBAL_COMMAND, float(r.gimbal_pitch_deg), wrap180(heading), 0.0, 0.0,
                      float(ML.GIMBAL_MANAGER_FLAGS_YAW_LOCK), 0.0, 0.0))
        items.append((wp[0], wp[1], float(photo_stop_s)) + wp[3:])
        items.append((cmd, CAPTURE_COMMAND, 0.0, 0.0, 1.0, float(n_capture), 0.0, 0.0, 0.0))
    if params.rtl_at_end:
        items.append((cmd, ML.MAV_CMD_NAV_RETURN_TO_LAUNCH, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
    return items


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
    """The part's `.waypoints` bytes and its number of capture items."""
    return waypoints_text(part.items).encode(), sum(1 for it in part.items if it[1] == CAPTURE_COMMAND)


FORMAT = MissionFormat("waypoints", "Mission Planner, QGroundControl (MAVLink QGC WPL 110)", part_file)
