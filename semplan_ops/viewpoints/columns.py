"""The viewpoint table's columns (DESIGN.md `viewpoints.parquet`), in a module of their own so the
exporter reads them without importing the viewpoint planner (open3d, numba)."""

from __future__ import annotations

#: Internal viewpoint table (one row per photo), see the helpers' brief / DESIGN.md viewpoints.parquet.
VIEW_COLUMNS: tuple[str, ...] = (
    "view_id", "x", "y", "z", "pitch_deg", "yaw_deg", "target_x", "target_y", "target_z",
    "target_nx", "target_ny", "target_nz", "class", "kind", "gsd_m", "strip_id", "strip_order",
    "target_id", "building_id", "distance_m", "capture",
)
#: The viewpoints.parquet output columns (DESIGN.md): the internal table's first 16 and `capture`.
VIEWPOINT_OUTPUT_COLUMNS: tuple[str, ...] = (*VIEW_COLUMNS[:VIEW_COLUMNS.index("strip_id") + 1], "capture")
