"""report.html: a self-contained page for planning the field day, rendered with jinja2
(`report_template.TEMPLATE`): summary, take-off point, per-sortie table, comparison with the baselines,
what other stages add (closure's completeness fields, energy per baseline), interactive route map and 3D
view (plotly.js and all data inlined: no network), and the output files with the app that opens each.

It marks script errors on <html data-report-errors="..."> and sets data-report-ready="1" once every
figure is drawn, so a headless browser can check it (bench/report_screenshot.py).
"""

from __future__ import annotations

import json

import jinja2
import numpy as np
import pandas as pd
import plotly.offline

from semplan_ops.evaluation.report import (
    SCENE_MAX_FACES, ReportScene, bar_figures, comparison_rows, map_figure, num, scene_figure,
)
from semplan_ops.evaluation.report_template import TEMPLATE
from semplan_ops.mission.registry import CONTRACT_FILES

_HEAD_SCRIPT = """<script>
(function () {
  var errors = [];
  function mark(msg) {
    errors.push(String(msg));
    document.documentElement.setAttribute('data-report-errors', errors.join(' | '));
  }
  window.addEventListener('error', function (e) { mark(e.message || e); });
  window.addEventListener('unhandledrejection', function (e) { mark(e.reason); });
})();
</script>"""

_READY_SCRIPT = """<script>
Promise.all(Array.prototype.map.call(document.querySelectorAll('.plotly-graph-div'), function (d) {
  return d._fullLayout ? Promise.resolve() : new Promise(function (r) { d.on('plotly_afterplot', r); });
})).then(function () { document.documentElement.setAttribute('data-report-ready', '1'); });
</script>"""

_STYLE = """<style>
body { font-family: sans-serif; margin: 16px; color: #222; }
table { border-collapse: collapse; margin: 8px 0 24px; }
th, td { border: 1px solid #bbb; padding: 3px 8px; text-align: right; }
td:first-child, th:first-child { text-align: left; }
th { background: #eee; }
td.ok { color: #070; } td.missed { color: #b00; font-weight: bold; }
.lines { font-family: monospace; white-space: pre; background: #f6f6f6; padding: 8px; }
</style>"""


_TEMPLATE = jinja2.Environment(autoescape=True, undefined=jinja2.StrictUndefined).from_string(TEMPLATE)


def sortie_rows(evaluation: dict, route: pd.DataFrame, speed_m_s: float | None = None,
                photo_stop_s: float = 0.0, home=None, home_wgs=None) -> tuple[list[str], list[list[str]]]:
    """Per-sortie table for planning a field day: (header, rows of str). route: the route table (LOCAL;
    optional `capture`: only 'stop' views hover; optional `speed_m_s`: the speed of the leg arriving at
    each row, NaN = speed_m_s); evaluation: `evaluate_plan` dict (sortie_energy_wh, energy_wh,
    battery_pct). Battery % of a sortie = its share of the plan's energy times the plan's battery_pct;
    flight time = each leg (home -> rows -> home) at its speed + photo stops x photo_stop_s (s); take-off =
    home lat, lon when home_wgs is given; home: (3,) LOCAL, m (the path then starts and ends there).
    Missing inputs print "n/a"."""
    energy = list(evaluation.get("sortie_energy_wh") or [])
    total = evaluation.get("energy_wh") or 0.0
    pct = evaluation.get("battery_pct")
    header = ["sortie", "photos", "energy (Wh)", "battery (%)", "flight time (min)", "path (m)", "take-off"]
    rows = []
    for k, (s, g) in enumerate(route.groupby("sortie", sort=True)):
        photos = g["view_id"].to_numpy() >= 0
        stops = photos & (g["capture"].to_numpy() != "distance") if "capture" in g else photos
        xyz = g[["x", "y", "z"]].to_numpy(np.float64)
        start = xyz[:1] if home is None else np.asarray(home, dtype=np.float64).reshape(1, 3)
        legs = np.linalg.norm(np.diff(np.vstack([start, xyz]), axis=0), axis=1)
        if home is not None:
            legs = np.r_[legs[:-1], legs[-1] + float(np.linalg.norm(xyz[-1] - start[0]))]
        path = float(legs.sum())
        v = g["speed_m_s"].to_numpy(np.float64) if "speed_m_s" in g else np.full(len(g), np.nan)
        v = np.where(np.isfinite(v) & (v > 0), v, speed_m_s or np.nan)
        e = energy[k] if k < len(energy) else None
        share = None if e is None or not total or pct is None else e / total * pct
        seconds = float((legs / v).sum()) + photo_stop_s * int(stops.sum())
        minutes = seconds / 60.0 if np.isfinite(seconds) else None
        take_off = "n/a" if home_wgs is None else f"{home_wgs[0]:.7f}, {home_wgs[1]:.7f}"
        rows.append([str(int(s)), str(int(photos.sum())), num(e, ".1f"), num(share, ".0f"), num(minutes, ".1f"),
                     f"{path:.0f}", take_off])
    return header, rows


