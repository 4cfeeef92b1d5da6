"""Incremental re-planning through Dagster's data versions (issue 2/3/5/7 acceptance):
nothing changed -> nothing re-materialised; a changed section re-materialises its stage and what is
downstream of it only; another site's artifacts are untouched."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

from semplan_dag.definitions import build_definitions
from semplan_dag.planner import plan_site
from semplan_dag.sites import discover_sites

pytestmark = pytest.mark.slow

def _mtimes(artifacts: Path, site: str) -> dict[str, float]:
    out = {}
    for asset_dir in artifacts.iterdir():
        for p in asset_dir.glob(f"{site}.*"):
            out[asset_dir.name] = os.stat(p).st_mtime_ns
    return out


def test_replan_only_what_changed(tmp_path, isolated_state, small_site_params, make_site, set_key, test_model):
    instance, state = isolated_state
    sites_dir = tmp_path / "sites"
    make_site(sites_dir, "alpha", 11, small_site_params)
    make_site(sites_dir, "beta", 12, small_site_params)
    artifacts = tmp_path / "artifacts"
    defs = build_definitions(str(sites_dir), str(artifacts), model=test_model)
    sites = discover_sites(sites_dir)
    until = ("sky_view_ratios",)

    first = plan_site(defs, instance, sites["alpha"], until=until)
    assert first.success, first.error
    assert {"proxy_mesh", "plane_segments", "segmented_mesh", "viewpoints", "sky_view_ratios"} <= set(first.planned)
    beta = plan_site(defs, instance, sites["beta"], until=until)
    assert beta.success, beta.error
    beta_before = _mtimes(artifacts, "beta")

    again = plan_site(defs, instance, sites["alpha"], until=until)
    assert again.success and again.planned == [], again.planned

    toml = sites_dir / "alpha" / "site.toml"
    set_key(toml, "segmentation", "tau_d", "0.4")
    changed = plan_site(defs, instance, sites["alpha"], until=until)
    assert changed.success, changed.error
    assert "plane_segments" in changed.planned and "proxy_mesh" not in changed.planned
    assert "dsm_shell" not in changed.planned and "semantic_model" not in changed.planned

    veg_table = artifacts / "viewpoints_vegetation" / "alpha.parquet"
    veg_before = veg_table.read_bytes()
    set_key(toml, "viewpoints", "vegetation_multiplier", "2.5")
    veg = plan_site(defs, instance, sites["alpha"], until=until)
    assert veg.success, veg.error
    # every terrain class's sweeps re-run (a region shared with the trees is flown by one of the classes,
    # chosen by their distances), the building views do not
    assert {"viewpoints_vegetation", "viewpoints_ground", "viewpoints_water"} <= set(veg.planned)
    # the merged table re-runs exactly when a class table's content (data version) changed
    if veg_table.read_bytes() != veg_before:
        assert "viewpoints" in veg.planned
    assert not {"viewpoints_building", "photo_targets"} & set(veg.planned)

    set_key(toml, "classification", "min_region_area_m2", "3.0")
    cls = plan_site(defs, instance, sites["alpha"], until=until)
    assert cls.success, cls.error
    assert "segmented_mesh" in cls.planned
    assert not {"segment_features", "plane_segments", "proxy_mesh"} & set(cls.planned)

    set_key(toml, "features", "ground_radius_m", "25.0")
    feat = plan_site(defs, instance, sites["alpha"], until=until)
    assert feat.success, feat.error
    assert "segment_features" in feat.planned
    assert not {"plane_segments", "proxy_mesh", "semantic_model", "dsm_shell"} & set(feat.planned)

    assert _mtimes(artifacts, "beta") == beta_before


def test_the_side_lane_runs_beside_the_plan_and_nothing_runs_before_what_it_needs(tmp_path):
    import dagster as dg

    from semplan_dag.planner import lane_schedule

    graph = build_definitions(str(tmp_path / "sites"), str(tmp_path / "artifacts")).resolve_asset_graph()
    batch = [k for level in graph.toposorted_asset_keys_by_level for k in sorted(level)
             if graph.get(k).is_materializable and graph.get(k).is_partitioned]
    actions = lane_schedule(graph, batch)
    name = lambda key: key.to_user_string()  # noqa: E731
    side = [name(k) for a, keys in actions if a == "send" for k in keys]
    here = [name(k) for a, keys in actions if a == "run" for k in keys]
    assert set(side) == {f"baseline_{kind}{part}" for kind in ("geometric", "oblique")
                         for part in ("", "_coverage", "_route")} | {"report_scene", "dsm_shell", "plan_coverage",
                                                                     "terrain_polygons"}
    assert sorted(side + here) == sorted(name(k) for k in batch) and len(set(side + here)) == len(batch)
    # replay the schedule: an asset starts only once each of its batch parents is stored, here or by the
    # lane (the lane's result waited for), and the lane's requests only once theirs are
    stored, requests = set(), []
    for action, arg in actions:
        if action == "wait":
            stored |= {k for r in requests[:arg] for k in r}
            continue
        ahead = set() if action == "run" else {k for r in requests for k in r}
        for key in arg:
            missing = graph.get(key).parent_keys & set(batch) - stored - ahead - set(arg[:arg.index(key)])
            assert not missing, (action, name(key), missing)
        if action == "run":
            stored |= set(arg)
        else:
            requests.append(arg)
    assert stored == set(batch)
    # the shell is computed beside the segmentation, the plan's coverage beside the route
    order = [(a, [name(k) for k in keys] if a != "wait" else keys) for a, keys in actions]
    assert order[0] == ("run", ["proxy_mesh"]) and order[1] == ("send", ["dsm_shell"])
    coverage_sent = next(n for n, (a, keys) in enumerate(order) if a == "send" and "plan_coverage" in keys)
    route_run = next(n for n, (a, keys) in enumerate(order) if a == "run" and "aco_route" in keys)
    assert coverage_sent < route_run
    # the terrain polygons go to the lane alone, ahead of the references sent with them, and the building
    # models run here meanwhile: the plan waits for the terrain only, not for the baselines
    requests = [keys for a, keys in order if a == "send"]
    terrain = next(n for n, keys in enumerate(requests) if "terrain_polygons" in keys)
    assert requests[terrain] == ["terrain_polygons"] and any("baseline_geometric" in r for r in requests[terrain + 1:])
    models_run = next(n for n, (a, keys) in enumerate(order) if a == "run" and "building_polygons" in keys)
    targets_run = next(n for n, (a, keys) in enumerate(order) if a == "run" and "photo_targets" in keys)
    assert order.index(("send", requests[terrain])) < models_run < targets_run
    assert [keys for a, keys in order[models_run:targets_run] if a == "wait"] == [terrain + 1]

    only_plan = [dg.AssetKey("aco_route"), dg.AssetKey("flight_mission")]
    assert lane_schedule(graph, only_plan) == [("run", only_plan)]
    only_side = [dg.AssetKey("baseline_geometric"), dg.AssetKey("baseline_geometric_route")]
    assert lane_schedule(graph, only_side) == [("run", only_side)]


#: A stand-in lane process: answers each request line with a result line naming its first asset, and ends
#: without answering a request for "crash".
_FAKE_LANE = """
import json, sys
for line in sys.stdin:
    request = json.loads(line)
    if request["keys"] == ["crash"]:
        sys.exit(3)
    print("semplan-lane-step\\t" + request["keys"][0] + "\\t0.5\\tok", flush=True)
    print("semplan-lane-result\\t" + json.dumps({"success": request["keys"] != ["bad"], "error": "bad failed",
          "stage_seconds": {request["keys"][0]: 0.5}, "checked": []}), flush=True)
