"""The mission file formats: one writer module per format, listed here.

Adding a format = one new module with a `FORMAT` (a `common.MissionFormat`) + one entry in `PART_FORMATS`
(files written per sortie part, `<stem>.<suffix>`, from a `common.MissionPart`) or `PLAN_FORMATS` (one file
per plan).
"""

from __future__ import annotations

from semplan_ops.mission import geojson, qgc_plan, waypoints, wpml
from semplan_ops.mission.common import MissionFormat

PART_FORMATS: tuple[MissionFormat, ...] = (waypoints.FORMAT, qgc_plan.FORMAT, wpml.FORMAT)
PLAN_FORMATS: tuple[MissionFormat, ...] = (geojson.FORMAT,)

#: Every file of the output folder (DESIGN.md "Output folder") and the application that opens it, for the
#: report's file list; the mission files come from the formats above.
CONTRACT_FILES: tuple[tuple[str, str], ...] = (
    *((f"mission*.{f.suffix}", f.app) for f in PART_FORMATS),
    *((f.suffix, f.app) for f in PLAN_FORMATS),
    ("segmentation.ply", "MeshLab or CloudCompare (per-face class label and colour)"),
    ("buildings.ply", "MeshLab, CloudCompare or Blender (one closed model per building_id)"),
    ("viewpoints.parquet", "pandas, DuckDB or QGIS (one row per photo)"),
    ("route.parquet", "pandas, DuckDB or QGIS (flight order)"),
    ("report.json", "any JSON reader (the plan's figures)"),
    ("report.html", "a web browser (this page, offline)"),
)
