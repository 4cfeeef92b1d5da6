"""The viewpoint table's columns (DESIGN.md `viewpoints.parquet`) and its `capture` modes, in a module of
their own so the exporter and the route read them without importing the viewpoint planner (open3d, numba)."""

from __future__ import annotations

import numpy as np

#: Internal viewpoint table (one row per photo), see the helpers' brief / DESIGN.md viewpoints.parquet.
VIEW_COLUMNS: tuple[str, ...] = (
    "view_id", "x", "y", "z", "pitch_deg", "yaw_deg", "target_x", "target_y", "target_z",
    "target_nx", "target_ny", "target_nz", "class", "kind", "gsd_m", "strip_id", "strip_order",
    "target_id", "building_id", "distance_m", "capture",
)
#: The viewpoints.parquet output columns (DESIGN.md): the internal table's first 16 and `capture`.
VIEWPOINT_OUTPUT_COLUMNS: tuple[str, ...] = (*VIEW_COLUMNS[:VIEW_COLUMNS.index("strip_id") + 1], "capture")
#: `capture` values: "stop" = hover, aim, shoot; "distance" = taken on the move inside a strip by a
#: distance trigger (DESIGN.md viewpoints.parquet). A table without the column is all "stop".
CAPTURE_STOP, CAPTURE_DISTANCE = "stop", "distance"
#: Internal column (`strip_gaps.cut_strips_at_stops`) of a stop flown inside a strip's gap: the strip id
#: of the piece before it, -1 off the strips' lines.
ON_STRIP_COLUMN = "on_strip"
#: Views of one strip within this of the strip's first pitch / yaw count as one fixed gimbal setting, deg.
_GIMBAL_FIXED_DEG = 0.5


def strip_capture(strip_id, pitch_deg, yaw_deg) -> np.ndarray:
    """Capture mode (N,) object of views: "distance" for the views of a strip (strip_id >= 0, >= 2 views)
    whose gimbal is fixed along it (every pitch and yaw within 0.5 deg of the strip's first), else "stop".
    strip_id (N,) int, pitch_deg (N,), yaw_deg (N,) degrees."""
    sid = np.asarray(strip_id, dtype=np.int64)
    pitch = np.asarray(pitch_deg, dtype=np.float64)
    yaw = np.asarray(yaw_deg, dtype=np.float64)
    out = np.full(len(sid), CAPTURE_STOP, dtype=object)
    on = np.flatnonzero(sid >= 0)
    if len(on) == 0:
        return out
    _, inv, count = np.unique(sid[on], return_inverse=True, return_counts=True)
    first = np.zeros(len(count), dtype=np.int64)
    first[inv[::-1]] = on[::-1]
    dyaw = np.abs((yaw[on] - yaw[first[inv]] + 180.0) % 360.0 - 180.0)
    off = (np.abs(pitch[on] - pitch[first[inv]]) > _GIMBAL_FIXED_DEG) | (dyaw > _GIMBAL_FIXED_DEG)
    bad = np.bincount(inv, weights=off, minlength=len(count)) > 0
    ok = (count >= 2) & ~bad
    out[on[ok[inv]]] = CAPTURE_DISTANCE
    return out