#: Columns of the completeness tables (closure's report.json fields), in order; others present are appended.
_BUILDING_COLUMNS = ("building_id", "model", "model_reason", "footprint_m2", "height_m", "x", "y", "coverage")
_PATCH_COLUMNS = ("patch_id", "class", "building_id", "open_area_m2", "reason", "x", "y", "z")


def _table(title: str, records, first=()) -> dict | None:
    """A list of dicts as a template table (None when empty): the `first` columns, then any others."""
    if not isinstance(records, list) or not records or not all(isinstance(r, dict) for r in records):
        return None
    cols = [c for c in first if any(c in r for r in records)]
    cols += [c for c in dict.fromkeys(k for r in records for k in r) if c not in cols]
    return {"title": title, "header": cols, "rows": [[_cell(r.get(c)) for c in cols] for r in records]}


def _extra_sections(evaluation: dict, comparison: dict, completeness: dict | None) -> list[dict]:
    """Tables of what other stages add, rendered when present (defensively: a missing or odd-shaped field
    is skipped): completeness = closure's report fields (`evaluation.completeness.plan_completeness`:
    buildings with model kind and coverage, closure before -> after per class, open patches, under
    target); energy per baseline from the comparison (energy_wh, energy_ratio, and any per-baseline
    scalars other stages add)."""
    c = completeness or {}
    closure = c.get("closure") if isinstance(c.get("closure"), dict) else {}
    out = [_table("Building models", c.get("buildings"), _BUILDING_COLUMNS)]
    after, before, added = (closure.get(k) or {} for k in ("coverage_after", "coverage_before", "views_added"))
    if isinstance(after, dict) and after:
        out.append(_table("Coverage closure", [{"class": k, "coverage before": before.get(k), "coverage after": v,
                                                "views added": (added or {}).get(k, 0)} for k, v in after.items()]))
    out.append(_table("Open patches", closure.get("open_patches"), _PATCH_COLUMNS))
    under = c.get("under_target")
    if isinstance(under, list) and under:
        out.append(_table("Under target", [{"item": str(u)} for u in under]))
    base = comparison.get("baselines", {})
    rows = []
    for name, b in base.items():
        row = {"baseline": name, "energy (Wh)": (b.get("figures") or {}).get("energy_wh"),
               "plan / baseline energy": b.get("energy_ratio")}
        row.update({k: v for k, v in b.items() if k.startswith("energy_") and k != "energy_ratio"
                    and isinstance(v, (int, float))})
        rows.append(row)
    out.append(_table("Energy against the baselines", rows))
    return [t for t in out if t is not None]


def _cell(v) -> str:
    if isinstance(v, float):
        return format(v, ".3g")
    if isinstance(v, (list, tuple, dict)):
        return json.dumps(v, default=str)[:200]
    return "n/a" if v is None else str(v)


def _open_patches_local(completeness: dict | None, origin) -> pd.DataFrame | None:
    """Open patches of closure's report fields (input frame) as LOCAL x, y with their reason, or None."""
    closure = (completeness or {}).get("closure")
    rows = closure.get("open_patches") if isinstance(closure, dict) else None
    if origin is None or not rows:
        return None
    df = pd.DataFrame(rows)
    if not {"x", "y"} <= set(df.columns):
        return None
    o = np.asarray(origin, dtype=np.float64)
    return df.assign(x=df["x"] - o[0], y=df["y"] - o[1])


