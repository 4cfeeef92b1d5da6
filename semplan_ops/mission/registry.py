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
