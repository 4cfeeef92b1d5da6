"""Is the plan complete? Per building its model kind (Polyfit or fallback) and closure coverage, the
coverage closure's before -> after per class, and the patches left open -- for report.json, the CLI
summary and report.html (`evaluation.report.report_html` renders these fields; issue 14).

Plain tables and text only, so the report step that formats them imports neither the building modeller nor
the closure (open3d, numba)."""

from __future__ import annotations

import numpy as np
import pandas as pd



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


#: How a model kind is named in the one-line summary.
_KIND_LABEL = {"polyfit": "Polyfit", "2.5d": "fallback 2.5D", "segments": "fallback plane segments"}


def building_summary(building_polygons: pd.DataFrame) -> list[dict]:
    """One dict per building of the polygon table (`reconstruct_buildings` output): building_id, model,
    model_reason, faces, footprint_m2 (horizontal area of the upward faces), height_m (top - bottom),
    x, y (centre of the model's bounding box, LOCAL m)."""
    out = []
    if not len(building_polygons):
        return out
    for b, g in building_polygons.groupby("building_id", sort=True):
        xyz = np.vstack([np.asarray(np.stack(v), dtype=np.float64) for v in g["vertices"]])
        lo, hi = xyz.min(axis=0), xyz.max(axis=0)
        model = str(g["model"].iloc[0]) if "model" in g else "polyfit"
        out.append({"building_id": int(b), "model": model,
                    "model_reason": str(g["model_reason"].iloc[0]) if "model_reason" in g else "",
                    "faces": int(len(g)),
                    "footprint_m2": float((np.maximum(g["nz"].to_numpy(), 0.0) * g["area"].to_numpy()).sum()),
                    "height_m": float(hi[2] - lo[2]), "x": float((lo[0] + hi[0]) / 2), "y": float((lo[1] + hi[1]) / 2)})
    return out


def _short_reason(reason: str) -> str:
    if "(HiGHS: " in reason:
        return "MILP " + reason.split("(HiGHS: ")[-1].split(")")[0]
    if reason.startswith("poor Polyfit model"):
        return "poor fit"
    if "not form a closed surface" in reason:
        return "not closed"
    return reason.split(":")[0][:40]


def buildings_line(summary: list[dict], origin=(0.0, 0.0, 0.0)) -> str:
    """"7 buildings: 6 Polyfit, 1 fallback 2.5D (MILP empty) at x, y" (x, y in the input frame: LOCAL +
    origin)."""
    if not summary:
        return "0 buildings"
    kinds = [s["model"] for s in summary]
    parts = []
    for kind in ("polyfit", "2.5d", "segments"):
        mine = [s for s in summary if s["model"] == kind]
        if not mine:
            continue
        text = f"{len(mine)} {_KIND_LABEL[kind]}"
        if kind != "polyfit":
            text += " " + ", ".join(f"({_short_reason(s['model_reason'])}) at {s['x'] + origin[0]:.1f}, "
                                    f"{s['y'] + origin[1]:.1f}" for s in mine[:5])
        parts.append(text)
    return f"{len(kinds)} building{'s' if len(kinds) != 1 else ''}: " + ", ".join(parts)


def closure_lines(summary: dict, patches: pd.DataFrame, origin=(0.0, 0.0, 0.0), max_patches: int = 5) -> list[str]:
    """Plain-text lines of a closure summary for the CLI and the report: coverage before -> after and
    views added per class, groups under target, and the largest open patches with reason and position
    (x, y, z + origin, i.e. the input mesh's frame)."""
    lines = []
    for c in summary.get("coverage_after", {}):
        lines.append(f"coverage closure {c}: {summary['coverage_before'][c]:.3f} -> {summary['coverage_after'][c]:.3f} "
                     f"(target {summary['targets'][c]:g}), +{summary['views_added'].get(c, 0)} views")
    for c, v in summary.get("mesh_coverage_after", {}).items():
        lines.append(f"coverage closure {c} (mesh faces, as the report scores it): "
                     f"{summary['mesh_coverage_before'][c]:.3f} -> {v:.3f} (target {summary['mesh_targets'][c]:g})"
                     # a class closed on its mesh samples only gets its views counted here
                     + ("" if c in summary.get("coverage_after", {})
                        else f", +{summary['views_added'].get(c, 0)} views"))
    if summary.get("pruned_after_closure"):
        lines.append(f"redundant building views pruned after the closure: {summary['pruned_after_closure']} "
                     "(the mesh coverage above holds: its samples are protected)")
    if summary.get("stops_on_strips"):
        lines.append(f"stops flown on the sweeps' lines: {summary['stops_on_strips']} "
                     f"({summary['strip_cuts']} cuts of their strips, no detour)")
    under = summary.get("groups_under_target", [])
    if under:
        lines.append(f"under target after closure: {', '.join(under[:10])}{' ...' if len(under) > 10 else ''}")
    if len(patches):
        op = patches[(patches["status"] == "open") & (patches["reason"] != "target met")]
        op = op.sort_values("open_area_m2", ascending=False).head(max_patches)
        for r in op.itertuples(index=False):
            who = f"building {r.building_id}" if r.building_id >= 0 else r[1]
            lines.append(f"open patch {r.patch_id} ({who}, {r.open_area_m2:.0f} m^2): {r.reason} at "
                         f"{r.x + origin[0]:.1f}, {r.y + origin[1]:.1f}, {r.z + origin[2]:.1f}")
    return lines
