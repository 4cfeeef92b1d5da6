"""Check policy and coverage closure in the asset graph (issue 14): a coverage shortfall the closure
cannot close is a warning -- the mission is written and the report and CLI name the buildings and
patches under target; `[checks] require_coverage = true` restores the veto; a changed `[closure]`
section re-runs only the closure and what follows it."""

from __future__ import annotations

import json

from semplan_dag.definitions import build_definitions
from semplan_dag.export import export_site, summary_lines
from semplan_dag.planner import plan_site
from semplan_dag.sites import discover_sites
from semplan_ops.core.params import PlanParams

#: What a changed [closure] section may re-run: the closure, the evaluation of the plan's final views, and
#: the route and after (not the baselines, which do not depend on the plan's views).
CLOSURE_AND_AFTER = {"coverage_closure", "plan_coverage", "energy_graph", "aco_route", "flight_mission",
                     "plan_report"}


def test_shortfall_writes_the_mission_and_names_it_unless_required(tmp_path, isolated_state, small_site_params,
                                                                    make_site, set_key, test_model):
    instance, _ = isolated_state
    sites_dir = tmp_path / "sites"
    # every building to full coverage: more than the shell lets the closure reach (closing the mesh's
    # building faces as well adds the views that reach this site's last target patch: off here)
    make_site(sites_dir, "gap", 51, small_site_params,
              "[closure]\nbuilding_target = 1.0\nmesh_building_target = 0.0\n[report]\nbuilding_coverage_min = 1.0")
    artifacts = tmp_path / "artifacts"
    defs = build_definitions(str(sites_dir), str(artifacts), model=test_model)
    site = discover_sites(sites_dir)["gap"]
    toml = sites_dir / "gap" / "site.toml"

    run = plan_site(defs, instance, site)
    assert run.success, run.error
    assert "flight_mission" in run.planned and "coverage_closure" in run.planned
    out = tmp_path / "out"
    done = export_site(str(artifacts), site, out, PlanParams.from_toml(site.params_file).camera)
    assert any(w.startswith("mission") for w in done.written)
    report = json.loads((out / "report.json").read_text())
    assert report["closure"]["open_patches"], "an unreachable target leaves open patches"
    assert any(u.startswith("patch ") for u in report["under_target"])
    lines = summary_lines(str(artifacts), site, done, out)
    assert any("open patch" in line and " at " in line for line in lines)
    assert any(line.strip().startswith("WARNING under target") for line in lines)
    html = (out / "report.html").read_text()
    assert "Building models" in html and "Open patches" in html

    # a changed [closure] section re-runs the closure and what follows, nothing before it
    set_key(toml, "closure", "building_target", "0.99")
    again = plan_site(defs, instance, site)
    assert again.success, again.error
    assert "coverage_closure" in again.planned and set(again.planned) <= CLOSURE_AND_AFTER

    # require_coverage makes the shortfall a veto
    set_key(toml, "checks", "require_coverage", "true")
    blocked = plan_site(defs, instance, site)
    assert not blocked.success and "building_coverage" in blocked.error
    # [checks] is read by the report's checks: the report is re-checked, nothing before it re-runs
    assert set(blocked.planned) == {"plan_report", "flight_mission"}