"""


def test_a_lane_answers_its_requests_in_order_and_a_lane_that_dies_fails_the_plan():
    import dagster as dg

    from semplan_dag.planner import PlanRun, _Lane

    steps = []
    lane = _Lane([sys.executable, "-c", _FAKE_LANE], lambda key, seconds, state: steps.append(key))
    run = PlanRun(site="s")
    assert lane.send([dg.AssetKey("dsm_shell")], set(), "s") and lane.send([dg.AssetKey("baselines")], set(), "s")
    lane.wait(1, run)
    assert run.success and "dsm_shell" in run.stage_seconds
    lane.close(run)  # the second request's outcome is taken in on closing
    assert run.success and set(run.stage_seconds) == {"dsm_shell", "baselines"} and steps == ["dsm_shell", "baselines"]

    lane = _Lane([sys.executable, "-c", _FAKE_LANE], lambda *a: None)
    run = PlanRun(site="s")
    lane.send([dg.AssetKey("bad")], set(), "s")
    lane.wait(1, run)
    assert not run.success and run.error == "bad failed"
    lane.close(run)

    lane = _Lane([sys.executable, "-c", _FAKE_LANE], lambda *a: None)
    run = PlanRun(site="s")
    lane.send([dg.AssetKey("crash")], set(), "s")
    lane.wait(1, run)
    assert not run.success and "ended without a result (exit 3)" in run.error
    lane.close(run)
