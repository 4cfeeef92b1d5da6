"""Incremental re-planning through Dagster's data versions (issue 2/3/5/7 acceptance):
nothing changed -> nothing re-materialised; a changed section re-materialises its stage and what is
downstream of it only; another site's artifacts are untouched."""

from __future__ import annotations

import os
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


def test_the_report_references_run_beside_the_plan_and_nothing_crosses_the_lanes(tmp_path):
    import dagster as dg

    from semplan_dag.planner import lanes

    graph = build_definitions(str(tmp_path / "sites"), str(tmp_path / "artifacts")).resolve_asset_graph()
    batch = [k for level in graph.toposorted_asset_keys_by_level for k in sorted(level)
             if graph.get(k).is_materializable and graph.get(k).is_partitioned]
    first, plan, side, last = lanes(graph, batch)
    names = lambda keys: {k.to_user_string() for k in keys}  # noqa: E731
    assert names(side) == {f"baseline_{kind}{part}" for kind in ("geometric", "oblique")
                           for part in ("", "_coverage", "_route")} | {"report_scene"}
    assert {"proxy_mesh", "segmented_mesh", "dsm_shell"} <= names(first)
    assert {"building_polygons", "viewpoints", "coverage_closure", "aco_route"} <= names(plan)
    assert "plan_report" in names(last)
    assert sorted(first + plan + side + last) == sorted(batch)
    for key in plan:
        assert not graph.get_ancestor_asset_keys(key) & set(side), key
    for key in side:
        assert not graph.get_ancestor_asset_keys(key) & set(plan + last), key
    # first, then plan beside side, then last: each part's batch-ancestors are in an earlier part or its own
    order = {k: i for i, part in enumerate((first, plan, side, last)) for k in part}
    for key in batch:
        for parent in graph.get_ancestor_asset_keys(key) & set(batch):
            assert order[parent] <= order[key] and {order[parent], order[key]} != {1, 2}, (parent, key)

    only_plan = [dg.AssetKey("aco_route"), dg.AssetKey("flight_mission")]
    assert lanes(graph, only_plan) == (only_plan, [], [], [])
