"""One small site planned end to end through Dagster, then the output-folder contract, then targeted
re-planning: a [mission] change re-materialises only flight_mission; a [route] change only the route and
what follows it."""

import json
import re
import sys

import pandas as pd
import pytest

from semplan_dag.definitions import build_definitions
from semplan_dag.export import ROUTE_COLUMNS, VIEWPOINT_COLUMNS, export_site
from semplan_dag.planner import plan_site
from semplan_dag.sites import discover_sites
from semplan_ops.core.params import PlanParams
from semplan_ops.mission.validate import check_mission_files

pytestmark = pytest.mark.slow

def test_plan_export_and_targeted_replans(tmp_path, isolated_state, small_site_params, make_site, set_key,
                                          test_model, route_and_after):
    instance, _ = isolated_state
    sites_dir = tmp_path / "sites"
    make_site(sites_dir, "e2e", 31, small_site_params)
    artifacts = tmp_path / "artifacts"
    defs = build_definitions(str(sites_dir), str(artifacts), model=test_model)
    site = discover_sites(sites_dir)["e2e"]

    toml = sites_dir / "e2e" / "site.toml"
    # A coverage requirement the plan cannot meet, made a veto by [checks] require_coverage: the blocking
    # check stops the mission files, names itself, and keeps doing so on the next plan (the mission is
    # not written just because it is missing).
    set_key(toml, "report", "building_coverage_min", "0.999")
    set_key(toml, "checks", "require_coverage", "true")
    # the shell, the report's references (baselines, report scene) and the plan's coverage run in a lane
    # process beside the plan, handed to it in several requests
    lane = [sys.executable, "-m", "semplan_dag.cli", "lane", "e2e", "--sites-dir", str(sites_dir),
            "--artifacts", str(artifacts)]
    for attempt in range(2):
        steps = []
        blocked = plan_site(defs, instance, site, lambda step, seconds, state: steps.append(step), lane_command=lane)
        assert not blocked.success and "building_coverage" in blocked.error
        assert not (artifacts / "flight_mission" / "e2e.files").exists()
        assert len(steps) == len(set(steps))
        if attempt == 0:
            assert {"dsm_shell", "baseline_geometric_route", "baseline_oblique_coverage", "report_scene",
                    "coverage_closure", "plan_coverage", "plan_report"} <= set(steps)
    # By default a shortfall after coverage closure is a warning: the mission is written.
    set_key(toml, "checks", "require_coverage", "false")
    warned = plan_site(defs, instance, site)
    assert warned.success, warned.error
    assert "flight_mission" in warned.planned and "aco_route" not in warned.planned
    # ... and with the default threshold (no lowered coverage requirement) too
    set_key(toml, "report", "building_coverage_min", "0.95")
    run = plan_site(defs, instance, site)
    assert run.success, run.error
    out = tmp_path / "out"
    camera = PlanParams.from_toml(site.params_file).camera
    done = export_site(str(artifacts), site, out, camera)
    written = done.files
    for name in ("segmentation.ply", "buildings.ply", "viewpoints.parquet", "route.parquet", "route.geojson",
                 "report.json", "report.html"):
        assert name in written, name

    views = pd.read_parquet(out / "viewpoints.parquet")
    route = pd.read_parquet(out / "route.parquet")
    assert list(views.columns) == VIEWPOINT_COLUMNS and list(route.columns) == ROUTE_COLUMNS
    assert views["view_id"].is_unique and set(views["view_id"]) == set(route.loc[route.view_id >= 0, "view_id"])
    assert ((views["yaw_deg"] >= 0) & (views["yaw_deg"] < 360)).all()
    assert views["pitch_deg"].between(-90, 35).all()
    report = json.loads((out / "report.json").read_text())
    for key in ("n_images", "energy_wh", "battery_pct", "n_sorties", "path_length_m", "images_by_class",
                "coverage_by_class", "min_clearance_m", "stage_seconds"):
        assert key in report, key
    assert report["n_images"] == len(views)
    # every building has a model (Polyfit or a fallback) and a closure coverage; the CLI lines name them
    assert report["buildings"] and all(b["model"] in ("polyfit", "2.5d", "segments") for b in report["buildings"])
    assert report["plan_lines"][0].startswith(f"{len(report['buildings'])} building")
    assert report["min_clearance_m"] >= 5.0 - 1e-6

    # one file set per sortie, split into parts that fit the autopilot's item budget (DESIGN.md)
    stems = sorted({p.name.rsplit(".", 1)[0] for p in out.glob("mission*.waypoints")})
    pattern = r"mission(_part\d+)?" if report["n_sorties"] == 1 else r"mission_s(\d+)(_part\d+)?"
    assert stems and all(re.fullmatch(pattern, s) for s in stems)
    if report["n_sorties"] > 1:
        assert {int(re.fullmatch(pattern, s).group(1)) for s in stems} == set(range(1, report["n_sorties"] + 1))
    files = {p.name: p.read_bytes() for p in out.glob("mission*.*")}
    assert set(files) == {f"{s}.{ext}" for s in stems for ext in ("waypoints", "plan", "kmz")}
    params = PlanParams.from_toml(toml).mission
    problems, figures = check_mission_files(files, 700, params.settle_s, params.fence_margin_m)
    assert problems == [] and figures["n_images"] == {"waypoints": len(views), "kmz": len(views)}

    # an export after nothing changed writes nothing; a group with a file gone is written again, the same bytes
    again = export_site(str(artifacts), site, out, camera, previous=done.record)
    assert again.written == [] and sorted(again.kept) == sorted(done.files)
    buildings = (out / "buildings.ply").read_bytes()
    (out / "buildings.ply").unlink()
    mended = export_site(str(artifacts), site, out, camera, previous=again.record)
    assert mended.written == ["buildings.ply"] and (out / "buildings.ply").read_bytes() == buildings

    set_key(toml, "mission", "fence_margin_m", "30.0")
    mission = plan_site(defs, instance, site)
    assert mission.success, mission.error
    assert mission.planned == ["flight_mission"]
    # only the files made from the re-stored mission are written again
    remissioned = export_site(str(artifacts), site, out, camera, previous=mended.record)
    assert remissioned.written and all(w.startswith("mission") or w == "route.geojson" for w in remissioned.written)
    assert "segmentation.ply" in remissioned.kept and "report.html" in remissioned.kept

    set_key(toml, "route", "speed_m_s", "6.0")
    rerouted = plan_site(defs, instance, site)
    assert rerouted.success, rerouted.error
    assert "energy_graph" in rerouted.planned and set(rerouted.planned) <= route_and_after

    # the CLI's narrowed re-plan (only the descendants of the changed sources are resolved) runs the same
    # scope, and each step and check is run (and printed) once
    set_key(toml, "route", "speed_m_s", "6.5")
    steps = []
    narrowed = plan_site(defs, instance, site, lambda step, seconds, state: steps.append(step),
                         changed={"route_params"})
    assert narrowed.success, narrowed.error
    assert "energy_graph" in narrowed.planned and set(narrowed.planned) <= route_and_after
    assert len(steps) == len(set(steps)) and any(s.startswith("plan_report_") for s in steps)
