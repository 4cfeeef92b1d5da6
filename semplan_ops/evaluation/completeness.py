"""Is the plan complete? Per building its model kind (Polyfit or fallback) and closure coverage, the
coverage closure's before -> after per class, and the patches left open -- for report.json, the CLI
summary and report.html (`evaluation.report.report_html` renders these fields; issue 14)."""

from __future__ import annotations

import numpy as np
import pandas as pd

from semplan_ops.targets.polyfit.fallback import building_summary, buildings_line
from semplan_ops.viewpoints.closure import closure_lines


def plan_completeness(building_polygons: pd.DataFrame, closure_summary: dict, patches: pd.DataFrame,
                      origin=(0.0, 0.0, 0.0), building_coverage_min: float = 0.95) -> dict:
    """report.json fields: buildings [{building_id, model, model_reason, faces, footprint_m2, height_m,
    x, y (input frame, m), coverage (closure's, after)}], buildings_line (one line), closure {views_added,
    coverage_before, coverage_after, seconds, open_patches [{patch_id, class, building_id, x, y, z (input
    frame), open_area_m2, reason}]}, under_target [names of buildings with coverage < building_coverage_min,
    then open patches], plan_lines (CLI lines)."""
    o = np.asarray(origin, dtype=np.float64)
    after = {int(k): v for k, v in closure_summary.get("building_coverage_after", {}).items()}
    buildings = []
    for b in building_summary(building_polygons):
        b.update(x=b["x"] + o[0], y=b["y"] + o[1], coverage=after.get(b["building_id"]))
        buildings.append(b)
    open_rows = patches[(patches["status"] == "open") & (patches["reason"] != "target met")] if len(patches) else patches
    open_patches = [{"patch_id": int(r.patch_id), "class": str(r[1]), "building_id": int(r.building_id),
                     "x": float(r.x + o[0]), "y": float(r.y + o[1]), "z": float(r.z + o[2]),
                     "open_area_m2": float(r.open_area_m2), "reason": str(r.reason)}
                    for r in open_rows.itertuples(index=False)]
    under = [f"building {b['building_id']} ({b['model']}, coverage {b['coverage']:.3f}) at {b['x']:.1f}, {b['y']:.1f}"
             for b in buildings if b["coverage"] is not None and b["coverage"] < building_coverage_min]
    under += [f"patch {p['patch_id']} ({p['open_area_m2']:.0f} m^2, {p['reason']}) at {p['x']:.1f}, {p['y']:.1f}, {p['z']:.1f}"
              for p in sorted(open_patches, key=lambda p: -p["open_area_m2"])[:10]]
    line = buildings_line([{**b, "x": b["x"] - o[0], "y": b["y"] - o[1]} for b in buildings], o)
    return {"buildings": buildings, "buildings_line": line,
            "closure": {k: closure_summary.get(k) for k in ("views_added", "coverage_before", "coverage_after",
                                                           "seconds")} | {"open_patches": open_patches},
            "under_target": under,
            "plan_lines": [line, *closure_lines(closure_summary, patches, o)] +
                          ([f"WARNING under target (building coverage min {building_coverage_min:g}): "
                            + "; ".join(under[:5])] if under else [])}
