"""Plan report: report.json keys, self-contained HTML with map and table, PNG figure, markdown."""

import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from semplan_ops.evaluation.evaluate import compare, evaluate_plan
from semplan_ops.core.labels import BUILDING, GROUND
from semplan_ops.core.params import CameraParams, ReportParams, ViewpointParams
from semplan_ops.core.geodesy import LocalGeoref
from semplan_ops.core.params import SiteParams
from semplan_ops.evaluation.report import (REPORT_KEYS, _finer, class_map, decimate_by_class, report_figures_png,
                                          report_json, report_markdown)
from semplan_ops.evaluation.report_html import report_html, sortie_rows

ROOT = Path(__file__).resolve().parents[2]


def site():
    """A 40 m x 40 m ground grid with a raised 10 m x 10 m 'building' block of faces (labels only)."""
    n = 20
    xs = np.linspace(-20, 20, n + 1)
    gx, gy = np.meshgrid(xs, xs, indexing="ij")
    v = np.stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)], axis=1)
    idx = np.arange(len(v)).reshape(n + 1, n + 1)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    f = np.vstack([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    cen = v[f].mean(axis=1)
    labels = np.where((np.abs(cen[:, 0]) < 5) & (np.abs(cen[:, 1]) < 5), BUILDING, GROUND)
    return v, f, labels


def plan(v, f, labels, heights):
    pos = np.array([[x, y, h] for h in heights for x in (-8.0, 8.0) for y in (-8.0, 8.0)])
    views = pd.DataFrame({"view_id": np.arange(len(pos)), "x": pos[:, 0], "y": pos[:, 1], "z": pos[:, 2],
                          "pitch_deg": -90.0, "yaw_deg": 0.0,
                          "class": np.where(np.abs(pos[:, 0]) < 10, "building", "ground")})
    xyz = np.vstack([[0, -20, 20], pos, [0, -20, 0]])
    vid = np.r_[-1, np.arange(len(pos)), -1]
    sortie = np.r_[np.ones(1 + len(pos) // 2), np.full(len(pos) - len(pos) // 2 + 1, 2)].astype(int)
    route = pd.DataFrame({"order": np.arange(len(vid)), "view_id": vid, "x": xyz[:, 0], "y": xyz[:, 1],
                          "z": xyz[:, 2], "pitch_deg": -90.0, "yaw_deg": 0.0, "sortie": sortie,
                          "leg_energy_j": 500.0})
    summary = {"energy_wh": len(vid) * 500 / 3600, "battery_pct": 5.0, "n_sorties": 2, "n_images": len(pos),
               "path_length_m": 300.0, "sortie_energy_wh": [1.0, 1.0]}
    ev = evaluate_plan(v, f, labels, views, route, summary, ViewpointParams(), CameraParams(),
                       ReportParams(samples_per_m2=0.5))
    return ev, views, route


@pytest.fixture(scope="module")
def reports():
    v, f, labels = site()
    ev, views, route = plan(v, f, labels, (20.0,))
    geo, _, _ = plan(v, f, labels, (15.0, 18.0))
    obl, _, _ = plan(v, f, labels, (50.0,))
    cmp = compare(ev, {"geometric": geo, "oblique": obl})
    return v, f, labels, ev, views, route, cmp


def test_report_json_has_exactly_the_design_keys(reports):
    *_, ev, views, route, cmp = reports
    j = report_json(ev, cmp, {"plan_route": 1.5, "viewpoints": np.float64(2.0)})
    assert list(j) == [*REPORT_KEYS, "comparison"]
    assert list(REPORT_KEYS) == ["n_images", "energy_wh", "battery_pct", "n_sorties", "path_length_m",
                                 "images_by_class", "coverage_by_class", "min_clearance_m", "stage_seconds"]
    assert j["n_images"] == 4 and j["images_by_class"] == ev["images_by_class"]
    assert j["stage_seconds"] == {"plan_route": 1.5, "viewpoints": 2.0}
    assert set(j["comparison"]["baselines"]) == {"geometric", "oblique"}
    assert json.loads(json.dumps(j)) == j


def test_report_html_is_self_contained_with_map_and_table(reports):
    v, f, labels, ev, views, route, cmp = reports
    page = report_html(ev, cmp, v, f, labels, views, route, site_name="unit")
    for marker in ('id="comparison-table"', 'id="acceptance-table"', 'id="route-map"', 'id="scene-3d"',
                   'id="coverage-bars"', 'id="gsd-bars"', "data-report-ready", "data-report-errors"):
        assert marker in page
    # plotly.js inlined: no external scripts or stylesheets.
    assert not re.search(r"<script[^>]+src=", page) and "<link" not in page
    assert len(page) > 3_000_000
    start = page.index('id="comparison-table"')
    table = page[start:page.index("</table>", start)]
    assert "plan vs geometric" in table and "plan vs oblique" in table and "coverage building" in table


def test_report_html_plans_a_field_day(reports):
    v, f, labels, ev, views, route, cmp = reports
    georef = LocalGeoref.from_site(SiteParams(origin_lat=60.17, origin_lon=24.94, origin_alt=12.0), np.zeros(3))
    completeness = {"buildings": [{"building_id": 0, "model": "prism", "model_reason": "polyfit failed",
                                   "coverage": 0.91}],
                    "closure": {"coverage_before": {"building": 0.8}, "coverage_after": {"building": 0.91},
                                "views_added": {"building": 3},
                                "open_patches": [{"patch_id": 4, "class": "building", "x": 1002.0, "y": 5.0,
                                                  "z": 3.0, "open_area_m2": 12.0, "reason": "no safe pose"}]},
                    "under_target": ["building 0 (prism, coverage 0.910)"]}
    page = report_html(ev, cmp, v, f, labels, views, route, site_name="unit", home=np.zeros(3), georef=georef,
                       speed_m_s=5.0, photo_stop_s=2.0, completeness=completeness, origin=np.array([1000.0, 0, 0]))
    start = page.index('id="sortie-table"')
    sorties = page[start:page.index("</table>", start)]
    rows = re.findall(r"<tr><td>(\d+)</td><td>(\d+)</td>", sorties)
    assert [int(n) for _, n in rows] == [int((g["view_id"] >= 0).sum()) for _, g in route.groupby("sortie")]
    assert "battery (%)" in sorties and "flight time (min)" in sorties and "60.1700000, 24.9400000" in sorties
    assert 'id="home"' in page and "home (take-off, landing)" in page
    start = page.index('id="file-table"')
    files = page[start:page.index("</table>", start)]
    assert "mission*.kmz" in files and "DJI Pilot 2" in files and "buildings.ply" in files
    for text in ("Building models", "polyfit failed", "Coverage closure", "Open patches", "no safe pose",
                 "Under target", "open patches (1)", "Energy against the baselines"):
        assert text in page, text
    # odd-shaped or missing fields are skipped, not fatal
    report_html(ev, cmp, v, f, labels, views, route, completeness={"buildings": "n/a", "closure": [1]})
    # GSD wording follows the ratio's direction (baseline median / plan median)
    assert _finer(2.0) == "2.00x finer" and _finer(0.5) == "2.00x coarser" and _finer(None) == "n/a"
    assert "<script>alert" not in report_html(ev, cmp, v, f, labels, views, route, site_name="<script>alert(1)")


def test_png_and_markdown(reports):
    v, f, labels, ev, views, route, cmp = reports
    png = report_figures_png(ev, cmp, v, f, labels, views, route, dpi=40)
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    md = report_markdown(ev, cmp).splitlines()
    assert md[0].startswith("| metric | semantic plan | geometric | plan vs geometric | oblique |")
    images = [r for r in md if r.startswith("| images |")][0]
    assert f"{cmp['baselines']['geometric']['images_ratio']:.3f}x" == "0.500x" and "0.500x" in images


def test_class_map_and_decimation():
    v, f, labels = site()
    grid, x0, y0, cell = class_map(v, f, labels, cell_m=2.0)
    assert grid.shape == (20, 20) and (x0, y0) == (-19.0, -19.0)
    assert (grid == BUILDING).sum() == 25 and (grid == GROUND).sum() == 375
    dv, df, dl = decimate_by_class(v, f, labels, max_faces=200)
    assert len(df) <= 260 and set(np.unique(dl)) == {BUILDING, GROUND}
    assert dv[df].shape[1:] == (3, 3)


@pytest.mark.skipif(shutil.which("chromium") is None, reason="chromium not installed")
def test_report_renders_in_headless_chromium(reports, tmp_path):
    v, f, labels, ev, views, route, cmp = reports
    page = tmp_path / "report.html"
    page.write_text(report_html(ev, cmp, v, f, labels, views, route))
    png = tmp_path / "report.png"
    res = subprocess.run([sys.executable, str(ROOT / "bench" / "report_screenshot.py"), str(page), "--png",
                          str(png)], capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stdout + res.stderr
    assert "ready: True" in res.stdout and png.stat().st_size > 10_000


def test_sortie_rows_time_each_leg_at_its_speed():
    route = pd.DataFrame({"order": range(4), "view_id": [-1, 1, 2, -1], "x": [0.0, 0, 30, 0], "y": [0.0] * 4,
                          "z": [40.0, 40, 40, 0], "sortie": [1] * 4, "capture": ["stop", "stop", "distance", "stop"],
                          "speed_m_s": [5.0, 5.0, 3.0, 5.0]})
    ev = {"sortie_energy_wh": [10.0], "energy_wh": 10.0, "battery_pct": 20.0}
    header, rows = sortie_rows(ev, route, 5.0, 2.0, home=np.zeros(3), home_wgs=(60.0, 24.0, 10.0))
    # legs: 40 m climb at 5, 0, 30 m at 3 (strip), 50 m at 5; one stop photo of 2 s
    assert rows == [["1", "2", "10.0", "20", f"{(8 + 10 + 10 + 2) / 60:.1f}", "120", "60.0000000, 24.0000000"]]
    assert sortie_rows(ev, route.drop(columns=["speed_m_s"]))[1][0][4] == "n/a"