def report_html(evaluation: dict, comparison: dict, vertices, faces, face_labels, views: pd.DataFrame,
                route: pd.DataFrame, site_name: str = "", max_mesh_faces: int = SCENE_MAX_FACES, *, home=None,
                georef=None, speed_m_s: float | None = None, photo_stop_s: float = 0.0,
                completeness: dict | None = None, origin=None, scene: ReportScene | None = None) -> str:
    """Self-contained report.html (str, rendered with jinja2): summary, take-off point in WGS84, per-sortie
    table (id "sortie-table", `sortie_rows`), comparison table (id "comparison-table"), what other stages
    added (`_extra_sections`), top-view route map by class and sortie with home (id "route-map"), 3D scene
    of the decimated mesh (about max_mesh_faces faces), views and route (id "scene-3d"), coverage and GSD
    bars per class for the plan and the baselines, and the output files with the app that opens each
    (id "file-table"). vertices (V, 3) / faces (F, 3) / face_labels (F,) LOCAL m; views: final viewpoint
    table; route: route table; home: (3,) LOCAL take-off point; georef: `LocalGeoref` for lat/lon;
    speed_m_s, photo_stop_s: [route] figures for the flight times; completeness: closure's report fields
    (buildings, closure, under_target; input frame), their patches drawn on the map when origin (3,) is
    given; scene: the mesh's `ReportScene` when already made (else made here from vertices, faces,
    face_labels and max_mesh_faces)."""
    home = None if home is None else np.asarray(home, dtype=np.float64).reshape(3)
    home_wgs = None if home is None or georef is None else tuple(float(v[0]) for v in georef.to_wgs84(home[None]))
    patches = _open_patches_local(completeness, origin)
    if scene is None:
        scene = ReportScene.of_mesh(vertices, faces, face_labels, max_mesh_faces)
    figs = [("route-map", map_figure(scene, views, route, home, patches)),
            ("scene-3d", scene_figure(scene, views, route))]
    cov, gsd = bar_figures(evaluation, comparison)
    figs += [("coverage-bars", cov), ("gsd-bars", gsd)]
    divs = {k: f.to_html(full_html=False, include_plotlyjs=False, div_id=k, config={"responsive": True})
            for k, f in figs}
    e = evaluation
    summary = (f"{e['n_images']} images, {e['energy_wh']:.1f} Wh ({e['battery_pct']:.1f} % of one battery), "
               f"{e['n_sorties']} sortie(s), {e['path_length_m']:.0f} m flown, minimum clearance to the mesh "
               f"{num(e['min_clearance_m'], '.2f')} m")
    header, rows = comparison_rows(evaluation, comparison)
    s_header, s_rows = sortie_rows(evaluation, route, speed_m_s, photo_stop_s, home, home_wgs)
    acceptance = [{"name": k, "value": num(a["value"], ".3f"), "limit": format(a["limit"], "g"), "ok": a["ok"]}
                  for k, a in comparison.get("acceptance", {}).items()]
    home_ctx = None if home is None else {
        "x": f"{home[0]:.1f}", "y": f"{home[1]:.1f}",
        "lat": "n/a" if home_wgs is None else f"{home_wgs[0]:.7f}",
        "lon": "n/a" if home_wgs is None else f"{home_wgs[1]:.7f}",
        "alt": "n/a" if home_wgs is None else f"{home_wgs[2]:.1f}"}
    return _TEMPLATE.render(
        title=f"semplan report {site_name}".strip(), head_script=_HEAD_SCRIPT, style=_STYLE,
        plotly_js=plotly.offline.get_plotlyjs(), summary=summary, home=home_ctx, sortie_header=s_header,
        sortie_rows=s_rows, header=header, rows=rows, acceptance=acceptance,
        lines="\n".join(comparison.get("comparison_lines", [])), extra=_extra_sections(evaluation, comparison, completeness),
        divs=divs, files=CONTRACT_FILES, ready_script=_READY_SCRIPT)
