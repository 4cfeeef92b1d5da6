"""Is the plan complete? Per building its model kind (Polyfit or fallback) and closure coverage, the
coverage closure's before -> after per class, and the patches left open -- for report.json, the CLI
summary and a plain section of report.html (issue 14)."""

from __future__ import annotations

import html

import numpy as np
import pandas as pd

from semplan_ops.targets.polyfit.fallback import building_summary, buildings_line
from semplan_ops.viewpoints.closure import closure_lines

#: Size (px) of the map of buildings and open patches in report.html.
_MAP_PX = 360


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


def completeness_html(report: dict) -> str:
    """A plain HTML section: buildings (model, reason, size, coverage), closure before -> after, open
    patches, and an SVG map of building centres (grey; red when under target) and open patches (orange)."""
    e = html.escape
    rows = "".join(
        f"<tr><td>{b['building_id']}</td><td>{e(b['model'])}</td><td>{e(b['model_reason'])}</td>"
        f"<td>{b['footprint_m2']:.0f}</td><td>{b['height_m']:.1f}</td><td>{b['x']:.1f}, {b['y']:.1f}</td>"
        f"<td>{_fmt(b['coverage'])}</td></tr>"
        for b in report.get("buildings", []))
    closure = report.get("closure", {})
    cov = "".join(f"<li>{e(c)}: {closure['coverage_before'][c]:.3f} &rarr; {closure['coverage_after'][c]:.3f}, "
                  f"+{closure['views_added'].get(c, 0)} views</li>" for c in closure.get("coverage_after") or {})
    patches = closure.get("open_patches", [])
    prow = "".join(f"<tr><td>{p['patch_id']}</td><td>{e(p['class'])}</td><td>{p['building_id']}</td>"
                   f"<td>{p['open_area_m2']:.0f}</td><td>{e(p['reason'])}</td>"
                   f"<td>{p['x']:.1f}, {p['y']:.1f}, {p['z']:.1f}</td></tr>" for p in patches)
    under = "".join(f"<li>{e(u)}</li>" for u in report.get("under_target", []))
    return (f"<section id='completeness'><h2>Buildings and coverage closure</h2><p>{e(report.get('buildings_line', ''))}</p>"
            f"<table><tr><th>building</th><th>model</th><th>why not Polyfit</th><th>footprint m²</th>"
            f"<th>height m</th><th>x, y</th><th>coverage</th></tr>{rows}</table><ul>{cov}</ul>"
            f"<h3>Under target</h3><ul>{under or '<li>none</li>'}</ul>"
            f"<table><tr><th>patch</th><th>class</th><th>building</th><th>open m²</th><th>reason</th>"
            f"<th>x, y, z</th></tr>{prow}</table>{_map_svg(report)}</section>")


def _map_svg(report: dict) -> str:
    pts = [(b["x"], b["y"]) for b in report.get("buildings", [])]
    pts += [(p["x"], p["y"]) for p in report.get("closure", {}).get("open_patches", [])]
    if not pts:
        return ""
    xy = np.array(pts)
    lo, span = xy.min(axis=0), max(float(np.ptp(xy, axis=0).max()), 1.0)
    m = 20

    def px(x, y):
        return m + (x - lo[0]) / span * (_MAP_PX - 2 * m), _MAP_PX - m - (y - lo[1]) / span * (_MAP_PX - 2 * m)

    out = [f"<svg width='{_MAP_PX}' height='{_MAP_PX}' style='border:1px solid #ccc'>"]
    for b in report.get("buildings", []):
        x, y = px(b["x"], b["y"])
        r = max(3.0, np.sqrt(b["footprint_m2"]) / span * (_MAP_PX - 2 * m) / 2)
        red = b["coverage"] is not None and any(u.startswith(f"building {b['building_id']} ") for u in report.get("under_target", []))
        out.append(f"<circle cx='{x:.1f}' cy='{y:.1f}' r='{r:.1f}' fill='{'#d33' if red else '#999'}' opacity='0.5'>"
                   f"<title>building {b['building_id']} ({b['model']})</title></circle>")
    for p in report.get("closure", {}).get("open_patches", []):
        x, y = px(p["x"], p["y"])
        out.append(f"<circle cx='{x:.1f}' cy='{y:.1f}' r='4' fill='#f80'><title>patch {p['patch_id']}: "
                   f"{html.escape(p['reason'])}</title></circle>")
    return "".join(out) + "</svg>"


def _fmt(value) -> str:
    return "" if value is None else f"{value:.3f}"
